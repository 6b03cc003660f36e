# The two commands a newcomer runs are `make demo` and `make test` (see README.md).
SHELL := /bin/bash
CARGO ?= cargo
NATIVE_STAMP := .native/.stamp-3.17.0-1.31.1
VENV_STAMP := .venv/.stamp-runtime

FRANKA_STAMP := .venv-franka/.stamp-franka
EXT_STAMP := .venv/.stamp-corridor-vla
SDK_STAMP := .venv/.stamp-sdk
TRAIN_STAMP := .venv/.stamp-train

.PHONY: setup setup-train setup-franka test-franka ext test test-rust test-nostd test-py demo demo-vision demo-expert demo-corridor train train-rounds train-vision eval eval-quick eval-shipped bench bench-py bench-table clean help

help:
	@echo "make demo        run the main job (see README.md)"
	@echo "make demo-expert the same with the scripted expert as the policy"
	@echo "make demo-vision the vision policy: camera node, policy and executor (docs/vision.md)"
	@echo "make train       retrain the shipped recipe (records data, trains on the CPU, exports, evaluates)"
	@echo "make train-rounds  also retrain the two round policies whose takeover episodes it records"
	@echo "make train-vision  retrain the vision recipe on make train's recordings (renders their frames first)"
	@echo "make eval        the corridor study: ablation variants x 3 seeds, harder conditions, faults (~1 h on 2 cores; resumable)"
	@echo "make eval-shipped BLOCK=state  the study at the shipped budget, one block at a time (--plan first; docs/eval.md)"
	@echo "make test        every test suite of the project (runs setup when needed)"
	@echo "make setup       project-local .venv and .native/ (MuJoCo, ONNX Runtime); idempotent"
	@echo "make setup-train PyTorch into .venv (large; only training needs it)"
	@echo "make setup-franka  franky-sim 1.0.4 (and pylibfranka) into .venv-franka, for the Franka client's tests"
	@echo "make test-franka   the Franka client's tests against franky-sim (docs/franka.md)"
	@echo "make bench       criterion micro-benchmarks of the corridor core"
	@echo "make bench-table every performance row of docs/performance.md, one after the other (~10 min)"

$(NATIVE_STAMP) $(VENV_STAMP): scripts/setup.sh scripts/requirements-runtime.txt
	bash scripts/setup.sh runtime

# The Python SDK (sdk/, pure Python) installed editable into .venv; corridor_vla depends on it.
$(SDK_STAMP): $(VENV_STAMP) sdk/pyproject.toml
	bash scripts/setup.sh sdk

setup: $(NATIVE_STAMP) $(VENV_STAMP) $(SDK_STAMP)

setup-train: setup
	bash scripts/setup.sh train

# franky-sim (a simulator of the Franka's network protocol) in a venv of its own; the franka
# crate's integration tests run it as a separate process and fail without it.
$(FRANKA_STAMP): scripts/setup_franka.sh scripts/requirements-franka.txt
	bash scripts/setup_franka.sh

setup-franka: $(FRANKA_STAMP)

# One test at a time: each starts a franky-sim (a 1 kHz Python loop) on its own loopback address.
test-franka: setup-franka
	$(CARGO) test -p corridor-franka --features stand-in -- --test-threads 1

# The pyo3 extension (corridor_vla) built with maturin into .venv.
# Its inputs: the crate itself and every source of the contract it exports (corridor/src and
# corridor/src/msg, and any folder added below them), so a contract edit rebuilds it.
$(EXT_STAMP): $(VENV_STAMP) $(SDK_STAMP) model/train/build.sh model/train/Cargo.toml model/train/pyproject.toml corridor/Cargo.toml $(wildcard model/train/src/*.rs model/train/src/*/*.rs corridor/src/*.rs corridor/src/*/*.rs corridor/src/*/*/*.rs)
	bash model/train/build.sh
	touch $@

ext: $(EXT_STAMP)

test: setup setup-franka test-nostd test-rust test-franka test-py

# The Python suites need PyTorch (setup-train), the extension, and (for the training smoke run,
# the Rust/PyTorch parity check, the SDK over Zenoh and the SDK installed in a fresh venv) the
# release sim-bridge, corridor-executor, corridor-policy, corridor and corridor-bridge
# (`corridor bridge robot`) binaries. sdk/tests installs the SDK from PyPI's numpy and iceoryx2
# (pip's cache) into a venv of its own.
test-py: setup-train ext
	$(CARGO) build --release -q -p corridor-record --bin sim-bridge -p corridor-executor-app --bin corridor-executor -p corridor-model --bin corridor-policy -p corridor-cli --bin corridor -p corridor-bridge --bin corridor-bridge
	CORRIDOR_STRICT=1 .venv/bin/python -m pytest -q -rs model/train/tests sdk/tests
	# The LeRobot suite's tests that need no lerobot (the SDK side of its contract); all of it: make test-lerobot.
	cd model/train/lerobot && CORRIDOR_STRICT=1 ../../../.venv/bin/python -m pytest -q -rs -m without_lerobot tests

bench-py: setup-train ext
	.venv/bin/python model/train/bench.py

bench-table: setup-train ext
	bash scripts/bench_table.sh

test-nostd:
	$(CARGO) build -p corridor --no-default-features
	$(CARGO) build -p corridor --no-default-features --features ipc

# The cross-process tests (tests/) drive the debug binaries, so build them first.
# corridor-camera with its `dataset` feature: render-dataset and its tests.
test-rust:
	$(CARGO) build --workspace --features corridor-camera/dataset --bins --examples
	# The Franka client's suite runs on its own (test-franka: its franky-sim tests one at a time).
	$(CARGO) test --workspace --exclude corridor-franka --features corridor-camera/dataset
	# That ran the doc examples too; check that the four library crates still have theirs.
	CARGO="$(CARGO)" bash scripts/check_doctests.sh
	# The adversarial joint-limit test at its full length (1,000,000 ticks per arm), in release.
	CORRIDOR_LIMIT_TICKS=1000000 $(CARGO) test --release -p corridor-executor --test joint_limits

RELEASE_BINS := -p corridor-cli -p corridor-executor-app -p corridor-model --bin corridor --bin corridor-executor --bin corridor-policy

# The main job: corridor-policy (the shipped model) and corridor-executor as separate processes
# on the MuJoCo arm.
demo: setup
	$(CARGO) build --release -q $(RELEASE_BINS)
	./target/release/corridor run --policy onnx --bundle model/bundles/default --task pick_place --episodes 5 --out runs/demo --mcap runs/demo/run.mcap

# A vision policy (docs/vision.md): three processes, the camera node rendering what the policy sees.
VISION_BINS := $(RELEASE_BINS) -p corridor-camera --bin corridor-camera
demo-vision: setup
	$(CARGO) build --release -q $(VISION_BINS)
	./target/release/corridor run --policy onnx --bundle model/bundles/vision --task pick_place --episodes 5 --out runs/demo-vision --mcap runs/demo-vision/run.mcap

# The same with the built-in scripted expert as the policy.
demo-expert: setup
	$(CARGO) build --release -q $(RELEASE_BINS)
	./target/release/corridor run --policy expert --task pick_place --episodes 5 --out runs/demo-expert --mcap runs/demo-expert/run.mcap

# Reproduce the shipped model: record demonstrations, train (CPU), export and verify the bundle.
# The data: 900 plain expert episodes (settle period 1 s) and takeover episodes started by the
# committed round policies model/bundles/takeover-r0 and -r1 (docs/method.md, "Takeover
# demonstrations"); `make train-rounds` retrains those two from scratch first. The corridor's
# floors: the larger of the expert's and the trained policy's own (sim-bridge calibrate, on
# scenes of base seed 2: neither training nor held-out).
RECORD := ./target/release/sim-bridge record --noise-pos 0 --noise-rot 0 --noise-drift 0.0003 --settle-s 1.0
ROUND0 ?= model/bundles/takeover-r0
ROUND1 ?= model/bundles/takeover-r1
train: setup-train ext
	$(CARGO) build --release -q -p corridor-record --bin sim-bridge
	$(CARGO) build --release -q -p corridor-model --bin corridor-policy
	$(RECORD) -n 300 --seed 0 --takeover-bundle $(ROUND0) --takeover-episodes 300 --out data/demos-default
	$(RECORD) -n 0 --seed 1 --tasks push --takeover-bundle $(ROUND1) --takeover-episodes 500 --out data/demos-default-r2-push
	$(RECORD) -n 0 --seed 1 --tasks reach,pick_place --takeover-bundle $(ROUND1) --takeover-episodes 150 --out data/demos-default-r2
	.venv/bin/python -m corridor_vla.train --config model/train/configs/default.toml --data data/demos-default data/demos-default-r2-push data/demos-default-r2 --out runs/train-default
	.venv/bin/python -m corridor_vla.export --checkpoint runs/train-default/checkpoint.pt --out model/bundles/default --calibration data/demos-default/corridor_calibration.json --require-rust
	./target/release/sim-bridge calibrate -n 100 --seed 2 --bundle model/bundles/default --with data/demos-default/corridor_calibration.json --out data/calibration-default
	.venv/bin/python -m corridor_vla.export --checkpoint runs/train-default/checkpoint.pt --out model/bundles/default --calibration data/calibration-default/corridor_calibration.json --require-rust
	@# The new bundle on 100 held-out scenes per task (lockstep, about a minute) beside the shipped
	@# bundle's table; a task below the shipped interval is reported (exit 3), not an error.
	$(CARGO) build --release -q -p corridor-cli -p corridor-executor-app --bin corridor --bin corridor-executor
	.venv/bin/python scripts/heldout_eval.py --bundle model/bundles/default --episodes 100 --out runs/heldout-train --compare docs/eval/heldout-default.json; \
	  rc=$$?; [ $$rc -eq 0 ] || [ $$rc -eq 3 ]

# The two round policies of `make train`, from scratch (about 35 min more on this machine): round 0
# on plain demonstrations, round 1 on round 0's takeover data; then `make train` with them. Their
# recipe is the shipped one without the relative-position tokens (they predate them); they were
# trained under torch 2.15, so a retrain here gives round policies of their recipe, not their bytes.
ROUND_RECIPE := --set 'model.relative=[]'
train-rounds: setup-train ext
	$(CARGO) build --release -q -p corridor-record --bin sim-bridge
	$(CARGO) build --release -q -p corridor-model --bin corridor-policy
	$(RECORD) -n 300 --seed 0 --out data/demos-r0
	.venv/bin/python -m corridor_vla.train --config model/train/configs/default.toml $(ROUND_RECIPE) --data data/demos-r0 --out runs/train-r0
	.venv/bin/python -m corridor_vla.export --checkpoint runs/train-r0/checkpoint.pt --out runs/rounds/takeover-r0 --smooth-sigma 0 --require-rust
	$(RECORD) -n 300 --seed 0 --takeover-bundle runs/rounds/takeover-r0 --takeover-episodes 300 --out data/demos-r1
	.venv/bin/python -m corridor_vla.train --config model/train/configs/default.toml $(ROUND_RECIPE) --data data/demos-r1 --out runs/train-r1
	.venv/bin/python -m corridor_vla.export --checkpoint runs/train-r1/checkpoint.pt --out runs/rounds/takeover-r1 --calibration data/demos-r1/corridor_calibration.json --require-rust
	$(MAKE) train ROUND0=runs/rounds/takeover-r0 ROUND1=runs/rounds/takeover-r1

# The vision policy (docs/vision.md) on `make train`'s three recordings: their camera frames
# (render-dataset keeps frames of the same cameras, size and scene; ~25 min on one core for all
# three), training (CPU, 1 thread, 9,000 steps: 75 min beside another job), export, the corridor calibrated on the policy itself
# through the camera (sim-bridge calibrate with a corridor-camera child), export again.
VISION_DATA := data/demos-default data/demos-default-r2-push data/demos-default-r2
train-vision: setup-train ext
	@for d in $(VISION_DATA); do test -f $$d/data.parquet || { echo "$$d/data.parquet is missing: make train records it"; exit 1; }; done
	$(CARGO) build --release -q -p corridor-record --bin sim-bridge -p corridor-camera --features corridor-camera/dataset --bin corridor-camera
	for d in $(VISION_DATA); do ./target/release/corridor-camera render-dataset $$d || exit 1; done
	.venv/bin/python -m corridor_vla.train --config model/train/configs/vision.toml --data $(VISION_DATA) --out runs/train-vision
	.venv/bin/python -m corridor_vla.export --checkpoint runs/train-vision/checkpoint.pt --out model/bundles/vision --calibration data/demos-default/corridor_calibration.json --require-rust
	./target/release/sim-bridge calibrate -n 100 --seed 2 --bundle model/bundles/vision --with data/demos-default/corridor_calibration.json --out data/calibration-vision
	.venv/bin/python -m corridor_vla.export --checkpoint runs/train-vision/checkpoint.pt --out model/bundles/vision --calibration data/calibration-vision/corridor_calibration.json --require-rust

# The corridor study (docs/eval.md): cached under runs/eval, an interrupted run continues.
STUDY_BINS := -p corridor-cli -p corridor-executor-app -p corridor-model -p corridor-record --bin corridor --bin corridor-executor --bin corridor-policy --bin sim-bridge
eval: setup-train ext
	$(CARGO) build --release -q $(STUDY_BINS)
	./target/release/corridor eval --work runs/eval

# The study at the shipped budget (docs/eval.md), a block at a time (state, hard, vision, faults;
# BLOCK unset: all four in order, ~12 h of one core), cached under runs/eval-shipped. JOBS=1 keeps
# it to one core; PLAN=1 lists the jobs and their estimated CPU time instead.
EVAL_SHIPPED := --config model/train/configs/study-shipped.toml --work runs/eval-shipped
JOBS ?= 2
eval-shipped: setup-train ext
	$(CARGO) build --release -q $(STUDY_BINS) -p corridor-camera --features corridor-camera/dataset --bin corridor-camera
	./target/release/corridor eval $(EVAL_SHIPPED) --jobs $(JOBS) $(if $(BLOCK),--block $(BLOCK)) $(if $(PLAN),--plan)

# Its minutes-long smoke version (also run by make test, model/train/tests/test_study.py).
eval-quick: setup-train ext
	$(CARGO) build --release -q $(STUDY_BINS)
	./target/release/corridor eval --quick --work runs/eval-quick

# The corridor core alone on a built-in example.
demo-corridor: setup
	$(CARGO) run --release -q -p corridor --example corridor_demo

bench: setup
	$(CARGO) bench -p corridor --bench corridor

clean:
	$(CARGO) clean

# LeRobot interop (model/train/lerobot/README.md): .venv-lerobot with lerobot 0.6.1 (Python >= 3.12).
# Neither target is part of setup or test: the main job does not need lerobot.
.PHONY: lerobot-setup test-lerobot
lerobot-setup:
	bash scripts/setup_lerobot.sh

# The converter, the gRPC bench and the end-to-end test (a tiny LeRobot policy through the SDK).
test-lerobot: lerobot-setup
	$(CARGO) build --release -q -p corridor-record --bin sim-bridge -p corridor-executor-app --bin corridor-executor
	cd model/train/lerobot && ../../../.venv-lerobot/bin/python -m pytest -q -rs tests

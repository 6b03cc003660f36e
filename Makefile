# The two commands a newcomer runs are `make demo` and `make test` (see README.md).
SHELL := /bin/bash
CARGO ?= cargo
NATIVE_STAMP := .native/.stamp-3.17.0-1.31.1
VENV_STAMP := .venv/.stamp-runtime

.PHONY: setup setup-train test test-rust test-nostd demo demo-corridor bench clean help

help:
	@echo "make demo        run the main job (see README.md)"
	@echo "make test        every test suite of the project (runs setup when needed)"
	@echo "make setup       project-local .venv and .native/ (MuJoCo, ONNX Runtime); idempotent"
	@echo "make setup-train PyTorch into .venv (large; only training needs it)"
	@echo "make bench       criterion micro-benchmarks of the corridor core"

$(NATIVE_STAMP) $(VENV_STAMP): scripts/setup.sh scripts/requirements-runtime.txt
	bash scripts/setup.sh runtime

setup: $(NATIVE_STAMP) $(VENV_STAMP)

setup-train: setup
	bash scripts/setup.sh train

test: setup test-nostd test-rust

test-nostd:
	$(CARGO) build -p corridor --no-default-features
	$(CARGO) build -p corridor --no-default-features --features ipc

test-rust:
	$(CARGO) test --workspace --all-targets

RELEASE_BINS := -p corridor-cli -p corridor-executor -p corridor-model --bin corridor --bin corridor-executor --bin corridor-policy

# The main job: corridor-policy and corridor-executor as separate processes on the MuJoCo arm.
demo: setup
	$(CARGO) build --release -q $(RELEASE_BINS)
	./target/release/corridor run --task pick_place --episodes 5 --out runs/demo

# The corridor core alone on a built-in example.
demo-corridor: setup
	$(CARGO) run --release -q -p corridor --example corridor_demo

bench: setup
	$(CARGO) bench -p corridor --bench corridor

clean:
	$(CARGO) clean

#!/usr/bin/env bash
# Re-measure the performance rows of docs/performance.md in one go, one command after the
# other, so that every figure comes from the same run on the same machine. Each command's output goes to its own file under OUT (default runs/bench/<UTC date>),
# with the load average before and after it in `load.txt`. Nothing here is a test: it asserts
# nothing and never fails on a figure.
#
#   bash scripts/bench_table.sh [OUT]      (about 10 minutes; run it on an otherwise idle machine)
#
# The rows it covers: anchor selection and the corridor loss kernel (criterion), physics step +
# IK, the executor loop's lateness and overhead (bench-jitter, three runs), the chunk hand-off
# (bench-ipc, with the stage breakdown), the Zenoh bridge, the torch adapter and the anchor
# labelling (model/train/bench.py), and the shipped bundles' chunk latency.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-runs/bench/$(date -u +%F)}
mkdir -p "$OUT"
CARGO=${CARGO:-cargo}
PY=${PY:-.venv/bin/python}
[ -x "$PY" ] || { echo "bench_table: $PY not found; run 'make setup-train' first" >&2; exit 2; }

echo "building the release binaries and benches (not timed)"
# With --bin given, cargo builds only the named binaries of the selected packages: name each.
$CARGO build --release -q -p corridor-executor-app --bin bench-jitter -p corridor-tests --bin bench-ipc --bin ipc-peer \
  -p corridor-cli --bin corridor -p corridor-bridge --bin corridor-bridge -p corridor-model --bin corridor-policy \
  || { echo "bench_table: the release build failed" >&2; exit 1; }
$CARGO bench -q -p corridor --bench corridor --no-run || { echo "bench_table: building the corridor benches failed" >&2; exit 1; }
$CARGO bench -q -p corridor-sim --bench step_ik --no-run || { echo "bench_table: building the step_ik bench failed" >&2; exit 1; }

{ echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) CPUs, SIMD: $(grep -o -m1 -w 'avx512f' /proc/cpuinfo || grep -o -m1 -w avx2 /proc/cpuinfo || echo baseline)"
  echo "git: $(git rev-parse --short HEAD)$(git diff --quiet || echo ' (dirty)')"; } > "$OUT/load.txt"

step() { # step NAME COMMAND...: run COMMAND, its output in OUT/NAME.txt, the load around it
  local name=$1; shift
  echo "== $name: $*"
  echo "$name before: $(cut -d' ' -f1-3 /proc/loadavg)" >> "$OUT/load.txt"
  "$@" > "$OUT/$name.txt" 2>&1 || echo "   ($name exited with $?; see $OUT/$name.txt)"
  echo "$name after:  $(cut -d' ' -f1-3 /proc/loadavg)" >> "$OUT/load.txt"
}

step criterion_anchor_selection $CARGO bench -p corridor --bench corridor -- anchor_selection
step criterion_loss $CARGO bench -p corridor --bench corridor -- loss
step step_ik $CARGO bench -p corridor-sim --bench step_ik
for i in 1 2 3; do
  step "jitter_$i" ./target/release/bench-jitter --seconds 10 --only executor,abs-sleep
done
step ipc ./target/release/bench-ipc
step ipc_breakdown ./target/release/bench-ipc --breakdown
step bridge ./target/release/corridor bridge bench --iters 2000
step bench_py "$PY" model/train/bench.py
step policy_default ./target/release/corridor-policy bench --bundle model/bundles/default --iters 1000
step policy_vision ./target/release/corridor-policy bench --bundle model/bundles/vision --iters 300
echo "done: $OUT (load average per step in $OUT/load.txt)"

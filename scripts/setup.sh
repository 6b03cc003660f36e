#!/usr/bin/env bash
# Project-local, idempotent install of everything the build and tests need (the README's setup notes).
#
#   scripts/setup.sh runtime   MuJoCo 3.17.0 and ONNX Runtime 1.31.1 native libraries, extracted
#                              from their PyPI wheels into .native/, and a small .venv (numpy,
#                              pytest, onnx, pyarrow, maturin) for tests and tools, and the
#                              Python SDK (sdk/, corridor-sdk) installed editable into it.
#   scripts/setup.sh train     PyTorch into the same .venv (about 5 GB with its CUDA libraries).
#
# Nothing is downloaded at run time; each step is skipped when its stamp file is present.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
NATIVE="$ROOT/.native"
VENV="$ROOT/.venv"
PY="${PYTHON:-python3}"

MUJOCO_VERSION=3.17.0
ORT_VERSION=1.31.1

log() { printf '[setup] %s\n' "$*"; }
die() { printf '[setup] error: %s\n' "$*" >&2; exit 1; }

venv() {
  if [ ! -x "$VENV/bin/python" ]; then
    log "creating $VENV"
    "$PY" -m venv "$VENV" || die "python3 -m venv failed (is python3-venv installed?)"
  fi
  local stamp="$VENV/.stamp-runtime"
  if [ ! -f "$stamp" ] || [ "$ROOT/scripts/requirements-runtime.txt" -nt "$stamp" ]; then
    log "installing runtime/test Python packages into .venv"
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check -r "$ROOT/scripts/requirements-runtime.txt"
    touch "$stamp"
  fi
}

# The pure-Python SDK (sdk/), editable: corridor_vla depends on it (model/train/pyproject.toml),
# and its own dependencies (numpy, iceoryx2 0.10) come with it.
sdk() {
  venv
  local stamp="$VENV/.stamp-sdk"
  if [ ! -f "$stamp" ] || [ "$ROOT/sdk/pyproject.toml" -nt "$stamp" ]; then
    log "installing the SDK (sdk/, editable) into .venv"
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check -e "$ROOT/sdk"
    touch "$stamp"
  fi
}

# extract_wheel_member WHEEL MEMBER DEST: copy one file (or a folder prefix) out of a wheel.
extract() {
  "$VENV/bin/python" - "$@" <<'PYEOF'
import sys, zipfile, os, shutil
wheel, prefix, dest = sys.argv[1], sys.argv[2], sys.argv[3]
with zipfile.ZipFile(wheel) as z:
    names = [n for n in z.namelist() if n == prefix or n.startswith(prefix.rstrip('/') + '/')]
    if not names:
        sys.exit(f"{prefix} not found in {wheel}")
    for n in names:
        if n.endswith('/'):
            continue
        rel = os.path.relpath(n, os.path.dirname(prefix.rstrip('/')) or '.')
        out = os.path.join(dest, rel) if n != prefix else os.path.join(dest, os.path.basename(n))
        os.makedirs(os.path.dirname(out), exist_ok=True)
        with z.open(n) as src, open(out, 'wb') as dst:
            shutil.copyfileobj(src, dst)
PYEOF
}

native() {
  mkdir -p "$NATIVE/wheels"
  local stamp="$NATIVE/.stamp-$MUJOCO_VERSION-$ORT_VERSION"
  [ -f "$stamp" ] && { log ".native/ is up to date (MuJoCo $MUJOCO_VERSION, ONNX Runtime $ORT_VERSION)"; return; }
  log "downloading the mujoco==$MUJOCO_VERSION and onnxruntime==$ORT_VERSION wheels from PyPI"
  "$VENV/bin/python" -m pip download --quiet --disable-pip-version-check --no-deps --only-binary=:all: \
      "mujoco==$MUJOCO_VERSION" "onnxruntime==$ORT_VERSION" -d "$NATIVE/wheels"
  local mj ort
  mj=$(ls "$NATIVE"/wheels/mujoco-"$MUJOCO_VERSION"-*.whl | head -n1)
  ort=$(ls "$NATIVE"/wheels/onnxruntime-"$ORT_VERSION"-*.whl | head -n1)
  rm -rf "$NATIVE/mujoco" "$NATIVE/onnxruntime"
  mkdir -p "$NATIVE/mujoco/lib" "$NATIVE/mujoco/include" "$NATIVE/onnxruntime/lib"
  extract "$mj" "mujoco/libmujoco.so.$MUJOCO_VERSION" "$NATIVE/mujoco/lib"
  extract "$mj" "mujoco/include/mujoco" "$NATIVE/mujoco/include"
  ln -sf "libmujoco.so.$MUJOCO_VERSION" "$NATIVE/mujoco/lib/libmujoco.so"
  extract "$ort" "onnxruntime/capi/libonnxruntime.so.$ORT_VERSION" "$NATIVE/onnxruntime/lib"
  extract "$ort" "onnxruntime/capi/libonnxruntime_providers_shared.so" "$NATIVE/onnxruntime/lib"
  ln -sf "libonnxruntime.so.$ORT_VERSION" "$NATIVE/onnxruntime/lib/libonnxruntime.so"
  [ -f "$NATIVE/mujoco/include/mujoco/mujoco.h" ] || die "MuJoCo headers missing after extraction"
  touch "$stamp"
  log "MuJoCo  -> $NATIVE/mujoco/lib/libmujoco.so.$MUJOCO_VERSION"
  log "ONNX RT -> $NATIVE/onnxruntime/lib/libonnxruntime.so.$ORT_VERSION"
}

train() {
  venv
  local stamp="$VENV/.stamp-train"
  if [ ! -f "$stamp" ] || [ "$ROOT/scripts/requirements-train.txt" -nt "$stamp" ]; then
    log "installing PyTorch into .venv (large download, CPU training works)"
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-cache-dir -r "$ROOT/scripts/requirements-train.txt"
    touch "$stamp"
  fi
}

case "${1:-runtime}" in
  runtime) venv; native; sdk ;;
  sdk) sdk ;;
  train) train ;;
  *) die "usage: scripts/setup.sh runtime|sdk|train" ;;
esac

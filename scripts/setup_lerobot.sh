#!/usr/bin/env bash
# Project-local, idempotent install of the LeRobot interop venv (make lerobot-setup).
#
#   scripts/setup_lerobot.sh        .venv-lerobot/ with lerobot==0.6.1 and its PyTorch
#                                   (scripts/requirements-lerobot.txt), the project's SDK
#                                   (sdk/, editable), plus model/train/lerobot
#                                   (corridor_lerobot) on its path
#
# Why a venv of its own: lerobot 0.6.1 requires Python >= 3.12 (its sources use 3.12 syntax)
# and pins torch < 2.12, while the project's .venv is Python 3.11 with a newer torch; and the
# main setup must not wait for LeRobot's dependencies. The Python is the first of
# $LEROBOT_PYTHON, python3.12, python3.13 and pyenv's 3.12/3.13 versions that is >= 3.12.
# pip keeps no cache (--no-cache-dir): the wheels are large and the disk is shared.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv-lerobot"
REQ="$ROOT/scripts/requirements-lerobot.txt"
STAMP="$VENV/.stamp-lerobot"

log() { printf '[setup-lerobot] %s\n' "$*"; }
die() { printf '[setup-lerobot] error: %s\n' "$*" >&2; exit 1; }

is_py312() { "$1" -c 'import sys; raise SystemExit(0 if sys.version_info >= (3, 12) else 1)' >/dev/null 2>&1; }

find_python() {
  local c
  local cands=()
  [ -n "${LEROBOT_PYTHON:-}" ] && cands+=("$LEROBOT_PYTHON")
  cands+=(python3.12 python3.13)
  if command -v pyenv >/dev/null 2>&1; then
    # pyenv shims refuse a version that is installed but not selected: call it by its path.
    for c in "$(pyenv root)"/versions/3.12*/bin/python3 "$(pyenv root)"/versions/3.13*/bin/python3; do cands+=("$c"); done
  fi
  for c in "${cands[@]}"; do
    if is_py312 "$c"; then command -v "$c" 2>/dev/null || echo "$c"; return 0; fi
  done
  return 1
}

if [ -f "$STAMP" ] && [ "$STAMP" -nt "$REQ" ] && [ "$STAMP" -nt "$ROOT/sdk/pyproject.toml" ] && [ -x "$VENV/bin/python" ]; then
  log ".venv-lerobot is up to date"
  exit 0
fi

if [ ! -x "$VENV/bin/python" ]; then
  PY="$(find_python)" || die "lerobot 0.6.1 needs Python >= 3.12 and none was found (set LEROBOT_PYTHON=/path/to/python3.12)"
  log "creating $VENV with $PY ($("$PY" --version 2>&1))"
  "$PY" -m venv "$VENV" || die "$PY -m venv failed (is the venv module installed?)"
fi
is_py312 "$VENV/bin/python" || die "$VENV has Python < 3.12; remove it and run again"

log "installing lerobot==0.6.1 and PyTorch into .venv-lerobot (large download; CPU only is used)"
"$VENV/bin/python" -m pip install --quiet --no-cache-dir --disable-pip-version-check -r "$REQ"

# corridor_lerobot serves through the SDK (pure Python; its numpy and iceoryx2 are pinned above).
"$VENV/bin/python" -m pip install --quiet --no-cache-dir --disable-pip-version-check -e "$ROOT/sdk"
# model/train/lerobot holds corridor_lerobot (converter, policy worker, gRPC bench): on the
# venv's path through a .pth file, so the sources stay editable and nothing is built.
SITE="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
echo "$ROOT/model/train/lerobot" > "$SITE/corridor_lerobot.pth"
"$VENV/bin/python" -c 'import lerobot, corridor_lerobot, corridor_sdk; print("lerobot", lerobot.__version__)' | sed 's/^/[setup-lerobot] /'
touch "$STAMP"

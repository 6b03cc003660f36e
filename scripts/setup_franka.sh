#!/usr/bin/env bash
# Project-local, idempotent install of the franky-sim venv (make setup-franka).
#
#   scripts/setup_franka.sh     .venv-franka/ with franky-sim 1.0.4 (the FR3 simulator the
#                               franka crate's integration tests run as a separate process) and
#                               pylibfranka 0.21.3 (the official client, for the cross-check)
#
# A venv of its own: franky-sim pins its own mujoco/pinocchio builds (about 650 MB), which the
# main .venv does not need. pip keeps no cache (--no-cache-dir): the disk is shared.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv-franka"
REQ="$ROOT/scripts/requirements-franka.txt"
STAMP="$VENV/.stamp-franka"
PY="${PYTHON:-python3}"

log() { printf '[setup-franka] %s\n' "$*"; }
die() { printf '[setup-franka] error: %s\n' "$*" >&2; exit 1; }

if [ -f "$STAMP" ] && [ "$STAMP" -nt "$REQ" ] && [ -x "$VENV/bin/franky-sim" ]; then
  log ".venv-franka is up to date"
  exit 0
fi
"$PY" -c 'import sys; raise SystemExit(0 if sys.version_info >= (3, 10) else 1)' \
  || die "franky-sim needs Python >= 3.10 (set PYTHON=...)"
if [ ! -x "$VENV/bin/python" ]; then
  log "creating $VENV"
  "$PY" -m venv "$VENV" || die "python3 -m venv failed (is python3-venv installed?)"
fi
log "installing $(grep -v '^#' "$REQ" | xargs) into .venv-franka"
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-cache-dir -r "$REQ"
"$VENV/bin/franky-sim" --help >/dev/null || die "franky-sim does not start"
touch "$STAMP"
log "franky-sim -> $VENV/bin/franky-sim"

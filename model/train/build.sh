#!/usr/bin/env bash
# Build the corridor_vla extension (release) and install the package into the project's .venv.
#
#   bash model/train/build.sh
#
# `maturin develop` makes an editable install: the compiled corridor_vla/_corridor*.so is placed
# next to the Python sources in model/train/python/ (git-ignored), so edits to the .py files
# take effect without rebuilding. The install step pulls nothing from PyPI: numpy and corridor-sdk
# (sdk/, editable), the dependencies, are in .venv already (make setup).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
VENV="$ROOT/.venv"

[ -x "$VENV/bin/maturin" ] || { echo "[build] $VENV/bin/maturin missing: run 'make setup' first" >&2; exit 1; }

cd "$ROOT"
# maturin installs into the environment named by VIRTUAL_ENV; set it so that this works from a
# shell where the venv is not activated. PIP_NO_INDEX keeps pip's install of the built wheel off
# PyPI (a missing numpy is then an error instead of a download).
VIRTUAL_ENV="$VENV" PATH="$VENV/bin:$PATH" PIP_NO_INDEX=1 \
  "$VENV/bin/maturin" develop --release -m model/train/Cargo.toml "$@" 2>&1 | sed 's/^/[build] /'

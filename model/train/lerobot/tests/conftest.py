"""The LeRobot interop tests run in .venv-lerobot (make lerobot-setup; make test-lerobot).

The tests marked ``without_lerobot`` need no ``lerobot`` import (the SDK side of the contract,
the converter's input checks, the CLIs' argument errors): ``make test`` runs them in the main
.venv (``pytest -m without_lerobot``), so the LeRobot path's contract cannot rot unseen. Under an
interpreter without lerobot 0.6.1 every other test here skips, saying so. ``CORRIDOR_STRICT=1``
turns the skips for missing binaries into failures (as in model/train/tests).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[3]
STRICT = bool(os.environ.get("CORRIDOR_STRICT"))

sys.path.insert(0, str(HERE))  # synth
sys.path.insert(0, str(HERE.parent))  # corridor_lerobot, also without the .pth of make lerobot-setup

try:
    import lerobot  # noqa: F401

    LEROBOT = getattr(lerobot, "__version__", "?")
except Exception as e:  # noqa: BLE001 - any import failure means: not the LeRobot venv
    LEROBOT = None
    _WHY = f"lerobot is not importable in {sys.executable} ({type(e).__name__}: {e}); run these tests with " \
           ".venv-lerobot/bin/python -m pytest (make lerobot-setup, make test-lerobot)"


def pytest_configure(config):
    config.addinivalue_line("markers", "without_lerobot: needs no lerobot import (also run by make test, in the main .venv)")


def pytest_collection_modifyitems(config, items):
    if LEROBOT is None:
        mark = pytest.mark.skip(reason=_WHY)
        for it in items:
            if it.get_closest_marker("without_lerobot") is None:
                it.add_marker(mark)


def missing(reason: str) -> None:
    """Skip (or fail under CORRIDOR_STRICT=1) for a missing binary or build product."""
    if STRICT:
        pytest.fail(reason)
    pytest.skip(reason)


def binary(name: str) -> Path:
    env = os.environ.get("CORRIDOR_" + name.upper().replace("-", "_"))
    if env:
        return Path(env)
    roots = [Path(os.environ["CARGO_TARGET_DIR"])] if os.environ.get("CARGO_TARGET_DIR") else []
    roots.append(REPO / "target")
    for root in roots:
        for prof in ("release", "debug"):
            p = root / prof / name
            if p.exists():
                return p
    missing(f"{name} is not built (cargo build --release -p corridor-record -p corridor-executor-app --bin {name})")
    raise AssertionError("unreachable")


@pytest.fixture(scope="session")
def recording(tmp_path_factory):
    """A real `sim-bridge record` dataset: 1 episode of each task, expert without noise."""
    import subprocess

    exe = binary("sim-bridge")
    out = tmp_path_factory.mktemp("rec") / "demos"
    r = subprocess.run([str(exe), "record", "-n", "1", "--seed", "0", "--noise-pos", "0", "--noise-rot", "0",
                        "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return out

"""What the LeRobot side reads of the project, with no lerobot import (``make test`` runs these in
the main .venv too): the SDK ``corridor_sdk`` imports in this interpreter without any compiled
extension, its mirrors are the contract's, and corridor_lerobot takes its task names, columns and
Wilson interval from their one definition."""

from __future__ import annotations

import ctypes
import json
import re
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

from conftest import HERE, REPO

pytestmark = pytest.mark.without_lerobot


def test_the_sdk_imports_without_the_extension_and_its_mirrors_are_the_contract_s():
    """In a fresh interpreter, with corridor_vla (and its extension) made unimportable."""
    code = ("import sys, json, ctypes; sys.modules['corridor_vla'] = None; "
            "import corridor_sdk; from corridor_sdk import wire; import corridor_lerobot.serve, corridor_lerobot.evaluate, "
            "corridor_lerobot.export; "
            "print(json.dumps({'sizes': {n: ctypes.sizeof(c) for n, c in wire.MESSAGES.items()}, 'tasks': list(wire.TASK_NAMES), "
            "'loaded': sorted(m for m in sys.modules if m.startswith('corridor_vla') and sys.modules[m] is not None)}))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=str(HERE.parent))
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    contract = json.loads((REPO / "sdk" / "corridor_sdk" / "contract.json").read_text())
    assert out["sizes"] == {n: m["size"] for n, m in contract["MESSAGES"].items()}
    assert out["tasks"] == contract["TASK_NAMES"] == ["reach", "push", "pick_place"]
    assert out["loaded"] == []


def test_task_names_columns_and_the_wilson_interval_have_one_definition():
    from corridor_sdk import wire

    from corridor_lerobot import evaluate, export
    from corridor_lerobot.repo import project_module

    assert export.TASK_NAMES == list(wire.TASK_NAMES)
    assert evaluate.TASK_IDS == {n: i for i, n in enumerate(wire.TASK_NAMES)}
    stats = project_module("stats")
    assert evaluate.wilson is stats.wilson and evaluate.wilson(37, 100) == stats.wilson(37, 100)
    assert (REPO / "model" / "train" / "python" / "corridor_vla" / "stats.py").exists()
    assert ctypes.sizeof(wire.ActionChunk) == wire.CONTRACT["MESSAGES"]["ActionChunk"]["size"]


def test_the_iceoryx2_bindings_are_the_sdk_s_and_the_main_venv_s():
    def pin(path: Path) -> str:
        m = re.search(r"^iceoryx2==(\S+)", path.read_text(), re.M)
        assert m, path
        return m.group(1)

    want = pin(REPO / "scripts" / "requirements-train.txt")
    assert pin(REPO / "scripts" / "requirements-lerobot.txt") == want
    assert version("iceoryx2") == want
    # The SDK's own requirement admits that version (iceoryx2>=0.10,<0.11).
    dep = re.search(r'"iceoryx2>=([\d.]+),<([\d.]+)"', (REPO / "sdk" / "pyproject.toml").read_text())
    assert dep, "sdk/pyproject.toml: no iceoryx2 requirement"
    lo, hi = (tuple(int(x) for x in v.split(".")) for v in dep.groups())
    assert lo <= tuple(int(x) for x in want.split(".")) < hi, (dep.groups(), want)

"""What the LeRobot suite (``make test-lerobot``, its own Python 3.12 venv, not part of ``make test``)
depends on from this repository, checked here under ``make test``: the wire-contract snapshot its
stand-in extension is built from is the real extension's exports, and with that stand-in in place
of the extension the SDK imports and its mirrors pass their layout checks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[3]
LEROBOT = REPO / "model" / "train" / "lerobot"
sys.path.insert(0, str(LEROBOT))

from corridor_lerobot import contract  # noqa: E402


def test_the_lerobot_snapshot_is_what_the_extension_exports():
    live = contract.live_contract(Path(sys.executable))
    assert live is not None, "the extension's contract could not be dumped (make ext)"
    snap = contract.load_snapshot()
    assert live == snap, (f"stale {contract.SNAPSHOT}: regenerate it with `{sys.executable} {contract.__file__} --write` "
                          f"(differs in {contract._diff(live, snap)})")


def test_the_sdk_imports_on_the_stand_in_and_its_mirrors_match():
    """In a fresh interpreter, the stand-in put where the extension would be (as in .venv-lerobot)."""
    code = (f"import sys, json, ctypes; sys.path.insert(0, {str(LEROBOT)!r}); "
            "from corridor_lerobot import contract; "
            "sys.path.insert(0, str(contract.SDK_PATH)); "
            "sys.modules['corridor_vla._corridor'] = contract.stand_in(contract.load_snapshot()); "
            "from corridor_vla import sdk, wire; "
            "print(json.dumps({n: ctypes.sizeof(c) for n, c in wire.MESSAGES.items()}))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    sizes = json.loads(r.stdout.strip().splitlines()[-1])
    assert sizes == {n: m["size"] for n, m in contract.load_snapshot()["MESSAGES"].items()}


def test_the_stand_ins_cameras_hash_is_the_extensions():
    from corridor_vla import _corridor

    m = contract.stand_in(contract.load_snapshot())
    for names in ([], ["front"], ["front", "side"], ["side", "front"], ["wrist ü"]):
        assert m.cameras_hash(names) == _corridor.cameras_hash(names), names

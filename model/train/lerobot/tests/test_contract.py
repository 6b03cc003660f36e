"""corridor_lerobot.contract: corridor_vla.sdk in Python 3.12 without the compiled extension."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO, missing


def _main_python() -> Path:
    from corridor_lerobot import contract

    if contract.live_contract() is None:
        missing(f"the main .venv's corridor_vla extension is not built ({contract.MAIN_PYTHON}; make ext)")
    return contract.MAIN_PYTHON


def test_the_snapshot_is_what_the_rust_extension_exports():
    from corridor_lerobot import contract

    _main_python()
    live, snap = contract.live_contract(), contract.load_snapshot()
    assert live == snap, f"stale {contract.SNAPSHOT.name}: regenerate with .venv/bin/python {contract.__file__} --write"


def test_the_sdk_imports_and_its_mirrors_match_the_snapshot():
    """In a fresh interpreter of this (LeRobot) venv: the SDK imports; the mirrors were checked by
    corridor_vla.wire against the snapshot's tables and layout hashes."""
    code = ("import json; from corridor_lerobot import contract; how = contract.install(); "
            "from corridor_vla import sdk, wire; import ctypes; "
            "print(json.dumps({'how': how, 'sizes': {n: ctypes.sizeof(c) for n, c in wire.MESSAGES.items()}, "
            "'tasks': list(wire.TASK_NAMES), 'py': list(__import__('sys').version_info[:2])}))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       cwd=str(Path(__file__).parent))
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    from corridor_lerobot import contract

    snap = contract.load_snapshot()
    assert out["sizes"] == {n: m["size"] for n, m in snap["MESSAGES"].items()}
    assert out["tasks"] == snap["TASK_NAMES"] == ["reach", "push", "pick_place"]
    if tuple(out["py"]) >= (3, 12):
        assert out["how"].startswith("stand-in"), out["how"]


def test_a_tampered_snapshot_is_refused_by_the_layout_check(tmp_path, monkeypatch):
    """A field moved in the snapshot: corridor_vla.wire refuses to build the mirror."""
    from corridor_lerobot import contract

    snap = contract.load_snapshot()
    f = snap["MESSAGES"]["Observation"]["fields"]
    f[0]["offset"], f[1]["offset"] = f[1]["offset"], f[0]["offset"]
    p = tmp_path / "wire_contract.json"
    p.write_text(json.dumps(snap))
    code = (f"from corridor_lerobot import contract; contract.SNAPSHOT = __import__('pathlib').Path({str(p)!r}); "
            "contract.install(check_live=False); import corridor_vla.wire")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "WireLayoutError" in r.stderr, r.stderr[-2000:]


def test_a_stale_snapshot_is_refused_when_the_extension_is_there(tmp_path):
    from corridor_lerobot import contract

    _main_python()
    snap = contract.load_snapshot()
    snap["T_MAX"] = snap["T_MAX"] + 1
    p = tmp_path / "wire_contract.json"
    p.write_text(json.dumps(snap))
    code = (f"from corridor_lerobot import contract; contract.SNAPSHOT = __import__('pathlib').Path({str(p)!r}); "
            "contract.install()")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "StaleContractError" in r.stderr and "T_MAX" in r.stderr, r.stderr[-2000:]


def test_the_stand_in_selects_the_anchors_the_rust_extension_selects(tmp_path):
    """select_anchors is how the SDK derives a chunk's anchors: the numpy port must agree with Rust."""
    from corridor_lerobot import contract

    py = _main_python()
    rng = np.random.default_rng(7)
    paths = []
    for t in (50, 20, 8, 3):
        v = np.cumsum(rng.normal(size=(40, t, 3)), axis=1) * 4e-4 + rng.normal(size=(40, t, 3)) * 2e-4
        paths.append(v.astype(np.float32).astype(np.float64))
    line = np.zeros((1, 20, 3))
    line[0, :, 0] = 0.003
    paths.append(line)
    for i, p in enumerate(paths):
        np.save(tmp_path / f"p{i}.npy", p)
    code = ("import sys, numpy as np; from corridor_vla import select_anchors; d = sys.argv[1]; "
            f"[np.save(f'{{d}}/r{{i}}.npy', select_anchors(np.load(f'{{d}}/p{{i}}.npy'), 3, 'rdp', 1e-3)[0]) for i in range({len(paths)})]")
    r = subprocess.run([str(py), "-c", code, str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    m = contract.stand_in(contract.load_snapshot())
    for i, p in enumerate(paths):
        want = np.load(tmp_path / f"r{i}.npy")
        got, _ = m.select_anchors(p, 3, "rdp", 1e-3)
        np.testing.assert_array_equal(got, want, err_msg=f"path set {i}")


def test_the_iceoryx2_bindings_are_the_versions_of_the_main_venv():
    def pin(path: Path) -> str:
        m = re.search(r"^iceoryx2==(\S+)", path.read_text(), re.M)
        assert m, path
        return m.group(1)

    want = pin(REPO / "scripts" / "requirements-train.txt")
    assert pin(REPO / "scripts" / "requirements-lerobot.txt") == want
    from importlib.metadata import version

    assert version("iceoryx2") == want

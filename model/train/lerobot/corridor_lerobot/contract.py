"""The project's Python SDK (``corridor_vla.sdk``) in .venv-lerobot, without the compiled extension.

``corridor_vla`` takes the wire contract (message layouts, capacities, column layout, names) and
the anchor selection from its pyo3 extension ``corridor_vla._corridor``, which ``make ext`` builds
for the main .venv's Python 3.11 only; lerobot 0.6.1 needs Python >= 3.12. :func:`install` puts a
stand-in ``corridor_vla._corridor`` into ``sys.modules`` before ``corridor_vla`` is imported, so
that ``corridor_vla.wire`` and ``corridor_vla.sdk`` import unchanged:

- the contract is ``wire_contract.json`` beside this file: a dump of the real extension's exports
  (``python contract.py --dump``, run by the main .venv's Python: written by the Rust crate, not
  by hand). ``corridor_vla.wire`` builds its ctypes mirrors from it and checks every offset and
  the layout hash as usual; and when the main .venv's extension is present, :func:`install`
  compares the snapshot with a fresh dump and refuses a stale one (:class:`StaleContractError`);
- ``select_anchors`` is ``corridor_vla.reference.select_anchors``, the numpy port of the Rust
  selection that the main test suite checks against the extension;
- the training losses are not provided (they raise): the SDK does not use them.

When a real extension for this Python is importable (someone built it for 3.12), it is used and
nothing is stood in.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import types
from pathlib import Path
from typing import Any, Dict, Optional

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[3]
SNAPSHOT = HERE / "wire_contract.json"
#: The main .venv's Python, whose ``corridor_vla`` has the extension (``make ext``).
MAIN_PYTHON = REPO / ".venv" / "bin" / "python"
SDK_PATH = REPO / "model" / "train" / "python"

# The names of the extension's contract exports (corridor_vla.wire and corridor_vla.sdk read these).
_CONSTANTS = ["T_MAX", "K_MAX", "D_MAX", "JOINTS_MAX", "LAYOUT", "OBS_FLAG_REQUEST_CHUNK", "OBS_FLAG_EPISODE_START", "OBS_FLAG_SIM_CLOCK", "PLAN_COLS",
              "EXECUTOR_STATE_NAMES", "EXECUTOR_STATES", "FAULT_NAMES", "CHUNK_ERROR_CLASSES", "FAULT_COUNTERS",
              "TASK_NAMES", "STATE_FIELD_NAMES", "SELECTION_NAMES", "DEFAULT_RDP_EPSILON", "SPACE_NAMES", "CORRIDOR_KEYS", "MESSAGES",
              "VIEWS_MAX", "IMAGE_CHANNELS", "IMAGE_PIXELS_MAX", "__version__"]


class StaleContractError(RuntimeError):
    """The snapshot differs from what the Rust extension exports now."""


def _plain(x: Any) -> Any:
    """JSON-able copy (tuples as lists, keys as strings)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def dump_extension() -> Dict[str, Any]:
    """The contract exports of the importable real extension (run in the main .venv)."""
    from corridor_vla import _corridor as c

    out = {name: _plain(getattr(c, name)) for name in _CONSTANTS}
    out["state_field_widths"] = {str(n): _plain(c.state_field_widths(n)) for n in range(1, c.JOINTS_MAX + 1)}
    return out


def live_contract(python: Path = MAIN_PYTHON, timeout_s: float = 60.0) -> Optional[Dict[str, Any]]:
    """A fresh dump from ``python``'s extension, or None when that Python or its extension is missing."""
    if not Path(python).exists():
        return None
    env = dict(os.environ, PYTHONPATH=str(SDK_PATH))
    r = subprocess.run([str(python), str(Path(__file__).resolve()), "--dump"], capture_output=True, text=True,
                       timeout=timeout_s, env=env)
    if r.returncode != 0:
        return None
    return json.loads(r.stdout)


def load_snapshot(path: Optional[Path] = None) -> Dict[str, Any]:
    return json.loads(Path(path or SNAPSHOT).read_text())


def _diff(a: Dict[str, Any], b: Dict[str, Any]) -> str:
    keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    return ", ".join(keys)


def _unavailable(name: str):
    def f(*_a, **_k):
        raise NotImplementedError(f"corridor_vla.{name} needs the compiled extension (the main .venv, make ext); "
                                  "the .venv-lerobot stand-in provides the wire contract and select_anchors only")
    f.__name__ = name
    return f


def stand_in(contract: Dict[str, Any]) -> types.ModuleType:
    """A module with the extension's contract exports and the numpy ``select_anchors``."""
    m = types.ModuleType("corridor_vla._corridor", "stand-in for the corridor_vla extension (corridor_lerobot.contract)")
    for name in _CONSTANTS:
        setattr(m, name, contract[name])
    widths = contract["state_field_widths"]

    def state_field_widths(n_joints: int) -> Dict[str, int]:
        if str(n_joints) not in widths:
            raise ValueError(f"n_joints = {n_joints} is not in 1..={contract['JOINTS_MAX']}")
        return dict(widths[str(n_joints)])

    def select_anchors(dp, k, mode="rdp", epsilon=contract["DEFAULT_RDP_EPSILON"], threads=None):
        import numpy as np

        # corridor_vla.reference is pure numpy; imported from its file so that the package
        # corridor_vla (whose __init__ imports this module) is not needed for it
        ref = sdk_file("reference")
        a = np.asarray(dp, dtype=np.float64)
        if a.ndim != 3 or a.shape[2] != 3:
            raise ValueError(f"dp must have shape (B, T, 3), got {a.shape}")
        if not 1 <= int(k) <= a.shape[1]:
            raise ValueError(f"k = {k} anchors exceed the chunk length T = {a.shape[1]} of dp")
        idx, err = ref.select_anchors(a, int(k), mode, float(epsilon))
        return np.asarray(idx, dtype=np.int64), np.asarray(err, dtype=np.float64)

    def cameras_hash(names) -> int:
        # corridor::msg::cameras_hash: FNV-1a 64 of each name's UTF-8 bytes and a 0 byte, in order
        h = 0xCBF29CE484222325
        for b in b"".join(str(n).encode() + b"\0" for n in names):
            h = ((h ^ b) * 0x100000001B3) & ((1 << 64) - 1)
        return h

    m.state_field_widths = state_field_widths
    m.select_anchors = select_anchors
    m.cameras_hash = cameras_hash
    for name in ("corridor_width", "corridor_loss", "anchor_loss", "corridor_section", "example_bytes", "frame_check",
                 "observation_digest"):
        setattr(m, name, _unavailable(name))
    m.STAND_IN = True
    return m


_FILES: Dict[str, types.ModuleType] = {}


def sdk_file(name: str) -> types.ModuleType:
    """``corridor_vla/<name>.py`` loaded from its file, for the package's numpy- or stdlib-only
    modules (``reference``, ``stats``): the package ``corridor_vla`` (whose ``__init__`` imports the
    extension) is not needed for them."""
    if name not in _FILES:
        import importlib.util

        spec = importlib.util.spec_from_file_location(f"corridor_lerobot._{name}", SDK_PATH / "corridor_vla" / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        _FILES[name] = mod
    return _FILES[name]


def task_names() -> tuple:
    """The task names by ``Observation.task_id`` (``corridor::msg`` task ids), from the snapshot."""
    return tuple(load_snapshot()["TASK_NAMES"])


def _real_extension_importable() -> bool:
    import importlib.machinery

    d = SDK_PATH / "corridor_vla"
    return any((d / f"_corridor{s}").exists() for s in importlib.machinery.EXTENSION_SUFFIXES)


def install(check_live: bool = True) -> str:
    """Make ``import corridor_vla.sdk`` work in this interpreter; returns how (one line).

    Puts ``model/train/python`` on ``sys.path`` and, unless a real extension for this Python
    exists, the stand-in module into ``sys.modules``. ``check_live``: compare the snapshot with the
    main .venv's extension when that exists (StaleContractError when they differ)."""
    if str(SDK_PATH) not in sys.path:
        sys.path.insert(0, str(SDK_PATH))
    if "corridor_vla._corridor" in sys.modules:
        m = sys.modules["corridor_vla._corridor"]
        return "stand-in (already installed)" if getattr(m, "STAND_IN", False) else "the compiled extension"
    if _real_extension_importable():
        return "the compiled extension"
    snap = load_snapshot()
    how = f"stand-in from {SNAPSHOT.name} (extension {snap['__version__']})"
    if check_live:
        live = live_contract()
        if live is not None:
            if live != snap:
                raise StaleContractError(f"{SNAPSHOT} differs from the Rust extension's exports ({_diff(live, snap)}): "
                                         f"regenerate it with `.venv/bin/python {Path(__file__).resolve()} --write`")
            how += ", checked against the main .venv's extension"
        else:
            how += ", not checked (no main .venv extension: make ext)"
    sys.modules["corridor_vla._corridor"] = stand_in(snap)
    return how


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description="dump the corridor_vla extension's wire contract (run with the main .venv)")
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--dump", action="store_true", help="print it as JSON")
    g.add_argument("--write", action="store_true", help=f"write {SNAPSHOT}")
    a = ap.parse_args(argv)
    sys.path.insert(0, str(SDK_PATH))
    c = dump_extension()
    text = json.dumps(c, indent=1, sort_keys=True)
    if a.write:
        SNAPSHOT.write_text(text + "\n")
        print(f"wrote {SNAPSHOT}")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

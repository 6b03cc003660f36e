"""Where this package sits in the repository, and the project's stdlib-only modules it reuses.

``corridor_lerobot`` talks to the executor through ``corridor_sdk`` (``pip install ./sdk``, pure
Python: the wire contract and the anchor selection with no compiled extension). What it reuses of
``corridor_vla`` is plain Python with no dependency (``stats``, the project's one Wilson
interval); :func:`project_module` loads such a file by itself, so that the package
``corridor_vla`` (whose ``__init__`` imports the compiled extension, built for the main .venv's
Python only) is not needed for it.
"""

from __future__ import annotations

import importlib.util
import types
from pathlib import Path
from typing import Dict

REPO = Path(__file__).resolve().parents[4]
_PROJECT = REPO / "model" / "train" / "python" / "corridor_vla"
_LOADED: Dict[str, types.ModuleType] = {}


def project_module(name: str) -> types.ModuleType:
    """``corridor_vla/<name>.py`` loaded from its file (for a stdlib-only module such as ``stats``)."""
    if name not in _LOADED:
        spec = importlib.util.spec_from_file_location(f"corridor_lerobot._{name}", _PROJECT / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        _LOADED[name] = mod
    return _LOADED[name]

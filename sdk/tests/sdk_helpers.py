"""Shared by the SDK's tests: the project binaries they run against, and how a missing one is
reported (a skip; a failure under ``CORRIDOR_STRICT=1``, as ``make test`` sets it)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
STRICT = bool(os.environ.get("CORRIDOR_STRICT"))


def missing(reason: str) -> None:
    """Skip (or fail under CORRIDOR_STRICT=1) for a missing binary or package."""
    if STRICT:
        pytest.fail(reason)
    pytest.skip(reason)


def executor() -> Path:
    """corridor-executor: ``$CORRIDOR_EXECUTOR``, ``$CARGO_TARGET_DIR/{release,debug}``, ``target/{release,debug}``."""
    env = os.environ.get("CORRIDOR_EXECUTOR")
    if env:
        if not Path(env).exists():
            missing(f"CORRIDOR_EXECUTOR={env} does not exist")
        return Path(env)
    roots = [Path(os.environ["CARGO_TARGET_DIR"])] if os.environ.get("CARGO_TARGET_DIR") else []
    roots.append(REPO / "target")
    for root in roots:
        for prof in ("release", "debug"):
            p = root / prof / "corridor-executor"
            if p.exists():
                return p
    missing("corridor-executor not built (cargo build --release -p corridor-executor-app --bin corridor-executor)")
    raise AssertionError("unreachable")


def native_env(env: dict) -> dict:
    """``env`` with the project's MuJoCo and ONNX Runtime on the loader path (a binary built into
    another target folder than ``target/`` does not find ``.native/`` by its rpath)."""
    native = REPO / ".native"
    libs = [str(native / "mujoco" / "lib"), str(native / "onnxruntime" / "lib")]
    return {**env, "LD_LIBRARY_PATH": os.pathsep.join(libs + ([env["LD_LIBRARY_PATH"]] if env.get("LD_LIBRARY_PATH") else []))}

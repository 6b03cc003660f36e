"""The README's "Install the SDK", as a new user runs it: in a fresh venv (no cargo on the PATH, no
torch, nothing of the repository on the path), ``pip install ./sdk`` takes numpy and iceoryx2 from
the package registry, and the README's example, extracted from README.md itself, drives
``corridor-executor --clock sim --task reach --episodes 3`` to 3 successes of 3.

pip keeps its normal cache (``~/.cache/pip``), so after the first run the install reads the wheels
from there. The executor binary is looked up as in model/train/tests (``$CORRIDOR_EXECUTOR``,
``$CARGO_TARGET_DIR``, ``target/``); missing, the test skips, and fails under ``CORRIDOR_STRICT=1``
(``make test`` builds it first).
"""

from __future__ import annotations

import ast
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

from sdk_helpers import REPO, executor, missing, native_env

README = REPO / "README.md"


def readme_install_section() -> str:
    text = README.read_text()
    m = re.search(r"^## Install the SDK\n(.*?)(?=^## )", text, re.M | re.S)
    assert m, "README.md has no '## Install the SDK' section"
    return m.group(1)


def readme_blocks() -> tuple:
    """The section's pip line and its Python example, as the README shows them."""
    sec = readme_install_section()
    sh = re.findall(r"```sh\n(.*?)```", sec, re.S)
    py = re.findall(r"```python\n(.*?)```", sec, re.S)
    assert len(py) == 1, f"expected one python block in README's Install the SDK, found {len(py)}"
    pip = [ln.split("#")[0].strip() for b in sh for ln in b.splitlines() if ln.strip().startswith("pip install")]
    assert pip == ["pip install ./sdk"], pip
    return pip[0], py[0]


def test_the_readme_shows_one_pip_line_and_a_short_example_of_corridor_sdk():
    pip, example = readme_blocks()
    assert "from corridor_sdk import Policy, serve" in example
    assert len(example.splitlines()) <= 20, "keep the README's example short; details go in docs/sdk.md"
    ast.parse(example)


def _fresh_env(venv: Path) -> dict:
    """What a new user's shell has: the venv and the system's binaries, no cargo, no PYTHONPATH."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV", "CARGO", "RUSTUP"))}
    env["PATH"] = os.pathsep.join([str(venv / "bin"), "/usr/local/bin", "/usr/bin", "/bin"])
    return env


def _pip_install(pip_line: str, venv: Path, env: dict, cwd: Path) -> None:
    """The README's pip line, run in ``cwd`` (a copy of the repository's sdk/ is there)."""
    cmd = [str(venv / "bin" / "python"), "-m", *pip_line.split(), "--disable-pip-version-check", "--quiet"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=env, cwd=cwd)
    if r.returncode != 0 and re.search(r"(?i)could not find a version|connection|network|resolve host|timed out", r.stderr):
        # Not the package's fault; still a failure under make test (CORRIDOR_STRICT): the registry is required.
        missing(f"pip could not reach the package registry: {r.stderr.strip().splitlines()[-1]}")
    assert r.returncode == 0, r.stderr[-3000:]


def test_pip_install_sdk_in_a_fresh_venv_runs_the_readme_example_3_of_3(tmp_path):
    exe = executor()
    pip_line, example = readme_blocks()
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    env = _fresh_env(venv)
    assert shutil.which("cargo", path=env["PATH"]) is None, "the fresh environment must not have cargo"
    # A user's clone, outside the repository: nothing imports from the source tree, and pip's
    # in-place build writes nothing into it.
    work = tmp_path / "user"
    shutil.copytree(REPO / "sdk", work / "sdk", ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__", "tests"))
    _pip_install(pip_line, venv, env, work)

    py = str(venv / "bin" / "python")
    probe = ("import importlib.util, json, corridor_sdk, numpy, iceoryx2; "
             "print(json.dumps({'file': corridor_sdk.__file__, 'torch': importlib.util.find_spec('torch') is not None, "
             "'corridor_vla': importlib.util.find_spec('corridor_vla') is not None}))")
    r = subprocess.run([py, "-c", probe], capture_output=True, text=True, timeout=120, env=env, cwd=work)
    assert r.returncode == 0, r.stderr[-3000:]
    info = json.loads(r.stdout)
    assert info["file"].startswith(str(venv)), info  # the installed copy, not the source tree
    assert not info["torch"] and not info["corridor_vla"], info

    (work / "example.py").write_text(example)
    prefix = f"sdk-install-{os.getpid()}-{time.monotonic_ns() % 10**9}"
    summary = tmp_path / "executor.json"
    ex = subprocess.Popen([str(exe), "--clock", "sim", "--task", "reach", "--episodes", "3", "--prefix", prefix,
                           "--summary-json", str(summary)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                          env=native_env(dict(os.environ)))
    try:
        pol = subprocess.run([py, "example.py", prefix], capture_output=True, text=True, timeout=300, env=env, cwd=work)
        rc_exec = ex.wait(timeout=120)
    finally:
        if ex.poll() is None:
            ex.kill()
            ex.wait()
    assert pol.returncode == 0, pol.stderr[-3000:]
    assert rc_exec == 0, ex.stderr.read()[-3000:]
    rep = json.loads(summary.read_text())
    served = ast.literal_eval(pol.stdout.strip().splitlines()[-1])  # the example prints the serve summary
    assert len(rep["episodes"]) == 3 and sum(bool(e["success"]) for e in rep["episodes"]) == 3, rep["episodes"]
    assert rep["faults"] == {} and rep["chunks_accepted"] == served["chunks_sent"] > 0, (rep, served)
    assert served["episodes_started"] == 3, served

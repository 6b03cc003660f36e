"""The SDK's example policy drives a Franka: ``model/train/examples/byop_example.py``, unchanged,
against ``corridor-executor --robot franka`` and franky-sim (an FR3 on MuJoCo behind the libfranka
protocol, from ``.venv-franka``: ``make setup-franka``), the robot's state packets the clock. Three
reach episodes succeed, every chunk is accepted, and no command the executor sent would have been
refused by a real FR3 (the stream check's excess counts are zero)."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
import threading
import time

from sdk_helpers import REPO, executor, missing, native_env

FRANKY = REPO / ".venv-franka" / "bin" / "franky-sim"
EXAMPLE = REPO / "model" / "train" / "examples" / "byop_example.py"


def _start_franky(host: str) -> subprocess.Popen:
    if not FRANKY.exists():
        missing(f"{FRANKY} not found: run `make setup-franka`")
    sim = subprocess.Popen([str(FRANKY), "--simulator", "mujoco", "--hostname", host], stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    up = threading.Event()

    def read() -> None:
        assert sim.stdout is not None
        for line in sim.stdout:
            if "Connect to the server using" in line:
                up.set()

    threading.Thread(target=read, daemon=True).start()
    if not up.wait(60):
        sim.kill()
        raise AssertionError(f"franky-sim did not come up on {host} within 60 s")
    return sim


def test_the_sdk_example_drives_the_fr3_in_franky_sim(tmp_path):
    exe = executor()
    # A loopback address of this test's own (the Rust suites use 127.0.80-179.x).
    host = f"127.0.{180 + os.getpid() % 50}.9"
    sim = _start_franky(host)
    prefix = f"sdk-franka-{os.getpid()}-{time.monotonic_ns() % 10**9}"
    summary = tmp_path / "executor.json"
    try:
        ex = subprocess.Popen([str(exe), "--robot", "franka", "--franka-host", host, "--franka-state-timeout-ms", "500",
                               "--task", "reach", "--episodes", "3", "--seed", "1000", "--prefix", prefix, "--summary-json", str(summary)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=native_env(dict(os.environ)))
        try:
            # The package from this checkout (installed or not).
            path = os.pathsep.join([str(REPO / "sdk")] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else []))
            pol = subprocess.run([sys.executable, str(EXAMPLE), prefix], capture_output=True, text=True, timeout=180,
                                 env={**os.environ, "PYTHONPATH": path})
            rc_exec = ex.wait(timeout=120)
        finally:
            if ex.poll() is None:
                ex.kill()
                ex.wait()
    finally:
        sim.kill()
        sim.wait()
    assert pol.returncode == 0, pol.stderr[-3000:]
    assert rc_exec == 0, ex.stderr.read()[-3000:] if ex.stderr else rc_exec
    rep = json.loads(summary.read_text())
    served = ast.literal_eval(pol.stdout.strip().splitlines()[-1])  # the example prints the serve summary
    assert len(rep["episodes"]) == 3 and all(e["success"] for e in rep["episodes"]), rep["episodes"]
    assert rep["faults"] == {} and rep["chunks_accepted"] == served["chunks_sent"] > 0, (rep["faults"], served)
    link = rep["robot_link"]
    assert link["stream_excess"] == [0, 0, 0, 0], link

"""corridor_lerobot.bench_grpc: LeRobot's gRPC transport between two processes, the JSON schema the
side-by-side table reads."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def test_a_short_run_writes_the_schema(tmp_path):
    out = tmp_path / "b.json"
    r = subprocess.run([sys.executable, "-m", "corridor_lerobot.bench_grpc", "--iters", "30", "--warmup", "5", "--json", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    d = json.loads(out.read_text())
    assert d == json.loads(r.stdout.strip().splitlines()[-1])
    assert d["transport"] == "lerobot-grpc" and d["iters"] == 30 and isinstance(d["load"], float)
    for key in ("handoff_us", "roundtrip_us"):
        p = d[key]
        assert set(p) == {"p50", "p90", "p99"}, p
        assert 0 < p["p50"] <= p["p90"] <= p["p99"] < 10e6, p
    assert d["payload"]["T"] == 50 and d["payload"]["D"] == 10 and d["payload"]["K"] == 3
    # pickled torch TimedActions: far more than the 50 x 10 x 4 bytes of the chunk itself
    assert d["payload"]["chunk_bytes"] > 50 * 10 * 4


@pytest.mark.without_lerobot
def test_bad_arguments_are_refused():
    r = subprocess.run([sys.executable, "-m", "corridor_lerobot.bench_grpc", "--iters", "0"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "--iters must be >= 1" in r.stderr

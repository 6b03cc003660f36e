"""Success rate of a LeRobot checkpoint driving ``corridor-executor`` through the SDK (lockstep).

    .venv-lerobot/bin/python -m corridor_lerobot.evaluate --checkpoint OUT/checkpoints/last/pretrained_model \\
        --task reach --episodes 100 --seed 1000 [--json runs/lerobot-eval/reach.json]

Starts ``corridor-executor --clock sim --task T --episodes N --seed S --reset-latch-each-episode``
(MuJoCo, lockstep simulated time: episode i has scene seed S + i; a latch is reset at each
episode so that the episodes are independent) on a private prefix, serves the policy
(:mod:`corridor_lerobot.serve`) in this process until the executor leaves, and reads the
executor's own summary: success is the task predicate of the executor, not ours. Prints one JSON
line with the success count, the rate and its Wilson 95 % interval, the chunk counts, faults
and wall time. ``--data`` (a sim-bridge recording) checks that no evaluation seed of the task
was recorded for training.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

from corridor_sdk.wire import TASKS

from .repo import REPO, project_module

TASK_IDS = dict(TASKS)  # Observation.task_id of each task (the Rust contract's)

wilson = project_module("stats").wilson  # corridor_vla.stats.wilson, the project's one Wilson interval


def executor_path() -> Path:
    env = os.environ.get("CORRIDOR_EXECUTOR")
    if env:
        return Path(env)
    for prof in ("release", "debug"):
        p = REPO / "target" / prof / "corridor-executor"
        if p.exists():
            return p
    raise FileNotFoundError("corridor-executor is not built (cargo build --release -p corridor-executor-app --bin corridor-executor)")


def training_seeds(data: Path, task: str) -> set:
    import pyarrow.parquet as pq

    t = pq.read_table(Path(data) / "data.parquet", columns=["task_index", "seed"])
    ti, sd = t.column("task_index").to_pylist(), t.column("seed").to_pylist()
    return {s for a, s in zip(ti, sd) if a == TASK_IDS[task]}


def evaluate(checkpoint: Path, task: str, episodes: int, seed: int, prefix: Optional[str] = None, steps: Optional[int] = None,
             out_dir: Optional[Path] = None, executor: Optional[Path] = None, timeout_s: float = 3600.0) -> dict:
    from .serve import make, sdk

    S = sdk()
    prefix = prefix or f"lerobot-eval-{os.getpid()}-{time.monotonic_ns() % 10**9}"
    out_dir = Path(out_dir or f"/tmp/lr-eval-{prefix}")
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = out_dir / "executor_summary.json"
    pol = make(checkpoint, steps)
    exe = Path(executor or executor_path())
    cmd = [str(exe), "--plant", "mujoco", "--clock", "sim", "--task", task, "--episodes", str(episodes), "--seed", str(seed),
           "--reset-latch-each-episode", "--prefix", prefix, "--output", "jsonl", "--summary-json", str(summary)]
    t0 = time.monotonic()
    with open(out_dir / "executor.stdout", "w") as fo, open(out_dir / "executor.stderr", "w") as fe:
        proc = subprocess.Popen(cmd, stdout=fo, stderr=fe)
        try:
            s = S.serve(pol, prefix=prefix, mode="lockstep", connect_timeout_s=60, idle_timeout_s=60, duration_s=timeout_s)
            rc = proc.wait(timeout=120)
        finally:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
    wall = time.monotonic() - t0
    if rc != 0:
        raise RuntimeError(f"corridor-executor exited {rc}: {(out_dir / 'executor.stderr').read_text()[-2000:]}")
    rep = json.loads(summary.read_text())
    eps = rep["episodes"]
    n = len(eps)
    k = sum(1 for e in eps if e.get("success"))
    lo, hi = wilson(k, n)
    return {
        "policy": f"lerobot-{pol.cfg.type}", "checkpoint": str(checkpoint), "task": task, "seeds": [seed, seed + n - 1],
        "episodes": n, "successes": k, "success_rate": round(k / n, 4) if n else None,
        "wilson95": [round(lo, 4), round(hi, 4)], "chunk_steps": pol.t,
        "chunks_sent": s.chunks_sent, "chunks_accepted": rep.get("chunks_accepted"), "faults": rep.get("faults"),
        "rows": pol.rows, "rows_limited": pol.rows_limited, "gripper_clamped": pol.gripper_clamped, "stop_reason": s.stop_reason,
        "act_ms_p50": s.act_ms_p50, "wall_s": round(wall, 1), "load": round(os.getloadavg()[0], 2),
        "executor_summary": str(summary),
    }


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m corridor_lerobot.evaluate", description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", type=Path, required=True)
    ap.add_argument("--task", choices=sorted(TASK_IDS), default="reach")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1000, help="scene seed of the first episode (episode i: seed + i)")
    ap.add_argument("--steps", type=int, help="rows of each predicted chunk sent (default: the policy's n_action_steps)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--data", type=Path, help="the training recording: refuse evaluation seeds that were recorded")
    ap.add_argument("--out-dir", type=Path, help="executor logs and summary (default /tmp/lr-eval-PREFIX)")
    ap.add_argument("--json", type=Path, help="also write the result here")
    a = ap.parse_args(argv)
    import logging

    import torch

    torch.set_num_threads(a.threads)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if a.data is not None:
        seen = training_seeds(a.data, a.task) & set(range(a.seed, a.seed + a.episodes))
        if seen:
            print(f"corridor_lerobot.evaluate: error: seeds {sorted(seen)[:5]}... of {a.task} are in the training data {a.data}",
                  file=sys.stderr)
            return 2
    res = evaluate(a.checkpoint, a.task, a.episodes, a.seed, steps=a.steps, out_dir=a.out_dir)
    if a.data is not None:
        res["held_out_checked_against"] = str(a.data)
    text = json.dumps(res)
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

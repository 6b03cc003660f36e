#!/usr/bin/env python3
"""Inference latency as an evaluation condition: success, corridor stops, latches and the
plans' seams per task, for simulated latencies D and three ways of handling them (drop the
steps that passed, LeRobot's aggregation, real-time chunking), through `corridor run` in
lockstep (`corridor-policy --latency-ms D --chunking MODE`: reproducible, independent of load);
`rtc-inpaint` and `rtc-pull` are real-time chunking with a guided sampler instead of the catch-up.
Writes <out>/results.json and <out>/table.md (the README's latency table).

    python3 scripts/latency_study.py --episodes 100                     # the full table (--resume: go on)
    python3 scripts/latency_study.py --latencies 300 --modes rtc --tasks pick_place --episodes 5

Stdlib only; needs the release binaries (see scripts/heldout_eval.py). A wall-clock row:
`--clock wall --latencies 300` (timing then depends on the machine).
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _heldout():
    # The held-out evaluation's one-run aggregation, loaded by path (a script, not a package).
    spec = importlib.util.spec_from_file_location("heldout_eval", ROOT / "scripts/heldout_eval.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


H = _heldout()
# Each way of handling the latency: its label and the `corridor-policy` options that select it.
MODES = {
    "drop": ("(a) drop passed steps", ["--chunking=drop"]),
    "aggregate": ("(b) LeRobot aggregation", ["--chunking=aggregate"]),
    "rtc": ("(c) real-time chunking: frozen prefix, catch-up", ["--chunking=rtc"]),
    "rtc-inpaint": ("(c′) RTC, inpainting the frozen rows, no catch-up", ["--chunking=rtc", "--rtc-guidance=inpaint", "--rtc-catch-up=0"]),
    "rtc-pull": ("(c″) RTC, the paper's pull over 4 more steps", ["--chunking=rtc", "--rtc-guidance=pull", "--rtc-horizon=4", "--rtc-catch-up=0"]),
}


def cell(r: dict) -> str:
    lo, hi = r["wilson95"]
    return f"{100 * r['rate']:.0f} % ({100 * lo:.0f}–{100 * hi:.0f})"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bundle", default="model/bundles/default")
    ap.add_argument("--tasks", default=",".join(H.TASKS))
    ap.add_argument("--latencies", default="0,100,200,300,500", help="ms, comma-separated")
    ap.add_argument("--modes", default="drop,aggregate,rtc,rtc-inpaint")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1000, help="first held-out scene seed")
    ap.add_argument("--clock", choices=["sim", "wall"], default="sim")
    ap.add_argument("--out", default="runs/latency")
    ap.add_argument("--resume", action="store_true", help="reuse the cells a previous run of the same commands finished in --out")
    a = ap.parse_args()
    exe = ROOT / "target/release/corridor"
    if not exe.exists():
        print(f"error: {exe} not built (see scripts/heldout_eval.py --help)", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    tasks, modes = a.tasks.split(","), a.modes.split(",")
    lats = [int(x) for x in a.latencies.split(",")]
    for m in modes:
        if m not in MODES:
            print(f"error: mode {m!r} not in {list(MODES)}", file=sys.stderr)
            return 2
    results = {"bundle": a.bundle, "seed": a.seed, "episodes": a.episodes, "clock": a.clock, "load_before": os.getloadavg()[0],
               "command": " ".join(sys.argv), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "cells": []}
    for d_ms in lats:
        for m in modes:
            for task in tasks:
                extra = ["--clock", a.clock, f"--policy-arg=--latency-ms={d_ms}"] + [f"--policy-arg={x}" for x in MODES[m][1]]
                r = H.run_task(exe, task, "onnx", a.bundle, a.episodes, a.seed, out / f"{a.clock}-{d_ms}ms-{m}" / task, extra, a.resume)
                if r is None:
                    return 1
                r.update({"latency_ms": d_ms, "mode": m, "task": task})
                results["cells"].append(r)
                print(f"D = {d_ms:>3} ms  {m:<9} ", end="")
                H.print_row(task, r)
                (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    results["load_after"] = os.getloadavg()[0]
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    (out / "table.md").write_text(table(results, tasks, modes, lats))
    print(f"wrote {out / 'results.json'} and {out / 'table.md'} (load {results['load_before']:.1f} -> {results['load_after']:.1f})")
    return 0


def table(results: dict, tasks: list, modes: list, lats: list) -> str:
    by = {(c["latency_ms"], c["mode"], c["task"]): c for c in results["cells"]}
    head = "| D | handling | " + " | ".join(tasks) + " | episodes with a corridor stop | latches | splice jump p95 (m/s) | planned jerk (m²/s⁶) |"
    rows = [head, "|" + "---|" * (len(tasks) + 6)]
    for d_ms in lats:
        for m in modes:
            cs = [by[(d_ms, m, t)] for t in tasks if (d_ms, m, t) in by]
            if not cs:
                continue
            stopped = sum(c["episodes_corridor_stopped"] for c in cs)
            n = sum(c["episodes"] for c in cs)
            latches = sum(c["latches"] for c in cs)
            p95 = max((c["plan_smoothness"] or {}).get("splice_jump_p95_mps", float("nan")) for c in cs)
            jerk = sum((c["plan_smoothness"] or {}).get("mean_squared_jerk", 0.0) for c in cs) / len(cs)
            rows.append(f"| {d_ms} ms | {MODES[m][0]} | " + " | ".join(cell(c) for c in cs) + f" | {stopped} / {n} | {latches} | {p95:.3f} | {jerk:.1f} |")
    foot = (f"\n{results['episodes']} held-out scenes per task from seed {results['seed']}, shipped bundle, {results['clock']} clock; success with "
            "its Wilson 95 % interval; splice jump p95: the largest of the tasks' p95 of the commanded EE velocity jump at a splice; "
            f"jerk: mean over tasks of the plans' mean squared jerk. `{results['command']}`, {results['date']}, "
            f"load {results['load_before']:.1f} -> {results.get('load_after', float('nan')):.1f}.\n")
    return "\n".join(rows) + "\n" + foot


if __name__ == "__main__":
    raise SystemExit(main())

#!/usr/bin/env python3
"""Where a reach run's failed episodes ended, relative to the target: the final EE-target distance
and how well the offset lines up with the front camera's ray through the target (|cos|; 1: the
policy put the target at the right place in the front view but at the wrong depth along it).

    python3 scripts/reach_failures.py runs/heldout-vision/reach

Reads the `corridor run` output folder's `ee_path.csv` (EE and goal per observation) and
`executor_summary.json` (success per episode, in order). Stdlib only.
"""
import csv
import json
import math
import statistics
import sys
from pathlib import Path

# The bundled scene's `front` camera (sim/assets/panda_scene.xml): position.
FRONT_POS = (1.15, 0.0, 0.95)
# Its optical axis: -(x_axis × y_axis) of xyaxes="0 1 0 -0.7627 0 0.6468".
FRONT_AXIS = (-0.6468, 0.0, -0.7627)


def unit(v):
    n = math.sqrt(sum(c * c for c in v))
    return tuple(c / n for c in v) if n > 0 else v


def main(run: Path) -> None:
    summary = json.loads((run / "executor_summary.json").read_text())
    success = [bool(e["success"]) for e in summary["episodes"]]
    last = {}
    with open(run / "ee_path.csv") as f:
        for r in csv.DictReader(f):
            last[int(r["episode"])] = r
    episodes = sorted(last)
    if len(episodes) != len(success):
        sys.exit(f"{len(episodes)} episodes in ee_path.csv, {len(success)} in the summary")
    near, far = [], []
    for ep, ok in zip(episodes, success):
        if ok:
            continue
        r = last[ep]
        ee = tuple(float(r[k]) for k in ("x", "y", "z"))
        goal = tuple(float(r[k]) for k in ("goal_x", "goal_y", "goal_z"))
        off = tuple(a - b for a, b in zip(ee, goal))
        d = math.sqrt(sum(c * c for c in off))
        ray = unit(tuple(g - c for g, c in zip(goal, FRONT_POS)))
        cos_ray = abs(sum(a * b for a, b in zip(unit(off), ray)))
        cos_axis = abs(sum(a * b for a, b in zip(unit(off), FRONT_AXIS)))
        (near if d < 0.045 else far).append((d, cos_ray, cos_axis))
    n_fail = len(near) + len(far)
    print(f"{run}: {len(success)} episodes, {sum(success)} succeeded, {n_fail} failed")
    for name, g in (("ended < 45 mm from the target", near), ("ended >= 45 mm away", far)):
        if not g:
            print(f"  {name}: none")
            continue
        ds = sorted(x[0] * 1e3 for x in g)
        cr = sorted(x[1] for x in g)
        ca = sorted(x[2] for x in g)
        q25 = lambda v: v[len(v) // 4]
        print(f"  {name}: {len(g)}, {ds[0]:.0f}-{ds[-1]:.0f} mm; |cos| to the front camera's ray median {statistics.median(cr):.2f} "
              f"(q25 {q25(cr):.2f}), to its axis median {statistics.median(ca):.2f} (q25 {q25(ca):.2f})")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(Path(sys.argv[1]))

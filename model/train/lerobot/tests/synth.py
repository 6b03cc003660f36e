"""A small recording in the schema of ``sim-bridge record`` (record/src/dataset.rs), written
with pyarrow, for converter tests that need no simulator."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np

VEC = [("observation.state", 8), ("observation.joint_pos", 7), ("observation.joint_vel", 7),
       ("observation.environment_state", 10), ("observation.ee_pos", 3), ("observation.ee_delta_pos", 3),
       ("action", 7), ("action.realized_delta_pos", 3), ("action.planned_delta_pos", 3),
       ("observation.ee_cmd_pos", 3), ("observation.gripper_cmd", 1)]
INSTRUCTIONS = ["reach the goal", "push the cube to the goal", "pick up the cube and place it at the goal"]


def columns(lengths: Sequence[int], tasks: Sequence[int], seed: int = 0, success=None) -> dict:
    """Column arrays: episode e has lengths[e] frames of task tasks[e]; values random but tagged
    (joint_pos[:, 0] = episode + frame / 1000, so a test can find every frame again)."""
    rng = np.random.default_rng(seed)
    n = int(sum(lengths))
    cols = {name: rng.normal(size=(n, w)).astype(np.float32) * 0.01 for name, w in VEC}
    ep = np.concatenate([np.full(m, e) for e, m in enumerate(lengths)]).astype(np.int64)
    fr = np.concatenate([np.arange(m) for m in lengths]).astype(np.int64)
    cols["observation.joint_pos"][:, 0] = ep + fr / 1000.0
    cols["action"][:, 6] = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    cols["observation.gripper_cmd"][:, 0] = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    task_index = np.asarray(tasks, dtype=np.int64)[ep]
    succ = np.ones(len(lengths), bool) if success is None else np.asarray(success, bool)
    cols.update({
        "action.chunk_seq": np.full(n, -1, np.int64), "action.chunk_row": np.full(n, -1, np.int64),
        "task_index": task_index, "task": np.array([INSTRUCTIONS[t] for t in task_index], dtype=object),
        "episode_index": ep, "frame_index": fr, "index": np.arange(n, dtype=np.int64),
        "timestamp": (fr / 20.0).astype(np.float32),
        "next.done": np.concatenate([np.arange(m) == m - 1 for m in lengths]),
        "episode_success": succ[ep], "seed": (100 + ep).astype(np.uint64),
    })
    return cols


def write(dir: Path, cols: dict, fps: float = 20.0, drop: Sequence[str] = ()) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    dir.mkdir(parents=True, exist_ok=True)
    arrays, names = [], []
    for name, w in VEC:
        if name in drop:
            continue
        flat = pa.array(cols[name].reshape(-1), pa.float32())
        arrays.append(pa.FixedSizeListArray.from_arrays(flat, w))
        names.append(name)
    for name in ["action.chunk_seq", "action.chunk_row", "task_index", "task", "episode_index", "frame_index", "index",
                 "timestamp", "next.done", "episode_success", "seed"]:
        if name in drop:
            continue
        arrays.append(pa.array(cols[name].tolist() if name == "task" else cols[name]))
        names.append(name)
    pq.write_table(pa.table(arrays, names=names), dir / "data.parquet")
    (dir / "meta.json").write_text(json.dumps({"fps": fps}))
    return dir

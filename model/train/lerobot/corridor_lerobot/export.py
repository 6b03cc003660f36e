"""Convert ``sim-bridge record`` demonstrations into a LeRobot dataset (lerobot 0.6, format v3.0).

    .venv-lerobot/bin/python -m corridor_lerobot.export --data data/demos --out data/lerobot-demos

The result is written by LeRobot itself (``LeRobotDataset.create`` / ``add_frame`` /
``save_episode`` / ``finalize``), so ``LeRobotDataset("corridor/demos", root="data/lerobot-demos")``
and ``lerobot-train --dataset.repo_id=corridor/demos --dataset.root=data/lerobot-demos`` read it
unchanged. One LeRobot frame per parquet row (20 Hz). ``action`` is our ``action`` column as
recorded: the chunk row the executor was executing at that frame [dpos 3, drot 3, gripper].
The policy inputs and the ``corridor.*`` extras are described in :mod:`corridor_lerobot.features`.

Episodes are renumbered from 0 in the order written (LeRobot's rule); ``corridor.source_episode``
keeps the recording's episode index and ``corridor.seed`` its scene seed. LeRobot numbers the
tasks (``task_index``) by first appearance; ``corridor.task_id`` is ours (0 reach, 1 push,
2 pick_place).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

from corridor_sdk.wire import TASK_NAMES as _TASK_NAMES

from .features import ACTION_NAMES, ENV_NAMES, ENV_PARTS, FPS, STATE_NAMES, STATE_PARTS, vector

TASK_NAMES = list(_TASK_NAMES)  # by task_index, the recordings' Observation.task_id

# (LeRobot feature, parquet column, width, dtype, names): our columns carried along unchanged.
EXTRAS = [
    ("corridor.libero_state", "observation.state", 8, "float32",
     ["ee.x", "ee.y", "ee.z", "ee_rot.x", "ee_rot.y", "ee_rot.z", "finger.0", "finger.1"]),
    ("corridor.joint_vel", "observation.joint_vel", 7, "float32", [f"qd.{i}" for i in range(7)]),
    ("corridor.environment_state", "observation.environment_state", 10, "float32",
     ["cube.x", "cube.y", "cube.z", "cube.qw", "cube.qx", "cube.qy", "cube.qz", "goal.x", "goal.y", "goal.z"]),
    ("corridor.ee_delta_pos", "observation.ee_delta_pos", 3, "float32", ["x", "y", "z"]),
    ("corridor.ee_cmd_pos", "observation.ee_cmd_pos", 3, "float32", ["x", "y", "z"]),
    ("corridor.realized_delta_pos", "action.realized_delta_pos", 3, "float32", ["x", "y", "z"]),
    ("corridor.planned_delta_pos", "action.planned_delta_pos", 3, "float32", ["x", "y", "z"]),
    ("corridor.chunk_seq", "action.chunk_seq", 1, "int64", None),
    ("corridor.chunk_row", "action.chunk_row", 1, "int64", None),
    ("corridor.task_id", "task_index", 1, "int64", None),
    ("corridor.source_episode", "episode_index", 1, "int64", None),
    ("corridor.seed", "seed", 1, "int64", None),
    ("corridor.episode_success", "episode_success", 1, "bool", None),
    ("next.done", "next.done", 1, "bool", None),
]

REQUIRED = ["episode_index", "frame_index", "task", "action", "observation.joint_pos", "observation.ee_pos",
            "observation.environment_state"]


class ExportError(RuntimeError):
    """The input cannot be converted (missing columns, gaps, wrong rate)."""


def features() -> Dict[str, dict]:
    """The LeRobot feature specification of an exported dataset (shapes as tuples: LeRobot's
    frame validation compares them with numpy shapes)."""
    f = {
        "observation.state": {"dtype": "float32", "shape": (len(STATE_NAMES),), "names": STATE_NAMES},
        "observation.environment_state": {"dtype": "float32", "shape": (len(ENV_NAMES),), "names": ENV_NAMES},
        "action": {"dtype": "float32", "shape": (len(ACTION_NAMES),), "names": ACTION_NAMES},
    }
    for name, _, n, dtype, names in EXTRAS:
        f[name] = {"dtype": dtype, "shape": (n,), "names": names}
    return f


def _column(table, name: str) -> np.ndarray:
    col = table.column(name).combine_chunks()
    if str(col.type).startswith(("fixed_size_list", "list", "large_list")):
        return col.flatten().to_numpy(zero_copy_only=False).reshape(len(col), -1)
    return col.to_numpy(zero_copy_only=False)


def read_demos(data: Path) -> Dict[str, np.ndarray]:
    """The parquet columns, rows ordered by (episode, frame)."""
    import pyarrow.parquet as pq

    path = data / "data.parquet" if data.is_dir() else data
    if not path.exists():
        raise ExportError(f"{path} not found (record demonstrations with `sim-bridge record --out {data}`)")
    table = pq.read_table(path)
    missing = [c for c in REQUIRED if c not in table.column_names]
    if missing:
        raise ExportError(f"{path}: not a sim-bridge recording, missing column(s) {', '.join(missing)}")
    cols = {name: _column(table, name) for name in table.column_names}
    order = np.lexsort((cols["frame_index"], cols["episode_index"]))
    return {k: v[order] for k, v in cols.items()}


def _fps(cols: Dict[str, np.ndarray], data: Path) -> int:
    meta = (data / "meta.json") if data.is_dir() else data.with_name("meta.json")
    if meta.exists():
        fps = float(json.loads(meta.read_text()).get("fps", FPS))
        if fps != FPS:
            raise ExportError(f"{meta}: fps = {fps:g}, the executor's chunk-step rate is {FPS} Hz")
    return FPS


def _observation_fields(cols: Dict[str, np.ndarray], rows: slice) -> Dict[str, np.ndarray]:
    """The Observation fields of `features` for the rows, from the same columns as
    corridor_vla.data.load_dataset."""
    env = cols["observation.environment_state"][rows]
    if "observation.gripper_cmd" in cols:
        gripper = cols["observation.gripper_cmd"][rows].reshape(-1)
    else:  # per-step recordings: the previous action's gripper, open (-1) at the first frame
        a = cols["action"][rows][:, 6]
        gripper = np.concatenate([[-1.0], a[:-1]])
    return {"q": cols["observation.joint_pos"][rows][:, :7], "gripper": gripper, "ee_pos": cols["observation.ee_pos"][rows],
            "object": env[:, 0:3], "goal": env[:, 7:10]}


def export(data: Path, out: Path, repo_id: str = "corridor/demos", tasks: Optional[List[str]] = None,
           only_success: bool = False, max_episodes: Optional[int] = None, overwrite: bool = False,
           log=print) -> dict:
    """Write the LeRobot dataset; returns a summary (episodes, frames, per-task counts)."""
    import datasets
    from lerobot.datasets import LeRobotDataset

    datasets.disable_progress_bars()  # one bar per episode otherwise
    cols = read_demos(data)
    fps = _fps(cols, data)
    ep = cols["episode_index"].astype(np.int64)
    fr = cols["frame_index"].astype(np.int64)
    if tasks:
        bad = [t for t in tasks if t not in TASK_NAMES]
        if bad:
            raise ExportError(f"unknown task(s) {', '.join(bad)}; tasks are {', '.join(TASK_NAMES)}")
    missing_extras = [c for _, c, *_ in EXTRAS if c not in cols]
    if missing_extras:
        raise ExportError(f"{data}: missing column(s) {', '.join(missing_extras)} (an older recording: record it again "
                          "with the current `sim-bridge record`)")
    if out.exists():
        if not overwrite:
            raise ExportError(f"{out} exists; remove it or pass --overwrite")
        shutil.rmtree(out)

    ds = LeRobotDataset.create(repo_id=repo_id, fps=fps, features=features(), root=out,
                               robot_type="corridor_panda_mujoco", use_videos=False,
                               # no videos to decode: pyav, so that LeRobot does not probe torchcodec's FFmpeg
                               video_backend="pyav")
    bounds = np.flatnonzero(np.diff(ep)) + 1
    starts, ends = np.concatenate([[0], bounds]), np.concatenate([bounds, [len(ep)]])
    written, frames, per_task = 0, 0, {}
    t0 = time.monotonic()
    try:
        for s0, s1 in zip(starts, ends):
            if max_episodes is not None and written >= max_episodes:
                break
            task_id = int(cols["task_index"][s0])
            if tasks and TASK_NAMES[task_id] not in tasks:
                continue
            if only_success and not bool(cols["episode_success"][s0]):
                continue
            if not np.array_equal(fr[s0:s1], np.arange(s1 - s0)):
                raise ExportError(f"episode {ep[s0]}: frame_index is not 0..{s1 - s0 - 1} (gaps or duplicates)")
            if "timestamp" in cols and not np.allclose(cols["timestamp"][s0:s1], fr[s0:s1] / fps, atol=1e-4):
                raise ExportError(f"episode {ep[s0]}: timestamps are not frame_index / {fps}")
            obs = _observation_fields(cols, slice(s0, s1))
            for i in range(s1 - s0):
                at = {k: v[i] for k, v in obs.items()}
                frame = {
                    "observation.state": vector(STATE_PARTS, at),
                    "observation.environment_state": vector(ENV_PARTS, at),
                    "action": cols["action"][s0 + i].astype(np.float32),
                    "task": str(cols["task"][s0 + i]),
                }
                for name, col, n, dtype, _ in EXTRAS:
                    frame[name] = np.asarray(cols[col][s0 + i], dtype=dtype).reshape(n)
                ds.add_frame(frame)
            ds.save_episode()
            written += 1
            frames += int(s1 - s0)
            per_task[TASK_NAMES[task_id]] = per_task.get(TASK_NAMES[task_id], 0) + 1
            if written % 50 == 0:
                log(f"[export] {written} episodes, {frames} frames ({time.monotonic() - t0:.0f} s)")
    finally:
        ds.finalize()  # writes the parquet footers; without it the files are unreadable
    if written == 0:
        shutil.rmtree(out, ignore_errors=True)
        raise ExportError(f"no episode of {data} matched (tasks={tasks}, only_success={only_success})")
    return {"out": str(out), "repo_id": repo_id, "episodes": written, "frames": frames, "fps": fps, "tasks": per_task,
            "seconds": round(time.monotonic() - t0, 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m corridor_lerobot.export", description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True, help="a sim-bridge recording (folder with data.parquet)")
    ap.add_argument("--out", type=Path, required=True, help="the LeRobot dataset root to create")
    ap.add_argument("--repo-id", default="corridor/demos", help="LeRobot repo id stored in the dataset (local only)")
    ap.add_argument("--tasks", help="comma-separated subset of reach,push,pick_place (default: all)")
    ap.add_argument("--only-success", action="store_true", help="drop the episodes the expert failed")
    ap.add_argument("--max-episodes", type=int, help="stop after this many episodes")
    ap.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    a = ap.parse_args(argv)
    try:
        s = export(a.data, a.out, a.repo_id, a.tasks.split(",") if a.tasks else None, a.only_success, a.max_episodes,
                   a.overwrite)
    except ExportError as e:
        print(f"corridor_lerobot.export: error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(s))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""A tiny synthetic dataset in the recorder's format with a frames dir, for the vision tests.

Episodes move the EE toward a goal in per-step rows (no chunk rows); the frames are V views of
H x W pixels in which the goal and the cube are bright squares whose image position follows
their x, y, and pixel (0, 0) of view 0 encodes the data.parquet row (R = row % 256, G = row //
256), so a test can tell which row a sample's frame came from. The rows are written in a
shuffled order (episodes interleaved) with the takeover flag on the first frames of some
episodes and one failed episode, so that the frames' file order is not the samples' order.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

CAMERAS = ["front", "side"]


def _square(img: np.ndarray, u: float, v: float, colour) -> None:
    h, w, _ = img.shape
    x, y = int(np.clip(u, 0, 1) * (w - 3)), int(np.clip(v, 0, 1) * (h - 3))
    img[y : y + 3, x : x + 3] = colour


def make_dataset(out: Path, n_episodes: int = 8, seed: int = 0, size: int = 16, cameras=CAMERAS, frames: bool = True,
                 shuffle: bool = True) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from corridor_vla import wire

    rng = np.random.default_rng(seed)
    rows = []
    for e in range(n_episodes):
        task = e % 3
        n = int(rng.integers(25, 40))
        goal = np.array([0.45, 0.0, 0.1]) + rng.uniform(-0.1, 0.1, 3)
        cube = np.array([0.5, 0.05, 0.025]) + rng.uniform(-0.1, 0.1, 3)
        p = np.array([0.3, 0.0, 0.3]) + rng.uniform(-0.05, 0.05, 3)
        q = rng.uniform(-1, 1, 7)
        takeover = 5 if e % 4 == 1 else 0
        for f in range(n):
            d = (goal - p) * 0.15
            d = d * min(1.0, 0.008 / max(np.linalg.norm(d), 1e-9))
            g = -1.0 if f < n // 2 else 1.0
            act = np.concatenate([d, np.zeros(3), [g]])
            rows.append(dict(ep=e, fr=f, task=task, q=q + 0.01 * f, ee=p.copy(), env=np.concatenate([cube, [1, 0, 0, 0], goal]),
                             act=act, rdp=d * 0.95, gcmd=-1.0 if f == 0 else rows[-1]["act"][6], ok=e != n_episodes - 1,
                             expert=f >= takeover))
            p = p + d * 0.95
    order = rng.permutation(len(rows)) if shuffle else np.arange(len(rows))
    rows = [rows[i] for i in order]

    def fsl(vals, w):
        arr = np.asarray(vals, dtype=np.float32).reshape(-1)
        return pa.FixedSizeListArray.from_arrays(pa.array(arr, type=pa.float32()), w)

    table = pa.table({
        "observation.state": fsl([np.concatenate([r["ee"], np.zeros(5)]) for r in rows], 8),
        "observation.joint_pos": fsl([r["q"] for r in rows], 7),
        "observation.joint_vel": fsl([np.zeros(7) for r in rows], 7),
        "observation.environment_state": fsl([r["env"] for r in rows], 10),
        "observation.ee_pos": fsl([r["ee"] for r in rows], 3),
        "action": fsl([r["act"] for r in rows], 7),
        "action.realized_delta_pos": fsl([r["rdp"] for r in rows], 3),
        "observation.gripper_cmd": fsl([[r["gcmd"]] for r in rows], 1),
        "task_index": pa.array([r["task"] for r in rows], type=pa.int64()),
        "episode_index": pa.array([r["ep"] for r in rows], type=pa.int64()),
        "frame_index": pa.array([r["fr"] for r in rows], type=pa.int64()),
        "timestamp": pa.array([r["fr"] * 0.05 for r in rows], type=pa.float32()),
        "episode_success": pa.array([r["ok"] for r in rows]),
        "action.expert": pa.array([r["expert"] for r in rows]),
    })
    out.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, out / "data.parquet")
    (out / "meta.json").write_text(json.dumps({"format": "synthetic (tests/vision_data.py)", "fps": 20.0}))
    if frames:
        write_frames(out, rows, size, cameras)
    return out


def write_frames(out: Path, rows, size: int, cameras) -> None:
    from corridor_vla import wire

    v = len(cameras)
    px = np.full((len(rows), v, size, size, 3), 40, dtype=np.uint8)
    for i, r in enumerate(rows):
        goal, cube, ee = r["env"][7:10], r["env"][0:3], r["ee"]
        for j in range(v):
            a, b = (0, 1) if j == 0 else (0, 2)  # front: x, y; side: x, z
            _square(px[i, j], (goal[a] - 0.3) / 0.3, (goal[b] + 0.15) / 0.3, (0, 220, 0))
            _square(px[i, j], (cube[a] - 0.3) / 0.3, (cube[b] + 0.15) / 0.3, (220, 0, 0))
            _square(px[i, j], (ee[a] - 0.2) / 0.4, (ee[b] + 0.2) / 0.5, (200, 200, 200))
        px[i, 0, 0, 0] = (i % 256, i // 256, 7)
    fdir = out / "frames"
    fdir.mkdir(exist_ok=True)
    np.save(fdir / "frames.npy", px)
    meta = {"cameras": list(cameras), "width": size, "height": size, "rows": len(rows),
            "cameras_hash": wire.cameras_hash(cameras), "renderer": "synthetic (tests/vision_data.py)"}
    (fdir / "meta.json").write_text(json.dumps(meta))


def frame_row(image: np.ndarray) -> int:
    """The data.parquet row a synthetic frame (V, H, W, 3) was made for."""
    return int(image[0, 0, 0, 0]) + 256 * int(image[0, 0, 0, 1])

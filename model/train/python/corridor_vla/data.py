"""sim-bridge record demonstrations -> CorridorVLA training samples.

``load_dataset`` reads ``data.parquet`` (LeRobot-style columns, see record/src/dataset.rs) and builds, for
every frame t of every episode:

- the **state** the run-time policy will see, assembled from the same ``corridor::Observation``
  fields the bundle manifest lists (``STATE_FIELDS``): joint positions ``q`` (7), the gripper
  command in force ``gripper`` (the previous frame's action gripper; -1 = open at the first
  frame, as the plant starts), the measured EE position ``ee_pos``, the cube position
  ``object`` and the ``goal`` (reach target / push goal / bin centre);
- the **extended chunk** (T, D = 10): the next T actions ``[dpos 3, drot 3, gripper 1]`` plus the
  realized ``dp = p_{t+1} - p_t`` (3); past the episode end the chunk is padded with a
  zero-motion action that holds the last gripper command (and dp = 0);
- the **ground-truth anchors** (K indices, 0-based, last = T - 1) chosen on the chunk's dp with
  ``select_anchors`` (RDP epsilon + DP minimax, or uniform), computed once for the whole dataset.

Normalization statistics (state, action per column, anchors) are computed here and go into the
bundle manifest unchanged.

The state fields are configurable (``state_fields``, any of ``RECORDED_FIELDS`` in any order; a
vision policy uses ``["q", "gripper", "ee_pos"]`` and sees the cube and the goal in its images).
With ``frames=True`` every sample also knows the dataset row it starts at (the observation its
chunk is computed from) and :meth:`Dataset.images` reads those rows' camera frames from
``DIR/frames/frames.npy`` (uint8 ``[rows, views, height, width, 3]`` in data.parquet's row order,
written by ``corridor-camera render-dataset DIR``), memory-mapped.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

from .wire import DEFAULT_RDP_EPSILON, DP, DPOS, GRIPPER, TASKS, D_MIN, state_field_widths

# Observation fields of the run-time state vector this model is trained on, in manifest order
# (the names and widths of the fields are the Rust contract's, corridor_vla.wire).
STATE_FIELDS: List[str] = ["q", "gripper", "ee_pos", "object", "goal"]
# The state fields a recorded dataset records (qd and ee_quat are Observation fields too, but
# not dataset columns).
RECORDED_FIELDS: List[str] = ["q", "gripper", "ee_pos", "object", "goal"]
N_JOINTS = 7  # the Panda arm
FIELD_WIDTHS: Dict[str, int] = state_field_widths(N_JOINTS)


def check_state_fields(fields) -> List[str]:
    """``fields`` as a list, ValueError unless each is a recorded state field, at most once."""
    out = [str(f) for f in fields]
    bad = [f for f in out if f not in RECORDED_FIELDS]
    if bad or not out or len(set(out)) != len(out):
        raise ValueError(f"state fields {out}: expected distinct names of {RECORDED_FIELDS} (the Observation fields a dataset records)")
    return out


class FramesMissingError(FileNotFoundError):
    """A dataset has no rendered camera frames (``DIR/frames/``)."""


@dataclass
class Frames:
    """The camera frames of one dataset: ``pixels`` uint8 [rows, views, height, width, 3]
    (memory-mapped) and the renderer's ``meta`` (cameras, width, height, rows, cameras_hash)."""

    pixels: np.ndarray
    meta: dict
    path: Path

    @property
    def cameras(self) -> List[str]:
        return list(self.meta["cameras"])

    @property
    def shape(self):
        """(views, height, width, 3) of one row."""
        return tuple(self.pixels.shape[1:])


def load_frames(data: str | Path, rows: Optional[int] = None) -> Frames:
    """``DATA/frames/frames.npy`` memory-mapped and ``DATA/frames/meta.json``, checked against
    each other (and against the dataset's ``rows`` when given). :class:`FramesMissingError`
    naming the command that renders them when there are none."""
    d = Path(data)
    if d.name == "data.parquet":
        d = d.parent
    fdir = d / "frames"
    npy, meta_p = fdir / "frames.npy", fdir / "meta.json"
    if not npy.exists() or not meta_p.exists():
        raise FramesMissingError(
            f"{d}: no camera frames ({fdir}/frames.npy and meta.json), and this training config asks for images ([image]); "
            f"render them first: corridor-camera render-dataset {d}")
    import json

    meta = json.loads(meta_p.read_text())
    px = np.load(npy, mmap_mode="r")
    want = (int(meta["rows"]), len(meta["cameras"]), int(meta["height"]), int(meta["width"]), 3)
    if px.dtype != np.uint8 or px.ndim != 5 or tuple(px.shape) != want:
        raise ValueError(f"{npy}: {px.dtype} {tuple(px.shape)}, its meta.json says uint8 {want} [rows, views, height, width, 3]")
    if rows is not None and px.shape[0] != rows:
        raise ValueError(f"{npy}: {px.shape[0]} rows of frames for the {rows} rows of {d / 'data.parquet'}: render them again "
                         f"(corridor-camera render-dataset {d} --force)")
    return Frames(px, meta, npy)

# Extended chunk width: the action columns dpos, drot, gripper and the planned/realized dp.
D = D_MIN


def have_extension() -> bool:
    try:
        import corridor_vla._corridor  # noqa: F401

        return True
    except ImportError:
        return False


def chunk_anchors(dp: np.ndarray, k: int, mode: str, epsilon: float, label: str) -> np.ndarray:
    """(T, 3) planned dp of one chunk -> (K, 3) anchors, for a policy trained without an anchor
    head: the anchor steps its training selection picks on its own chunk, labelled as in
    training (``"step"``: dp at tau_k; ``"segment_mean"``: mean dp over (tau_{k-1}, tau_k]).
    The Rust policy does the same under a manifest's ``[anchors] source = "chunk"``
    (model/src/onnx.rs; docs/method.md, "Policies without an anchor head")."""
    if label not in ("step", "segment_mean"):
        raise ValueError(f"anchor label must be 'step' or 'segment_mean', got {label!r}")
    dp = np.asarray(dp, dtype=np.float64)
    idx = select_anchors_np(dp[None], k, mode, epsilon)[0]
    out = np.empty((k, 3))
    prev = -1
    for j, i in enumerate(idx):
        out[j] = dp[i] if label == "step" else dp[prev + 1 : i + 1].sum(axis=0) / (i - prev)
        prev = int(i)
    return out


def select_anchors_np(dp: np.ndarray, k: int, mode: str, epsilon: float, backend: str = "auto") -> np.ndarray:
    """(N, T, 3) -> (N, K) int64 anchor indices, by the Rust extension when available."""
    dp = np.ascontiguousarray(dp, dtype=np.float64)
    if backend in ("auto", "rust") and have_extension():
        from corridor_vla import _corridor

        idx, _ = _corridor.select_anchors(dp, k, mode, float(epsilon))
        return np.asarray(idx, dtype=np.int64)
    if backend == "rust":
        raise ImportError("loss_backend = 'rust' but corridor_vla._corridor is not built (model/train/build.sh)")
    from corridor_vla import reference

    idx, _ = reference.select_anchors(dp, k, mode, epsilon)
    return np.asarray(idx, dtype=np.int64)


def _col(table, name: str) -> np.ndarray:
    col = table.column(name).combine_chunks()
    if hasattr(col, "flatten") and str(col.type).startswith(("list", "fixed_size_list", "large_list")):
        n = len(col)
        flat = col.flatten().to_numpy(zero_copy_only=False)
        return flat.reshape(n, -1).astype(np.float64)
    return col.to_numpy(zero_copy_only=False)


@dataclass
class Dataset:
    """Arrays over all frames (N samples)."""

    state: np.ndarray  # (N, S) float32, raw (not normalized)
    task: np.ndarray  # (N,) int64
    chunk: np.ndarray  # (N, T, D) float32, raw
    anchors: np.ndarray  # (N, K) int64
    episode: np.ndarray  # (N,) int64
    t: int
    k: int
    step_period_ms: float
    state_fields: List[str] = field(default_factory=lambda: list(STATE_FIELDS))
    # With frames: the data.parquet row (file order) each sample starts at, the dataset it comes
    # from (an index into `frames`), and each dataset's frames.
    row: Optional[np.ndarray] = None  # (N,) int64
    source: Optional[np.ndarray] = None  # (N,) int64
    frames: Optional[List[Frames]] = None

    def __len__(self) -> int:
        return len(self.task)

    def images(self, idx) -> np.ndarray:
        """uint8 [len(idx), views, height, width, 3]: the frames of samples ``idx`` (the rows
        they start at), read from the memory-mapped files in row order."""
        if self.frames is None:
            raise ValueError("this dataset was loaded without frames (load_dataset(..., frames=True))")
        idx = np.asarray(idx, dtype=np.int64)
        out = np.empty((len(idx),) + self.frames[0].shape, dtype=np.uint8)
        src, row = self.source[idx], self.row[idx]
        for s in np.unique(src):
            m = np.flatnonzero(src == s)
            o = np.argsort(row[m], kind="stable")  # ascending rows: sequential reads of the file
            out[m[o]] = self.frames[int(s)].pixels[row[m[o]]]
        return out


def load_dataset(
    data: str | Path,
    t: int = 50,
    k: int = 3,
    anchor_mode: str = "rdp",
    epsilon: float = DEFAULT_RDP_EPSILON,
    extra_a: bool = True,
    backend: str = "auto",
    tasks: Optional[List[str]] = None,
    only_success: bool = True,
    dpos_source: str = "commanded",
    state_fields: Optional[List[str]] = None,
    frames: bool = False,
) -> Dataset:
    """Read ``data`` (a folder with data.parquet, or the parquet file, or a list of them: their
    samples concatenated, episodes numbered apart) and build the samples.

    Datasets recorded through the executor (``sim-bridge record``, the default) carry, per
    frame, the chunk row the executor was executing (``action``) and what the arm then did
    (``action.realized_delta_pos``): with ``dpos_source = "commanded"`` (default) and
    ``extra_a = True`` the chunk's Δpos columns are the command and its dp columns the
    realized motion, two different things (docs/method.md, "Demonstrations").

    ``extra_a = False`` (ablation): the chunk's dp columns carry the *commanded* dpos instead of
    the realized displacement (no extra supervision; the scripted expert's convention).

    ``dpos_source``: "commanded" -- the dpos columns are the recorded actions (sim-bridge record's
    experts command ``measured pose + dpos`` every step, so under load, e.g. while pushing, the
    arm realizes less than it is told and the difference accumulates: 17 mm median over half a
    chunk for push); "realized" -- hindsight relabelling ``dpos := p_{t+1} - p_t``, the motion
    that actually happened. The executor integrates a chunk's dpos open-loop from the commanded
    pose and checks the realized motion against the chunk's planned dp, so "realized" gives
    chunks whose command and plan agree.

    ``state_fields``: the state vector's fields, in order (default ``STATE_FIELDS``).
    ``frames``: also read the dataset's camera frames (:func:`load_frames`; every dataset must
    have them, rendered with the same cameras and size) and keep each sample's row for
    :meth:`Dataset.images`."""
    fields_used = check_state_fields(STATE_FIELDS if state_fields is None else state_fields)
    if dpos_source not in ("commanded", "realized"):
        raise ValueError(f"dpos_source must be 'commanded' or 'realized', got {dpos_source!r}")
    if isinstance(data, (list, tuple)):
        parts = [load_dataset(x, t, k, anchor_mode, epsilon, extra_a, backend, tasks, only_success, dpos_source, fields_used, frames)
                 for x in data]
        if not parts:
            raise ValueError("no dataset given")
        if len({p.step_period_ms for p in parts}) != 1:
            raise ValueError(f"the datasets have different step periods: {[p.step_period_ms for p in parts]} ms")
        offsets = np.cumsum([0] + [int(p.episode.max()) + 1 if len(p) else 0 for p in parts[:-1]])
        extra = {}
        if frames:
            f0 = parts[0].frames[0]
            for x, p in zip(data[1:], parts[1:]):
                f = p.frames[0]
                if (f.cameras, f.shape, f.meta.get("cameras_hash")) != (f0.cameras, f0.shape, f0.meta.get("cameras_hash")):
                    raise ValueError(f"{x}: frames of cameras {f.cameras} {f.shape[1:3]} (hash {f.meta.get('cameras_hash')}), but "
                                     f"{data[0]} has {f0.cameras} {f0.shape[1:3]} (hash {f0.meta.get('cameras_hash')}): render "
                                     "every dataset with the same cameras and size")
                if f.meta.get("scene_hash", 0) != f0.meta.get("scene_hash", 0):
                    raise ValueError(f"{x}: frames of scene {f.meta.get('scene_hash', 0):#x}, but {data[0]} has scene "
                                     f"{f0.meta.get('scene_hash', 0):#x}: one of them shows an older scene; "
                                     "`corridor-camera render-dataset DIR` renders it again")
            extra = dict(row=np.concatenate([p.row for p in parts]),
                         source=np.concatenate([np.full(len(p), i, dtype=np.int64) for i, p in enumerate(parts)]),
                         frames=[p.frames[0] for p in parts])
        return Dataset(
            state=np.concatenate([p.state for p in parts]),
            task=np.concatenate([p.task for p in parts]),
            chunk=np.concatenate([p.chunk for p in parts]),
            anchors=np.concatenate([p.anchors for p in parts]),
            episode=np.concatenate([p.episode + o for p, o in zip(parts, offsets)]),
            t=t,
            k=k,
            step_period_ms=parts[0].step_period_ms,
            state_fields=fields_used,
            **extra,
        )
    import pyarrow.parquet as pq

    p = Path(data)
    if p.is_dir():
        p = p / "data.parquet"
    table = pq.read_table(p)
    fr_set = load_frames(p.parent, table.num_rows) if frames else None
    ep = _col(table, "episode_index").astype(np.int64)
    fr = _col(table, "frame_index").astype(np.int64)
    order = np.lexsort((fr, ep))
    ep, fr = ep[order], fr[order]
    task = _col(table, "task_index").astype(np.int64)[order]
    q = _col(table, "observation.joint_pos")[order]
    ee = _col(table, "observation.ee_pos")[order]
    env = _col(table, "observation.environment_state")[order]
    act = _col(table, "action")[order]
    rdp = _col(table, "action.realized_delta_pos")[order]
    # Recorded through the executor (sim-bridge record --via executor): the gripper command in
    # force at the frame is a column; older per-step datasets derive it from the previous action.
    gcmd = _col(table, "observation.gripper_cmd")[order] if "observation.gripper_cmd" in table.column_names else None
    # ... and which chunk row the executor was executing at each frame (-1: none).
    crow = None
    if "action.chunk_seq" in table.column_names:
        crow = np.stack([_col(table, "action.chunk_seq"), _col(table, "action.chunk_row")], axis=1).astype(np.int64)[order]
    # Takeover episodes (sim-bridge record --takeover-bundle): frames whose row is the takeover
    # policy's are states, not labels; a sample starts only at an expert frame (docs/method.md,
    # "Takeover demonstrations"). Older datasets: every frame is the expert's.
    expert = _col(table, "action.expert")[order].astype(bool) if "action.expert" in table.column_names else None
    ts = _col(table, "timestamp")[order] if "timestamp" in table.column_names else None
    step_ms = 50.0
    if ts is not None and len(ts) > 1:
        d = np.diff(ts)[np.diff(ep) == 0]
        if len(d):
            step_ms = float(np.round(np.median(d) * 1000.0, 3))

    keep = np.ones(len(ep), dtype=bool)
    if only_success and "episode_success" in table.column_names:
        keep &= _col(table, "episode_success")[order].astype(bool)
    if tasks:
        ids = [TASKS[x] for x in tasks]
        keep &= np.isin(task, ids)

    states, tasks_out, chunks, eps, rows_out = [], [], [], [], []
    bounds = np.flatnonzero(np.diff(ep)) + 1
    starts = np.concatenate([[0], bounds])
    ends = np.concatenate([bounds, [len(ep)]])
    for s0, s1 in zip(starts, ends):
        if not keep[s0]:
            continue
        n = s1 - s0
        a = act[s0:s1]
        g_prev = gcmd[s0:s1, 0] if gcmd is not None else np.concatenate([[-1.0], a[:-1, GRIPPER]])
        cols = {"q": q[s0:s1, :N_JOINTS], "gripper": g_prev[:, None], "ee_pos": ee[s0:s1], "object": env[s0:s1, 0:3], "goal": env[s0:s1, 7:10]}
        st = np.concatenate([cols[f] for f in fields_used], axis=1)
        ext = np.zeros((n + t, D), dtype=np.float64)
        ext[:n, : GRIPPER + 1] = a
        if dpos_source == "realized":
            ext[:n, DPOS] = rdp[s0:s1]
        ext[:n, DP] = rdp[s0:s1] if extra_a else a[:, DPOS]
        ext[n:, GRIPPER] = a[-1, GRIPPER]
        # The T-window of each frame. Per-step recordings: the next T frames. Recorded through
        # the executor: the next T *rows* the executor executed -- consecutive frames on the
        # same chunk row (its speed ramp from standstill stretches the first rows of a chunk
        # over several frames) are one row of what the policy must send; the realized dp of
        # such a row is the sum over its frames.
        start = row_windows(crow[s0:s1]) if crow is not None else None
        if start is not None:
            first, at = start
            rows = np.zeros((len(first) + t, D), dtype=np.float64)
            rows[: len(first)] = ext[first]
            realized = np.zeros((len(first), 3))
            np.add.at(realized, at, rdp[s0:s1])
            if dpos_source == "realized":
                rows[: len(first), DPOS] = realized
            rows[: len(first), DP] = realized if extra_a else rows[: len(first), DPOS]
            rows[len(first):, GRIPPER] = a[-1, GRIPPER]
            idx = at[:, None] + np.arange(t)[None, :]
            chunks.append(rows[idx].astype(np.float32))
        else:
            idx = np.arange(n)[:, None] + np.arange(t)[None, :]
            chunks.append(ext[idx].astype(np.float32))
        states.append(st.astype(np.float32))
        tasks_out.append(task[s0:s1])
        eps.append(ep[s0:s1])
        rows_out.append(order[s0:s1])  # the data.parquet rows of these frames (file order)
        if expert is not None and not expert[s0:s1].all():
            # The policy's frames all come first, so every window from an expert frame holds
            # expert rows only.
            lab = expert[s0:s1]
            chunks[-1], states[-1], tasks_out[-1], eps[-1] = chunks[-1][lab], states[-1][lab], tasks_out[-1][lab], eps[-1][lab]
            rows_out[-1] = rows_out[-1][lab]
    chunk = np.concatenate(chunks)
    anchors = select_anchors_np(chunk[..., DP], k, anchor_mode, epsilon, backend)
    return Dataset(
        state=np.concatenate(states),
        task=np.concatenate(tasks_out),
        chunk=chunk,
        anchors=anchors,
        episode=np.concatenate(eps),
        t=t,
        k=k,
        step_period_ms=step_ms,
        state_fields=fields_used,
        row=np.concatenate(rows_out).astype(np.int64) if frames else None,
        source=np.zeros(len(chunk), dtype=np.int64) if frames else None,
        frames=[fr_set] if frames else None,
    )


def random_shift(images: np.ndarray, pad: int, rng: np.random.Generator) -> np.ndarray:
    """Random-shift augmentation (DrQ's): each view of each sample, uint8 (B, V, H, W, 3), padded
    by ``pad`` pixels repeating its border and cropped back to H x W at a random offset in
    [0, 2 pad] on each axis, i.e. shifted by up to +-pad pixels."""
    if pad <= 0:
        return images
    b, v, h, w, _ = images.shape
    padded = np.pad(images, ((0, 0), (0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    off = rng.integers(0, 2 * pad + 1, size=(b, v, 2))
    out = np.empty_like(images)
    for i in range(b):
        for j in range(v):
            y, x = off[i, j]
            out[i, j] = padded[i, j, y : y + h, x : x + w]
    return out


def row_windows(crow: np.ndarray):
    """(n, 2) [chunk seq, row] per frame -> (first frame of each executed row, row index of
    each frame), or None when the frames carry no chunk rows (-1). A frame without a chunk (a
    hold) is a row of its own."""
    if crow is None or len(crow) == 0 or (crow[:, 0] < 0).all():
        return None
    new = np.ones(len(crow), dtype=bool)
    same = (crow[1:] == crow[:-1]).all(axis=1) & (crow[1:, 0] >= 0)
    new[1:] = ~same
    at = np.cumsum(new) - 1
    return np.flatnonzero(new), at


@dataclass
class Stats:
    state_mean: np.ndarray
    state_std: np.ndarray
    action_mean: np.ndarray
    action_std: np.ndarray
    dp_scale: float  # isotropic metres -> corridor/anchor units (also the anchors' std)

    def to_dict(self) -> dict:
        return {
            "state_mean": self.state_mean.tolist(),
            "state_std": self.state_std.tolist(),
            "action_mean": self.action_mean.tolist(),
            "action_std": self.action_std.tolist(),
            "dp_scale": float(self.dp_scale),
        }

    @staticmethod
    def from_dict(d: dict) -> "Stats":
        return Stats(
            np.asarray(d["state_mean"], np.float32),
            np.asarray(d["state_std"], np.float32),
            np.asarray(d["action_mean"], np.float32),
            np.asarray(d["action_std"], np.float32),
            float(d["dp_scale"]),
        )


def compute_stats(ds: Dataset, state_std_min: float = 1e-2, action_std_min: float = 1e-3) -> Stats:
    """Per-component mean/std. The anchors (and the corridor terms) use one isotropic scale,
    the RMS of the dp columns, so distances keep their geometry (``dp_scale``)."""
    sm = ds.state.mean(0)
    ss = np.maximum(ds.state.std(0), state_std_min)
    flat = ds.chunk.reshape(-1, ds.chunk.shape[-1])
    am = flat.mean(0)
    a_s = np.maximum(flat.std(0), action_std_min)
    # The dp columns are increments around 0: keep them centred at 0 so that zero motion maps
    # to zero, and one isotropic std for the three axes.
    dp = flat[:, DP]
    scale = float(max(np.sqrt((dp**2).mean()), 1e-4))
    am[DP] = 0.0
    a_s[DP] = scale
    return Stats(sm.astype(np.float32), ss.astype(np.float32), am.astype(np.float32), a_s.astype(np.float32), scale)


def field_widths(fields: List[str]) -> List[int]:
    return [FIELD_WIDTHS[f] for f in fields]

"""sim_bridge demonstrations -> CorridorVLA training samples.

``load_dataset`` reads ``data.parquet`` (LeRobot-style columns, see sim_bridge) and builds, for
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
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

from .wire import DP, DPOS, GRIPPER, TASKS, D_MIN, state_field_widths

# Observation fields of the run-time state vector this model is trained on, in manifest order
# (the names and widths of the fields are the Rust contract's, corridor_vla.wire).
STATE_FIELDS: List[str] = ["q", "gripper", "ee_pos", "object", "goal"]
N_JOINTS = 7  # the Panda arm
FIELD_WIDTHS: Dict[str, int] = state_field_widths(N_JOINTS)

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

    def __len__(self) -> int:
        return len(self.task)


def load_dataset(
    data: str | Path,
    t: int = 50,
    k: int = 3,
    anchor_mode: str = "rdp",
    epsilon: float = 1e-3,
    extra_a: bool = True,
    backend: str = "auto",
    tasks: Optional[List[str]] = None,
    only_success: bool = True,
    dpos_source: str = "commanded",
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

    ``dpos_source``: "commanded" -- the dpos columns are the recorded actions (sim_bridge's
    experts command ``measured pose + dpos`` every step, so under load, e.g. while pushing, the
    arm realizes less than it is told and the difference accumulates: 17 mm median over half a
    chunk for push); "realized" -- hindsight relabelling ``dpos := p_{t+1} - p_t``, the motion
    that actually happened. The executor integrates a chunk's dpos open-loop from the commanded
    pose and checks the realized motion against the chunk's planned dp, so "realized" gives
    chunks whose command and plan agree."""
    if dpos_source not in ("commanded", "realized"):
        raise ValueError(f"dpos_source must be 'commanded' or 'realized', got {dpos_source!r}")
    if isinstance(data, (list, tuple)):
        parts = [load_dataset(x, t, k, anchor_mode, epsilon, extra_a, backend, tasks, only_success, dpos_source) for x in data]
        if not parts:
            raise ValueError("no dataset given")
        if len({p.step_period_ms for p in parts}) != 1:
            raise ValueError(f"the datasets have different step periods: {[p.step_period_ms for p in parts]} ms")
        offsets = np.cumsum([0] + [int(p.episode.max()) + 1 if len(p) else 0 for p in parts[:-1]])
        return Dataset(
            state=np.concatenate([p.state for p in parts]),
            task=np.concatenate([p.task for p in parts]),
            chunk=np.concatenate([p.chunk for p in parts]),
            anchors=np.concatenate([p.anchors for p in parts]),
            episode=np.concatenate([p.episode + o for p, o in zip(parts, offsets)]),
            t=t,
            k=k,
            step_period_ms=parts[0].step_period_ms,
        )
    import pyarrow.parquet as pq

    p = Path(data)
    if p.is_dir():
        p = p / "data.parquet"
    table = pq.read_table(p)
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

    states, tasks_out, chunks, eps = [], [], [], []
    bounds = np.flatnonzero(np.diff(ep)) + 1
    starts = np.concatenate([[0], bounds])
    ends = np.concatenate([bounds, [len(ep)]])
    for s0, s1 in zip(starts, ends):
        if not keep[s0]:
            continue
        n = s1 - s0
        a = act[s0:s1]
        g_prev = gcmd[s0:s1, 0] if gcmd is not None else np.concatenate([[-1.0], a[:-1, GRIPPER]])
        st = np.concatenate([q[s0:s1, :N_JOINTS], g_prev[:, None], ee[s0:s1], env[s0:s1, 0:3], env[s0:s1, 7:10]], axis=1)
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
        if expert is not None and not expert[s0:s1].all():
            # The policy's frames all come first, so every window from an expert frame holds
            # expert rows only.
            lab = expert[s0:s1]
            chunks[-1], states[-1], tasks_out[-1], eps[-1] = chunks[-1][lab], states[-1][lab], tasks_out[-1][lab], eps[-1][lab]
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
    )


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

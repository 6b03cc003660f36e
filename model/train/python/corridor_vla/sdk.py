"""Bring your own policy: serve a Python policy to ``corridor-executor`` over iceoryx2.

You write one method, :meth:`Policy.act`: an observation in (numpy views of the executor's
``Observation``), a chunk of T actions out (T x 7: delta EE position 3 [m/step], delta EE
rotation 3 [axis-angle, rad/step], gripper in [-1, 1]; one step is 50 ms). :func:`serve` does
the rest: it subscribes ``{prefix}/observation``, decides when a chunk is due (``lockstep``: when
the executor asks, ``async``: like the Rust runner's threshold trigger), checks what ``act``
returned (a :class:`ValueError` naming the field otherwise), writes the chunk *in place* into a
loaned shared-memory sample of ``{prefix}/chunk`` and sends it, stamped with a random session
id, a strictly increasing ``seq``, the observation it answers and the send time.

Optionally ``act`` also returns the *planned* realized delta p (T x 3) and K anchors (K x 3).
Without a plan the SDK declares the commanded delta position as the plan; without anchors it
derives them from the plan by the corridor's own selection (``corridor_vla.select_anchors``,
RDP epsilon = 1 mm + DP minimax, K = 3), so the executor's corridor check means "follow your
own plan" -- the log and the summary say so.

Example (reach: move toward the goal, at most 5 mm per step)::

    import numpy as np
    from corridor_vla.sdk import Policy, serve

    class Reach(Policy):
        def act(self, obs):
            p = obs.ee_cmd_pos.copy()         # chunks are integrated from the commanded pose
            rows = []
            for _ in range(20):               # T = 20 steps of 50 ms
                d = obs.goal - p
                n = np.linalg.norm(d)
                step = d if n < 0.005 else d * (0.005 / n)
                p += step
                rows.append([*step, 0, 0, 0, -1.0])   # no rotation, gripper open
            return np.array(rows)             # (T, 7); plan and anchors derived by the SDK

    if __name__ == "__main__":
        summary = serve(Reach(), prefix="corridor", mode="lockstep")
        print(summary.to_dict())

Run it against ``corridor-executor --clock sim --task reach --prefix corridor`` (lockstep), or
try the built-in one: ``python -m corridor_vla.sdk --example line --prefix corridor``.

Of the observations that queued while ``act`` computed only the newest is answered, and only if
it asks (an episode start on any of them carries over). ``serve(..., latency_ms=...)`` delays
each answer as a slower model would (:class:`Latency`: an evaluation condition, seeded). While
serving, the executor's telemetry (``{prefix}/telemetry``) is read back
(:mod:`corridor_vla.feedback`): state changes and faults are logged, and the summary counts the
transitions, the faults by name and the measured delay.

A vision policy also reads the camera's frames (``{prefix}/image``, ``corridor-camera serve``):
:class:`ImageSubscriber` receives them (numpy views ``[V, H, W, 3]``) and ``frame_for(obs)``
picks the frame that may answer an observation by the rule of the Rust
``ImageFrame::check_for`` (:func:`frame_problem`: shape and cameras of the policy's
:class:`FrameSpec`, same episode, not of a later observation, at most ``max_age`` older; with
``max_age`` 0 only the observation's own frame). ``serve(policy, frames=ImageSubscriber(...))``
hands each observation's frame to ``act`` as ``obs.frame``.

Needs the official iceoryx2 Python bindings (``iceoryx2==0.10.0``, scripts/requirements-train.txt).
The executor owns the services: :func:`serve` opens them (waiting up to ``connect_timeout_s`` for
the executor to create them) and never creates them.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import logging
import math
import re
import secrets
import signal
import sys
import time
from dataclasses import asdict, dataclass, field
from collections import deque
from pathlib import Path
from typing import Any, Callable, Deque, Dict, Optional, Sequence, Tuple, Union

import numpy as np

from . import _corridor, select_anchors, wire
from .feedback import ExecutorFeedback, fault_note
from .zenoh_link import ZenohConnection, ZenohLink
from .wire import (
    DP,
    DPOS,
    DROT,
    GRIPPER,
    GRIPPER_RANGE,
    K_MAX,
    OBS_FLAG_EPISODE_START,
    OBS_FLAG_REQUEST_CHUNK,
    T_MAX,
    ActionChunk,
    ImageFrame,
    Observation,
    Telemetry,
)

log = logging.getLogger("corridor_vla.sdk")

#: Columns a policy returns per step: delta pos 3, delta rot 3, gripper 1.
ACTION_COLS: int = GRIPPER + 1
#: Width D of the chunks the SDK sends: the actions plus the planned delta p (``wire.D_MIN``).
D_SENT: int = wire.D_MIN
#: Duration of one chunk step (ns): 50 ms, a 20 Hz policy.
STEP_PERIOD_NS: int = 50_000_000
#: The anchor selection the SDK derives anchors with: the executor monitor's default
#: (``[monitor] selection = "rdp"``, ``rdp_epsilon = 0.001``) and K = 3.
DEFAULT_K: int = 3
DEFAULT_EPSILON: float = wire.DEFAULT_RDP_EPSILON

#: ``Observation.flags`` bit: the executor runs simulated time (``--clock sim``), so a chunk's
#: ``send_time_ns`` is read in that clock. The one place this SDK reads it; until the contract
#: exports it, the bit is 4.
OBS_FLAG_SIM_CLOCK: int = wire.OBS_FLAG_SIM_CLOCK
#: Flags that hold from any observation of a burst until a chunk is computed; the others (the
#: chunk request) count only on the newest observation.
ACCUMULATED_FLAGS: int = OBS_FLAG_EPISODE_START

_COL_NAMES = ["dpos x", "dpos y", "dpos z", "drot x", "drot y", "drot z", "gripper"]


class SdkError(RuntimeError):
    """The SDK could not serve (services, contract, executor)."""


class ContractError(SdkError):
    """The Python mirrors or the services disagree with the Rust wire contract."""


class ExecutorNotFoundError(SdkError, TimeoutError):
    """No executor answered within the connect timeout (no services, or no observation)."""


class ChunkPublisherTakenError(SdkError):
    """``{prefix}/chunk`` already has its one publisher (another policy commands the arm)."""


class CameraNotFoundError(SdkError, TimeoutError):
    """``{prefix}/image`` did not appear within the connect timeout (no camera)."""


class NoFrameError(SdkError):
    """No received frame may answer the observation (none came, or each fails the frame check)."""


# ---------------------------------------------------------------------------------------------
# Limits a chunk must respect (the executor's `[chunk]` defaults, `corridor-executor
# --print-config`; corridor::msg::ChunkLimits::default). Checked here so that a policy bug is a
# ValueError in the policy process rather than a counted rejection in the executor.
@dataclass(frozen=True)
class ChunkLimits:
    max_step_translation: float = 0.05  # m per step: commanded delta pos, planned delta p, anchors
    max_step_rotation: float = 0.5  # rad per step


# ---------------------------------------------------------------------------------------------
# What the policy sees
class ObservationView:
    """One observation as numpy arrays (read-only views of a private copy of the sample).

    ``q``, ``qd`` (n_joints,), ``ee_pos`` (3,), ``ee_quat`` (4, w x y z), ``ee_cmd_pos`` (3,,
    the commanded EE position a chunk is integrated from), ``ee_cmd_quat`` (4,), ``gripper``
    (command in force, -1 open .. +1 closed), ``gripper_width`` (m), ``task_id`` (int) and
    ``task`` (its name), ``goal`` (3,), ``object`` (3,), ``flags``, ``seq``, ``time_ns``,
    ``episode``; :attr:`raw` is the ctypes ``wire.Observation``. :attr:`frame` is the camera
    frame (:class:`FrameView`) that ``serve(..., frames=...)`` picked for it, else None.

    For a policy slower than a chunk step (docs/method.md, "Latency and real-time chunking"):
    ``plan`` (plan_steps, 10), the rest of the plan the executor runs while the answer is
    computed (the chunk's rows as it was sent: dpos, drot, gripper, planned dp; row 0 starts where
    a chunk answering this observation starts), ``plan_seq`` (its chunk, 0 none) and
    ``delay_steps``, the executor's measured delay in chunk steps. A chunk whose first rows are
    copies of ``plan[:f]`` declares them with ``Chunk(frozen=f)`` (:func:`freeze` does both).
    """

    __slots__ = ("raw", "q", "qd", "ee_pos", "ee_quat", "ee_cmd_pos", "ee_cmd_quat", "goal", "object", "frame", "plan")

    def __init__(self, raw: Observation, frame: Optional["FrameView"] = None):
        self.raw = raw
        self.frame = frame
        n = min(int(raw.n_joints), wire.JOINTS_MAX)

        def view(name: str, n_used: Optional[int] = None) -> np.ndarray:
            a = np.ctypeslib.as_array(getattr(raw, name))
            if n_used is not None:
                a = a[:n_used]
            a.flags.writeable = False
            return a

        self.q = view("q", n)
        self.qd = view("qd", n)
        self.ee_pos = view("ee_pos")
        self.ee_quat = view("ee_quat")
        self.ee_cmd_pos = view("ee_cmd_pos")
        self.ee_cmd_quat = view("ee_cmd_quat")
        self.goal = view("goal")
        self.object = view("object")
        self.plan = view("plan", min(int(raw.plan_steps), wire.T_MAX))

    seq = property(lambda self: int(self.raw.seq))
    time_ns = property(lambda self: int(self.raw.time_ns))
    episode = property(lambda self: int(self.raw.episode))
    task_id = property(lambda self: int(self.raw.task_id))
    n_joints = property(lambda self: int(self.raw.n_joints))
    flags = property(lambda self: int(self.raw.flags))
    gripper = property(lambda self: float(self.raw.gripper))
    gripper_width = property(lambda self: float(self.raw.gripper_width))
    plan_seq = property(lambda self: int(self.raw.plan_seq))
    delay_steps = property(lambda self: int(self.raw.delay_steps))

    @property
    def task(self) -> str:
        t = self.task_id
        return wire.TASK_NAMES[t] if t < len(wire.TASK_NAMES) else f"task{t}"

    @property
    def episode_start(self) -> bool:
        return bool(self.flags & OBS_FLAG_EPISODE_START)

    @property
    def requested(self) -> bool:
        return bool(self.flags & OBS_FLAG_REQUEST_CHUNK)

    def __repr__(self) -> str:
        return f"ObservationView(seq={self.seq}, task={self.task}, ee_pos={self.ee_pos.round(4).tolist()}, flags={self.flags})"


def observation_problem(o: Observation) -> Optional[str]:
    """Why an observation is unusable (``corridor::msg::Observation::validate``), or None."""
    n = int(o.n_joints)
    if n == 0 or n > wire.JOINTS_MAX:
        return f"n_joints = {n} not in 1..={wire.JOINTS_MAX}"
    # math.isfinite over the ctypes arrays' values: a few µs, where numpy per field is ~10x that
    # (this runs for every observation).
    for name in ("q", "qd", "ee_pos", "ee_quat", "ee_cmd_pos", "ee_cmd_quat", "goal", "object"):
        v = getattr(o, name)
        if not all(map(math.isfinite, v[:n] if name in ("q", "qd") else v[:])):
            return f"non-finite {name}"
    for name in ("gripper", "gripper_width"):
        if not math.isfinite(getattr(o, name)):
            return f"non-finite {name}"
    return None


# ---------------------------------------------------------------------------------------------
# What the policy returns
@dataclass
class Chunk:
    """A policy's answer: ``actions`` (T, 7); optional ``planned_dp`` (T, 3) and ``anchors`` (K, 3);
    ``frozen``: its first rows are copies of the observation's ``plan`` (real-time chunking; the
    executor checks them bit for bit and refuses the chunk as ``frozen_mismatch`` otherwise)."""

    actions: Any
    planned_dp: Any = None
    anchors: Any = None
    frozen: int = 0


def freeze(obs: "ObservationView", actions: Any, planned_dp: Any = None, anchors: Any = None, catch_up: int = 10) -> Chunk:
    """Real-time chunking for any policy: the first ``min(obs.delay_steps, len(obs.plan), T)``
    rows of ``actions`` (and ``planned_dp``, the commanded delta pos when None) replaced by the
    observation's plan, and declared frozen. The executor has executed those steps of its plan by
    the time the chunk arrives; it splices the rest after them, from where the arm got to.
    ``catch_up``: what the policy's own rows would have moved beyond the plan's during the frozen
    steps is added back over this many rows after them (``corridor-policy --rtc-catch-up``, the
    same weights), so the chunk still gets to where the policy planned; 0: off."""
    a = np.array(_as_f32("actions", actions), dtype=np.float32)
    p = np.array(a[:, DPOS] if planned_dp is None else _as_f32("planned_dp", planned_dp), dtype=np.float32)
    t = a.shape[0]
    f = min(obs.delay_steps, obs.plan.shape[0], t)
    motion = np.concatenate([a[:, :6], p], axis=1)  # dpos, drot, planned dp
    plan_motion = np.concatenate([obs.plan[:f, :6], obs.plan[:f, DP]], axis=1)
    diff = (motion[:f] - plan_motion).sum(axis=0, dtype=np.float32)
    a[:f] = obs.plan[:f, : ACTION_COLS]
    p[:f] = obs.plan[:f, DP]
    n = min(f + int(catch_up), t) - f
    if f and n > 0:
        w = np.asarray(_corridor.rtc_catch_up_weights(n), np.float32)[:, None]
        a[f:f + n, :6] += w * diff[:6]
        p[f:f + n] += w * diff[6:]
    return Chunk(a, planned_dp=p, anchors=anchors, frozen=f)


class Policy:
    """Subclass and write :meth:`act`; :meth:`reset` is called at each episode start."""

    #: Anchors the SDK derives when :meth:`act` returns none.
    k: int = DEFAULT_K

    def act(self, obs: ObservationView) -> Union[np.ndarray, Chunk, Tuple[Any, ...]]:
        """Actions (T, 7) -- or a :class:`Chunk`, or ``(actions, planned_dp[, anchors])``."""
        raise NotImplementedError

    def reset(self) -> None:
        """A new episode starts (the observation carries ``OBS_FLAG_EPISODE_START``)."""


class FunctionPolicy(Policy):
    """A plain function ``obs -> actions | Chunk | tuple`` as a :class:`Policy`."""

    def __init__(self, fn: Callable[[ObservationView], Any], k: int = DEFAULT_K):
        self.fn, self.k = fn, k

    def act(self, obs: ObservationView):
        return self.fn(obs)


@dataclass
class PreparedChunk:
    """A checked chunk, float32 as it goes on the wire."""

    actions: np.ndarray  # (T, 7)
    planned_dp: np.ndarray  # (T, 3)
    anchors: np.ndarray  # (K, 3)
    planned_derived: bool  # planned_dp is the commanded delta pos
    anchors_derived: bool  # anchors chosen by select_anchors on planned_dp
    anchor_indices: Optional[np.ndarray] = None  # the steps they were taken from (derived only)
    frozen: int = 0  # leading rows copied from the observation's plan

    @property
    def t(self) -> int:
        return int(self.actions.shape[0])

    @property
    def k(self) -> int:
        return int(self.anchors.shape[0])


def _as_f32(name: str, x: Any) -> np.ndarray:
    try:
        a = np.asarray(x)
    except Exception as e:  # ragged lists, objects
        raise ValueError(f"{name}: not an array ({e})") from None
    if a.dtype == object or not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise ValueError(f"{name} must be a numeric array, got dtype {a.dtype}")
    with np.errstate(over="ignore"):
        return a.astype(np.float32)  # what the executor reads (a float64 beyond f32 becomes inf: caught below)


def _check_finite(name: str, a: np.ndarray, col_names: Optional[Sequence[str]] = None) -> None:
    finite = np.isfinite(a)
    if finite.all():  # the common case, one reduction
        return
    bad = np.argwhere(~finite)
    if bad.size:
        i = tuple(int(v) for v in bad[0])
        what = f" ({col_names[i[1]]})" if col_names is not None and len(i) == 2 else ""
        raise ValueError(f"{name}[{', '.join(map(str, i))}]{what} is not finite ({a[i]}); every value must be finite")


def _check_norms(name: str, rows: np.ndarray, limit: float, unit: str, sub: str, label: str, key: str) -> None:
    r = rows.astype(np.float64)
    norms = np.sqrt(np.add.reduce(r * r, axis=1))  # np.linalg.norm(r, axis=1), without its dispatch
    if norms.max() <= limit:  # the common case (rows are finite here: checked before)
        return
    over = np.flatnonzero(norms > limit)
    if over.size:
        i = int(over[0])
        raise ValueError(f"{name}[{i}{sub}]{label} has norm {norms[i]:.6g} {unit}, more than {limit:g} {unit} per step "
                         f"(the executor's {key}); {over.size} step(s) over")


def prepare_chunk(result: Any, k: int = DEFAULT_K, epsilon: float = DEFAULT_EPSILON, limits: ChunkLimits = ChunkLimits()) -> PreparedChunk:
    """Check a policy's answer and fill in what it left out; ValueError naming the field otherwise.

    ``result``: actions (T, 7), a :class:`Chunk`, or a tuple ``(actions, planned_dp[, anchors])``.
    Without ``planned_dp`` the commanded delta pos (columns 0..3) is the plan; without ``anchors``
    the K = min(k, T) anchors are the plan's steps that ``select_anchors(planned_dp, k, "rdp",
    epsilon)`` picks (of the float32 values sent, as the executor's monitor sees them).
    """
    frozen = 0
    if isinstance(result, Chunk):
        actions, planned, anchors, frozen = result.actions, result.planned_dp, result.anchors, int(result.frozen)
    elif isinstance(result, tuple):
        if not 1 <= len(result) <= 3:
            raise ValueError(f"act() returned a tuple of {len(result)} items; expected (actions[, planned_dp[, anchors]])")
        actions, planned, anchors = (tuple(result) + (None, None))[:3]
    else:
        actions, planned, anchors = result, None, None
    if actions is None:
        raise ValueError("actions is None; act() must return actions of shape (T, 7)")
    a = _as_f32("actions", actions)
    if a.ndim != 2 or a.shape[1] != ACTION_COLS:
        raise ValueError(f"actions must have shape (T, {ACTION_COLS}) [dpos 3, drot 3, gripper], got {a.shape}")
    t = a.shape[0]
    if t == 0:
        raise ValueError("actions has T = 0 steps; at least 1")
    if t > T_MAX:
        raise ValueError(f"actions has T = {t} steps, too many: at most T_MAX = {T_MAX}")
    _check_finite("actions", a, _COL_NAMES)
    if not 0 <= frozen <= t:
        raise ValueError(f"frozen = {frozen} rows, must be in 0..=T = {t} (the rows copied from the observation's plan)")
    g = a[:, GRIPPER].astype(np.float64)
    lo, hi = GRIPPER_RANGE
    out = np.flatnonzero((g < lo) | (g > hi))
    if out.size:
        i = int(out[0])
        raise ValueError(f"actions[{i}, {GRIPPER}] (gripper) = {g[i]:g} is outside [{lo:g}, {hi:g}] (-1 open, +1 closed)")
    _check_norms("actions", a[:, DPOS], limits.max_step_translation, "m", f", {DPOS.start}:{DPOS.stop}", " (dpos)", "chunk.max_step_translation")
    _check_norms("actions", a[:, DROT], limits.max_step_rotation, "rad", f", {DROT.start}:{DROT.stop}", " (drot)", "chunk.max_step_rotation")

    if planned is None:
        p = np.ascontiguousarray(a[:, DPOS])
        planned_derived = True
    else:
        p = _as_f32("planned_dp", planned)
        if p.shape != (t, 3):
            raise ValueError(f"planned_dp must have shape (T, 3) = ({t}, 3) like actions, got {p.shape}")
        _check_finite("planned_dp", p)
        _check_norms("planned_dp", p, limits.max_step_translation, "m", "", "", "chunk.max_step_translation")
        planned_derived = False

    idx = None
    if anchors is None:
        kk = int(k)
        if kk < 1 or kk > K_MAX:
            raise ValueError(f"k = {kk} anchors not in 1..={K_MAX}")
        kk = min(kk, t)
        sel, _ = select_anchors(np.ascontiguousarray(p, dtype=np.float64)[None], kk, "rdp", float(epsilon))
        idx = sel[0]
        an = np.ascontiguousarray(p[idx])
        anchors_derived = True
    else:
        an = _as_f32("anchors", anchors)
        if an.ndim != 2 or an.shape[1] != 3:
            raise ValueError(f"anchors must have shape (K, 3), got {an.shape}")
        kk = an.shape[0]
        if kk < 1 or kk > min(K_MAX, t):
            raise ValueError(f"anchors has K = {kk}; K must be in 1..=min(K_MAX = {K_MAX}, T = {t})")
        _check_finite("anchors", an)
        _check_norms("anchors", an, limits.max_step_translation, "m", "", "", "chunk.max_step_translation")
        anchors_derived = False
    return PreparedChunk(np.ascontiguousarray(a), np.ascontiguousarray(p), an, planned_derived, anchors_derived, idx, frozen)


def write_chunk(c: ActionChunk, pc: PreparedChunk, *, seq: int, session: int, obs_seq: int, obs_time_ns: int,
                obs_digest: int, step_period_ns: int = STEP_PERIOD_NS, send_time_ns: Optional[int] = None) -> None:
    """Write ``pc`` into the chunk ``c`` where it lies (the loaned shared memory): numpy views
    over its ``actions``/``anchors`` arrays, no intermediate chunk. ``obs_digest`` is
    :func:`corridor_vla.wire.observation_digest` of the observation answered (the executor
    refuses a chunk without the digest of what it published). ``send_time_ns`` is stamped last:
    the given one (an executor in simulated time: the observation's time plus the delay the
    evaluation applies), else CLOCK_MONOTONIC now (``time.monotonic_ns()``)."""
    ctypes.memset(ctypes.addressof(c), 0, ctypes.sizeof(c))  # loaned memory holds an old sample
    t, k = pc.t, pc.k
    c.seq, c.session, c.obs_seq, c.obs_time_ns, c.obs_digest = seq, session, obs_seq, obs_time_ns, obs_digest
    c.step_period_ns = step_period_ns
    c.t, c.d, c.k, c.flags, c.frozen = t, D_SENT, k, 0, pc.frozen
    acts = np.ctypeslib.as_array(c.actions)  # (T_MAX, D_MAX) float32 view of the payload
    acts[:t, :ACTION_COLS] = pc.actions
    acts[:t, DP] = pc.planned_dp
    np.ctypeslib.as_array(c.anchors)[:k] = pc.anchors
    c.send_time_ns = time.monotonic_ns() if send_time_ns is None else send_time_ns


# ---------------------------------------------------------------------------------------------
# Latency as an evaluation condition
class Latency:
    """The delay of each answer: ``ms`` plus a uniform jitter in [-``jitter_ms``, +``jitter_ms``],
    clamped at 0, one draw per chunk sent from ``numpy.random.default_rng(seed)``: the same
    seed gives the same delays, chunk for chunk."""

    def __init__(self, ms: float = 0.0, jitter_ms: float = 0.0, seed: int = 0):
        for name, v in (("latency_ms", ms), ("latency_jitter_ms", jitter_ms)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} = {v!r}: expected a finite number of milliseconds >= 0")
        if not (isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and seed >= 0):
            raise ValueError(f"latency_seed = {seed!r}: expected an integer >= 0")
        self.ms, self.jitter_ms, self.seed = float(ms), float(jitter_ms), int(seed)
        self.rng = np.random.default_rng(self.seed)

    def draw_ns(self) -> int:
        """The next chunk's delay (ns)."""
        ms = self.ms + float(self.rng.uniform(-self.jitter_ms, self.jitter_ms))
        return int(round(max(ms, 0.0) * 1e6))


# ---------------------------------------------------------------------------------------------
# When to compute a chunk (model/src/trigger.rs)
class Trigger:
    """The Rust policy's trigger. ``lockstep``: only when the executor asks (``REQUEST_CHUNK``)
    or an episode starts. ``async``: also with nothing sent yet, after the observation sequence
    went backwards (executor restarted), and when at most ``threshold x T`` steps of the last
    chunk remain (one observation per chunk step, so ``obs.seq - chunk.obs_seq`` steps are used)."""

    def __init__(self, mode: str, threshold: float = 0.5):
        if mode not in ("lockstep", "async"):
            raise ValueError(f"mode must be 'lockstep' or 'async', got {mode!r}")
        if not (isinstance(threshold, (int, float)) and np.isfinite(threshold) and 0.0 <= threshold <= 1.0):
            raise ValueError(f"threshold = {threshold!r} not in [0, 1]")
        self.mode, self.threshold = mode, float(threshold)
        self.last_obs_seq: Optional[int] = None
        self.t = 0

    def decide(self, obs_seq: int, flags: int) -> Optional[str]:
        if flags & OBS_FLAG_EPISODE_START:
            return "episode_start"
        if flags & OBS_FLAG_REQUEST_CHUNK:
            return "requested"
        if self.mode == "lockstep":
            return None
        if self.last_obs_seq is None:
            return "no_chunk"
        if obs_seq < self.last_obs_seq:
            return "sequence_reset"
        remaining = max(self.t - (obs_seq - self.last_obs_seq), 0)
        return "threshold" if remaining <= self.threshold * self.t else None

    def sent(self, obs_seq: int, t: int) -> None:
        self.last_obs_seq, self.t = obs_seq, t

    def reset(self) -> None:
        self.last_obs_seq = None


# ---------------------------------------------------------------------------------------------
# Services
def check_contract() -> None:
    """The mirrors' type names and sizes are the Rust exports' (ContractError otherwise)."""
    for name, cls in (("ActionChunk", ActionChunk), ("Observation", Observation), ("Telemetry", Telemetry)):
        info = _corridor.MESSAGES[name]
        if cls.type_name() != info["type_name"] or ctypes.sizeof(cls) != info["size"]:
            raise ContractError(f"{name}: the mirror is {cls.type_name()} ({ctypes.sizeof(cls)} bytes), the Rust extension "
                                f"exports {info['type_name']} ({info['size']} bytes): rebuild the extension (make ext)")


def _err_name(e: BaseException) -> str:
    return str(e.args[0]) if e.args else type(e).__name__


_TYPE_DETAIL = re.compile(r'type_name: StaticString<\d+> \{ len: \d+, data: "([^"]*)" \}, size: (\d+)')


def _check_service_type(srv: Any, cls: Any, name: str) -> None:
    """The service's payload type name and size are the mirror's. iceoryx2 0.10's Python
    TypeDetail has no getters, so they are read from its Debug text; iceoryx2 itself already
    refused an open with other type details (IncompatibleTypes)."""
    text = str(srv.static_config.message_type_details.payload)
    m = _TYPE_DETAIL.search(text)
    if m is None:
        return
    tn, size = m.group(1), int(m.group(2))
    if tn != cls.type_name() or size != ctypes.sizeof(cls):
        raise ContractError(f"{name} carries {tn} ({size} bytes); this SDK speaks {cls.type_name()} ({ctypes.sizeof(cls)} bytes)")


def _take(subscriber: Any, cls: Any) -> Optional[Any]:
    """A copy of the oldest pending sample of ``subscriber`` as ``cls``, or None. The sample
    goes back at once (a service lends only 2 per subscriber)."""
    s = subscriber.receive()
    if s is None:
        return None
    m = cls()
    ctypes.memmove(ctypes.addressof(m), s.payload_ptr, ctypes.sizeof(m))
    s.delete()
    return m


class Connection:
    """The node, the observation subscriber and the (single) chunk publisher on ``prefix``,
    and the subscriber of the executor's telemetry (None when it cannot be had)."""

    def __init__(self, prefix: str, connect_timeout_s: float = 10.0, takeover_timeout_s: float = 1.0):
        try:
            import iceoryx2 as iox2
        except ImportError as e:
            raise SdkError("the iceoryx2 Python package is not installed (pip install iceoryx2==0.10.0; "
                           "scripts/requirements-train.txt)") from e
        check_contract()
        self.iox2 = iox2
        self.prefix = prefix
        iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
        # A config in code (iceoryx2's defaults, like corridor-ipc): no config-file search, no
        # warning; no signal handlers (Ctrl-C stays Python's KeyboardInterrupt).
        self.node = (iox2.NodeBuilder.new().config(iox2.config.default())
                     .signal_handling_mode(iox2.SignalHandlingMode.Disabled).create(iox2.ServiceType.Ipc))
        self.obs_name, self.chunk_name = f"{prefix}/observation", f"{prefix}/chunk"
        deadline = time.monotonic() + connect_timeout_s
        self.obs_srv = self._open(self.obs_name, Observation, deadline, connect_timeout_s)
        self.chunk_srv = self._open(self.chunk_name, ActionChunk, deadline, connect_timeout_s)
        maxp = self.chunk_srv.static_config.max_publishers
        if maxp != 1:
            raise ChunkPublisherTakenError(f"{self.chunk_name} admits {maxp} publishers, not 1: it was created by a program with "
                                           "other settings; stop it (or use another prefix)")
        # Before the two ports a lockstep executor waits for: it sends no record we miss.
        self.telemetry_name = f"{prefix}/telemetry"
        self.telemetry = self._telemetry_subscriber()
        self.publisher = self._chunk_publisher(takeover_timeout_s)
        self.subscriber = self.obs_srv.subscriber_builder().buffer_size(4).create()

    def _telemetry_subscriber(self):
        """The subscriber of the executor's telemetry, or None (warned): the feedback is a
        report, serving goes on without it. The executor creates its services together, so one
        try, no wait."""
        iox2 = self.iox2
        try:
            srv = _open_service(iox2, self.node, self.telemetry_name, Telemetry, time.monotonic(), "executor", SdkError)
            sub = srv.subscriber_builder().buffer_size(4).create()
        except ContractError:
            raise
        except (SdkError, iox2.SubscriberCreateError) as e:
            log.warning("no executor feedback: cannot subscribe to %s (%s); serving without it", self.telemetry_name, _err_name(e))
            return None
        self.telemetry_srv = srv
        return sub

    def _open(self, name: str, cls: Any, deadline: float, timeout_s: float):
        return _open_service(self.iox2, self.node, name, cls, deadline, "executor", lambda what: ExecutorNotFoundError(
            f"no executor: {name} not found within {timeout_s:g} s ({what}); start corridor-executor with --prefix {self.prefix}"))

    def _chunk_publisher(self, takeover_timeout_s: float):
        iox2 = self.iox2
        deadline = time.monotonic() + takeover_timeout_s
        while True:
            try:
                return self.chunk_srv.publisher_builder().create()
            except iox2.PublisherCreateError as e:
                if _err_name(e) != "ExceedsMaxSupportedPublishers":
                    raise SdkError(f"cannot publish on {self.chunk_name}: {_err_name(e)}") from None
            if time.monotonic() >= deadline:
                raise ChunkPublisherTakenError(
                    f"another policy is already publishing chunks on {self.chunk_name}; one commanding process per arm "
                    f"(the executor admits a single chunk publisher): stop it first (attached: {self._attached()})") from None
            # A SIGKILLed predecessor keeps its port until its dead node is cleaned up.
            self.chunk_srv.try_cleanup_dead_nodes()
            time.sleep(0.01)

    def _attached(self) -> str:
        """``pid N (executable), ...`` of the other processes attached to the chunk service (the
        Python bindings do not say which one holds the publisher; the executor is one of them)."""
        out = []
        try:
            st = self.iox2.ServiceType.Ipc
            me = self.node.id.value
            for state in self.chunk_srv.nodes:
                try:
                    view = state[0]
                    if view.id.value == me:
                        continue
                    d = view.details
                    m = re.search(r'data: "([^"]*)"', str(d.executable)) if d is not None else None
                    out.append(f"pid {view.id.pid(st)}" + (f" ({m.group(1)})" if m else ""))
                except Exception:  # a dead or inaccessible node
                    continue
        except Exception:
            pass
        return ", ".join(out) or "unknown"

    def receive(self) -> Optional[Observation]:
        """The oldest pending observation (a copy; the sample goes back at once), or None."""
        return _take(self.subscriber, Observation)

    def receive_telemetry(self) -> Optional[Telemetry]:
        """The oldest pending telemetry record (a copy), or None (also without a subscriber)."""
        return None if self.telemetry is None else _take(self.telemetry, Telemetry)

    def send(self, fill: Callable[[ActionChunk], None]) -> bool:
        """Loan a chunk, let ``fill`` write it in place, send it; whether anyone heard it."""
        sample = self.publisher.loan_uninit()
        fill(ctypes.cast(sample.payload_ptr, ctypes.POINTER(ActionChunk)).contents)
        return bool(sample.assume_init().send())

    def refused(self) -> Dict[str, int]:
        return {}  # iceoryx2 matches the type itself

    def executor_present(self) -> bool:
        return self.obs_srv.dynamic_config.number_of_publishers > 0

    def close(self) -> None:
        for a in ("subscriber", "publisher", "telemetry"):
            p = getattr(self, a, None)
            if p is not None:
                p.delete()
                setattr(self, a, None)


# ---------------------------------------------------------------------------------------------
# Camera frames (corridor::msg::vision): {prefix}/image
@dataclass(frozen=True)
class FrameSpec:
    """What a policy expects of its frames (``corridor::msg::FrameSpec``): the cameras' hash
    (``wire.cameras_hash`` of the names in view order), views, width, height, and the oldest
    frame it accepts, ``max_age_ns`` older than the observation (0: only its own frame)."""

    cameras_hash: int
    views: int
    width: int
    height: int
    max_age_ns: int = 0

    @property
    def bytes(self) -> int:
        return self.views * self.width * self.height * wire.IMAGE_CHANNELS

    @staticmethod
    def for_cameras(cameras: Sequence[str], width: int, height: int, max_age_ms: float = 0.0) -> "FrameSpec":
        """The spec of frames of these cameras (view order) and size."""
        return FrameSpec(wire.cameras_hash(cameras), len(cameras), int(width), int(height), _age_ns(max_age_ms))

    @staticmethod
    def from_manifest(bundle: Union[str, Path]) -> "FrameSpec":
        """The ``[image]`` table of a vision bundle's manifest (a bundle folder or its
        manifest.toml); ValueError when it has none."""
        import tomllib

        p = Path(bundle)
        if p.is_dir():
            p = p / "manifest.toml"
        with open(p, "rb") as f:
            man = tomllib.load(f)
        im = man.get("image")
        if im is None:
            raise ValueError(f"{p}: no [image] table (not a vision bundle)")
        spec = FrameSpec(int(im["cameras_hash"]), len(im["cameras"]), int(im["width"]), int(im["height"]), _age_ns(im.get("max_age_ms", 0.0)))
        if spec.cameras_hash != wire.cameras_hash(im["cameras"]):
            log.warning("%s: [image] cameras_hash %d is not the hash of its cameras %s", p, spec.cameras_hash, im["cameras"])
        return spec


def _age_ns(ms: float) -> int:
    ms = float(ms)
    if not (math.isfinite(ms) and ms >= 0.0):
        raise ValueError(f"max_age_ms = {ms}: expected milliseconds >= 0")
    return int(round(ms * 1e6))


class FrameError(ValueError):
    """Why a frame may not answer an observation (``corridor::msg::FrameError``); ``kind`` is one
    of ``bad_shape``, ``wrong_cameras``, ``other_episode``, ``from_the_future``, ``stale``."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


def frame_problem(frame: ImageFrame, obs: Any, spec: FrameSpec) -> Optional[FrameError]:
    """Why ``frame`` may not be used to answer ``obs`` (a ``wire.Observation`` or an
    :class:`ObservationView`), or None: the rule of ``ImageFrame::check_for``, in its order --
    shape within capacity, the spec's views, size and cameras, the observation's episode, not of a
    later observation, at most ``spec.max_age_ns`` older (with 0: only the observation's own)."""
    o = getattr(obs, "raw", obs)
    v, w, h = int(frame.views), int(frame.width), int(frame.height)
    if v == 0 or v > wire.VIEWS_MAX or w == 0 or h == 0 or w * h > wire.IMAGE_PIXELS_MAX:
        return FrameError("bad_shape", f"frame of {v} views of {w}x{h} is outside 1..={wire.VIEWS_MAX} views of at most "
                                       f"{wire.IMAGE_PIXELS_MAX} pixels")
    if (v, w, h, int(frame.cameras_hash)) != (spec.views, spec.width, spec.height, spec.cameras_hash):
        return FrameError("wrong_cameras", f"frame from cameras {int(frame.cameras_hash):#018x} ({v} views of {w}x{h}), the policy was "
                                           f"trained on {spec.cameras_hash:#018x} ({spec.views} views of {spec.width}x{spec.height})")
    if int(frame.episode) != int(o.episode):
        return FrameError("other_episode", f"frame belongs to episode {int(frame.episode)}, the observation to {int(o.episode)}")
    if int(frame.obs_seq) > int(o.seq) or int(frame.time_ns) > int(o.time_ns):
        return FrameError("from_the_future", f"frame shows observation {int(frame.obs_seq)}, later than {int(o.seq)}")
    age = int(o.time_ns) - int(frame.time_ns)
    if age > spec.max_age_ns or (spec.max_age_ns == 0 and int(frame.obs_seq) != int(o.seq)):
        return FrameError("stale", f"stale frame: it shows the scene {age / 1e6:.1f} ms before the observation")
    return None


def check_frame(frame: ImageFrame, obs: Any, spec: FrameSpec) -> None:
    """Raise the :class:`FrameError` of :func:`frame_problem`, if any."""
    e = frame_problem(frame, obs, spec)
    if e is not None:
        raise e


class FrameView:
    """One received frame (a private copy of the sample): :attr:`pixels` is a read-only numpy
    view ``[views, height, width, 3]`` uint8 of its image data; ``seq``, ``obs_seq``,
    ``time_ns``, ``send_time_ns``, ``cameras_hash``, ``episode``, ``views``, ``width``,
    ``height``; :attr:`raw` is the ctypes ``wire.ImageFrame``."""

    __slots__ = ("raw", "pixels")

    def __init__(self, raw: ImageFrame):
        self.raw = raw
        v, h, w = int(raw.views), int(raw.height), int(raw.width)
        n = v * h * w * wire.IMAGE_CHANNELS
        if not 0 < n <= ctypes.sizeof(raw.pixels):
            a = np.zeros((0, 0, 0, wire.IMAGE_CHANNELS), np.uint8)  # a frame of no or impossible shape (frame_problem says so)
        else:
            a = np.ctypeslib.as_array(raw.pixels)[:n].reshape(v, h, w, wire.IMAGE_CHANNELS)
        a.flags.writeable = False
        self.pixels = a

    seq = property(lambda self: int(self.raw.seq))
    obs_seq = property(lambda self: int(self.raw.obs_seq))
    time_ns = property(lambda self: int(self.raw.time_ns))
    send_time_ns = property(lambda self: int(self.raw.send_time_ns))
    cameras_hash = property(lambda self: int(self.raw.cameras_hash))
    episode = property(lambda self: int(self.raw.episode))
    views = property(lambda self: int(self.raw.views))
    width = property(lambda self: int(self.raw.width))
    height = property(lambda self: int(self.raw.height))

    def __repr__(self) -> str:
        return f"FrameView(seq={self.seq}, obs_seq={self.obs_seq}, episode={self.episode}, {self.views}x{self.height}x{self.width})"


def _open_service(iox2: Any, node: Any, name: str, cls: Any, deadline: float, peer: str, not_found: Callable[[str], Exception]):
    """Open the publish-subscribe service ``name`` of ``cls`` that ``peer`` (the executor, the
    camera) creates, retrying until ``deadline``; then ``not_found(reason)`` is raised. A service of
    another type is a :class:`ContractError` at once."""
    while True:
        try:
            srv = node.service_builder(iox2.ServiceName.new(name)).publish_subscribe(cls).open()
        except iox2.PublishSubscribeOpenError as e:
            what = _err_name(e)
            if what == "IncompatibleTypes":
                raise ContractError(f"{name} exists with another message type than {cls.type_name()} "
                                    f"({ctypes.sizeof(cls)} bytes): {peer} and SDK are built from different contracts") from None
            if what not in ("DoesNotExist", "InsufficientPermissions", "ServiceInCorruptedState", "IsMarkedForDestruction",
                            "HangsInCreation"):
                raise SdkError(f"cannot open {name}: {what}") from None
            if time.monotonic() >= deadline:
                raise not_found(what) from None
            time.sleep(0.05)
            continue
        _check_service_type(srv, cls, name)
        return srv


class ImageSubscriber:
    """Subscriber of ``{prefix}/image``, the camera's frames, for a vision policy.

    The camera (``corridor-camera serve``) owns the service: this opens it, waiting up to
    ``connect_timeout_s`` for it to appear (:class:`CameraNotFoundError`). Received frames are
    copied out of the shared memory at once (the service lends 2 samples per subscriber) and the
    newest ``keep`` are kept; :meth:`frame_for` picks the one that may answer an observation.
    """

    def __init__(self, prefix: str, spec: FrameSpec, connect_timeout_s: float = 10.0, keep: int = 8, node: Any = None):
        try:
            import iceoryx2 as iox2
        except ImportError as e:
            raise SdkError("the iceoryx2 Python package is not installed (pip install iceoryx2==0.10.0; "
                           "scripts/requirements-train.txt)") from e
        info = _corridor.MESSAGES["ImageFrame"]
        if ImageFrame.type_name() != info["type_name"] or ctypes.sizeof(ImageFrame) != info["size"]:
            raise ContractError(f"ImageFrame: the mirror is {ImageFrame.type_name()}, the Rust extension exports {info['type_name']}: "
                                "rebuild the extension (make ext)")
        self.iox2, self.prefix, self.spec = iox2, prefix, spec
        iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
        self.node = node or (iox2.NodeBuilder.new().config(iox2.config.default())
                             .signal_handling_mode(iox2.SignalHandlingMode.Disabled).create(iox2.ServiceType.Ipc))
        self.name = f"{prefix}/image"
        deadline = time.monotonic() + connect_timeout_s
        self.srv = _open_service(iox2, self.node, self.name, ImageFrame, deadline, "camera", lambda what: CameraNotFoundError(
            f"no camera: {self.name} not found within {connect_timeout_s:g} s ({what}); start "
            f"corridor-camera serve --prefix {prefix} (and corridor-executor --publish-scene)"))
        self.subscriber = self.srv.subscriber_builder().buffer_size(4).create()
        self.frames: Deque[FrameView] = deque(maxlen=max(1, int(keep)))
        self.received = 0

    def camera_present(self) -> bool:
        """A publisher (the camera) is attached to the service."""
        return self.srv.dynamic_config.number_of_publishers > 0

    def receive(self) -> Optional[FrameView]:
        """The oldest pending frame (a copy; the sample goes back at once), or None. It is also
        kept for :meth:`frame_for`."""
        f = _take(self.subscriber, ImageFrame)
        if f is None:
            return None
        v = FrameView(f)
        self.frames.append(v)
        self.received += 1
        return v

    def poll(self) -> int:
        """Take every pending frame; how many came."""
        n = 0
        while self.receive() is not None:
            n += 1
        return n

    def _pick(self, obs: Any, spec: FrameSpec) -> Tuple[Optional[FrameView], Optional[FrameError]]:
        first_err = None
        for v in reversed(self.frames):  # newest first
            e = frame_problem(v.raw, obs, spec)
            if e is None:
                return v, None
            first_err = first_err or e
        return None, first_err

    def frame_for(self, obs: Any, timeout_s: float = 0.0, poll_s: float = 0.0002, own_only: bool = False) -> FrameView:
        """The newest received frame that may answer ``obs`` (:func:`frame_problem` with the
        spec; ``own_only``: with ``max_age_ns`` 0, i.e. only the observation's own frame, as
        the Rust policy runner takes frames in lockstep), waiting up to ``timeout_s`` for it to
        come (the camera renders an observation's frame after the observation is sent).
        :class:`NoFrameError` saying why otherwise: no frame at all, or the newest frame's problem."""
        spec = FrameSpec(self.spec.cameras_hash, self.spec.views, self.spec.width, self.spec.height, 0) if own_only else self.spec
        deadline = time.monotonic() + timeout_s
        while True:
            self.poll()
            v, err = self._pick(obs, spec)
            if v is not None:
                return v
            if time.monotonic() >= deadline:
                o = getattr(obs, "raw", obs)
                why = str(err) if err is not None else f"no frame received on {self.name}"
                raise NoFrameError(f"no frame for observation {int(o.seq)} (episode {int(o.episode)}) within {timeout_s:g} s: {why}")
            time.sleep(poll_s)

    def close(self) -> None:
        if getattr(self, "subscriber", None) is not None:
            self.subscriber.delete()
            self.subscriber = None


# ---------------------------------------------------------------------------------------------
# The serve loop
#: Observations answered that :func:`serve` remembers, to refuse replays of them (as the Rust runner).
ANSWERED_KEPT = 16


@dataclass
class ServeSummary:
    prefix: str
    mode: str
    session: str  # hex
    transport: str = "iceoryx2"
    observations: int = 0
    bad_observations: int = 0
    superseded_observations: int = 0
    chunks_sent: int = 0
    chunks_unheard: int = 0
    invalid_chunks: int = 0  # answers refused by prepare_chunk and not sent (skip_invalid only)
    frames_missing: int = 0  # chunk requests left unanswered for want of a usable camera frame (frames= only)
    replayed_observations: int = 0  # observations not answered: the same seq and digest was answered already
    first_seq: Optional[int] = None
    last_seq: Optional[int] = None
    episodes_started: int = 0
    planned_from_dpos: int = 0
    anchors_derived: int = 0
    anchors_from_policy: int = 0
    anchors: str = ""
    stop_reason: str = ""
    duration_s: float = 0.0
    act_ms_p50: Optional[float] = None
    act_ms_max: Optional[float] = None
    reasons: Dict[str, int] = field(default_factory=dict)
    refused: Dict[str, int] = field(default_factory=dict)  # Zenoh samples refused, by reason
    # Latency as an evaluation condition (serve(latency_ms=...)): the setting and the delays applied.
    latency_ms: float = 0.0
    latency_jitter_ms: float = 0.0
    latency_seed: int = 0
    delay_ms_p50: Optional[float] = None
    delay_ms_max: Optional[float] = None
    # The executor's feedback (its telemetry, corridor_vla.feedback): records read, transitions
    # into each state and faults by name while serving (only non-zero), the measured delay
    # (answered observation -> first record running the chunk, executor clock).
    telemetry_records: int = 0
    executor_states: Dict[str, int] = field(default_factory=dict)
    executor_faults: Dict[str, int] = field(default_factory=dict)
    measured_delay_ms_p50: Optional[float] = None
    measured_delay_ms_max: Optional[float] = None
    measured_chunks: int = 0  # chunks with a measured delay
    delay_steps_max: int = 0  # the executor's own delay estimate (Observation.delay_steps, chunk steps): largest, last
    delay_steps_last: int = 0

    def to_dict(self) -> Dict[str, Any]:
        return asdict(self)


def _anchor_note(s: ServeSummary, k: int, eps: float) -> str:
    derived = (f"derived by the corridor's own selection (RDP epsilon = {eps * 1e3:g} mm + DP, K = {k}) from the planned "
               f"delta p{' (the commanded delta pos, no plan given)' if s.planned_from_dpos else ''}: the executor's corridor "
               "means 'follow your own plan'")
    if s.anchors_derived and not s.anchors_from_policy:
        return derived
    if s.anchors_from_policy and not s.anchors_derived:
        return "given by the policy"
    if s.anchors_derived:
        return f"{s.anchors_from_policy} chunks with the policy's own anchors, {s.anchors_derived} {derived}"
    return "no chunk sent"


def _new_session() -> int:
    while True:
        s = secrets.randbits(64)
        if s:
            return s


def serve(policy: Union[Policy, Callable[[ObservationView], Any]], prefix: str = "corridor", mode: str = "lockstep",
          threshold: float = 0.5, *, k: Optional[int] = None, epsilon: float = DEFAULT_EPSILON,
          limits: ChunkLimits = ChunkLimits(), connect_timeout_s: float = 10.0, idle_timeout_s: float = 10.0,
          duration_s: Optional[float] = None, max_chunks: Optional[int] = None, session: Optional[int] = None,
          first_seq: int = 1, step_period_ns: int = STEP_PERIOD_NS, poll_s: float = 0.0002,
          zenoh: Optional[ZenohLink] = None, skip_invalid: bool = False, frames: Optional[ImageSubscriber] = None,
          frame_timeout_s: float = 1.0, latency_ms: float = 0.0, latency_jitter_ms: float = 0.0,
          latency_seed: int = 0) -> ServeSummary:
    """Serve ``policy`` to the executor on ``prefix`` until it goes away; returns the summary.

    ``mode``: ``"lockstep"`` answers only the executor's requests (``OBS_FLAG_REQUEST_CHUNK``) and
    episode starts -- use it with ``corridor-executor --clock sim``; ``"async"`` also computes a
    chunk whenever at most ``threshold x T`` steps of the last one remain (``--clock wall``).

    Ends when the executor's observation publisher is gone, no observation came for
    ``idle_timeout_s``, ``duration_s`` passed, ``max_chunks`` were sent, or on Ctrl-C/SIGTERM
    (``stop_reason``). Raises :class:`ExecutorNotFoundError` when no observation arrives within
    ``connect_timeout_s`` (services missing, or nobody publishing), :class:`ChunkPublisherTakenError`
    when another process holds ``{prefix}/chunk``, :class:`ContractError` on a type mismatch, and
    the ValueError of :func:`prepare_chunk` (naming the field) when ``act`` returns a bad chunk.

    ``zenoh``: talk to ``corridor bridge robot`` over Zenoh instead of iceoryx2 (a policy on
    another machine, :mod:`corridor_vla.zenoh_link`); ``prefix`` is then only a label. The
    executor's absence over a network is a silence, so ``idle_timeout_s`` ends the run.

    ``skip_invalid``: an answer that :func:`prepare_chunk` refuses is logged, counted
    (``invalid_chunks``) and not sent, and serving goes on -- what ``corridor-policy`` does with
    a sampled chunk that fails ``ActionChunk::validate``. For a learned policy, whose rare
    out-of-bounds sample is not a bug; a scripted policy is better off with the error.

    ``frames``: a vision policy's camera (:class:`ImageSubscriber`). Each observation ``act``
    answers gets the frame :meth:`ImageSubscriber.frame_for` picks for it as ``obs.frame``
    (in lockstep the observation's own frame, as the Rust runner; in async mode the newest
    within the spec's age bound), waiting up to ``frame_timeout_s``; without one the observation
    is not answered (logged, counted in ``frames_missing``; in lockstep the executor asks again).

    ``latency_ms``, ``latency_jitter_ms``, ``latency_seed``: evaluate under a slower policy. Each
    chunk sent gets a delay of ``latency_ms`` plus a uniform jitter in +-``latency_jitter_ms``
    (clamped at 0; :class:`Latency`, seeded: reproducible). An executor in simulated time (the
    observation carries ``OBS_FLAG_SIM_CLOCK``) gets the chunk at once, stamped ``send_time_ns =
    obs.time_ns + delay``, and holds it until its clock reaches that; otherwise the SDK sleeps
    after ``act`` until the delay has passed since the observation was received (not at all if
    ``act`` took longer) and sends then. The summary has the setting and the delays applied
    (``delay_ms_p50``/``_max``).

    While serving, the executor's telemetry (``{prefix}/telemetry``) is read as it comes
    (:class:`corridor_vla.feedback.ExecutorFeedback`): state changes and the first occurrence of
    each fault are logged, and the summary has the transitions per state
    (``executor_states``), the faults by name (``executor_faults``, counted from the first
    record seen) and the measured delay (``measured_delay_ms_p50``/``_max``).
    """
    pol: Policy = policy if isinstance(policy, Policy) else FunctionPolicy(policy)
    kk = int(k if k is not None else getattr(pol, "k", DEFAULT_K))
    if not 1 <= kk <= K_MAX:
        raise ValueError(f"k = {kk} anchors not in 1..={K_MAX}")
    trig = Trigger(mode, threshold)
    sess = int(session) if session is not None else _new_session()
    if not 0 < sess < 1 << 64:
        raise ValueError(f"session = {session!r} must be a non-zero u64")
    lat = Latency(latency_ms, latency_jitter_ms, latency_seed)
    t0 = time.monotonic()
    conn = ZenohConnection(zenoh) if zenoh is not None else Connection(prefix, connect_timeout_s)
    summ = ServeSummary(prefix=prefix, mode=mode, session=f"{sess:016x}", transport="zenoh" if zenoh is not None else "iceoryx2",
                        latency_ms=lat.ms, latency_jitter_ms=lat.jitter_ms, latency_seed=lat.seed)
    log.info("policy session %016x on %s (%s); waiting for observations%s", sess, prefix, mode,
             f"; answers delayed {lat.ms:g} +- {lat.jitter_ms:g} ms (seed {lat.seed})" if lat.ms or lat.jitter_ms else "")
    fb = ExecutorFeedback()
    seq = int(first_seq) - 1
    acts_ms = []
    delays_ms = []
    pending = 0
    latest_rx_ns = 0
    last_obs_t: Optional[float] = None
    last_presence_check = 0.0
    prev_sigterm = None
    try:
        prev_sigterm = signal.signal(signal.SIGTERM, _raise_interrupt)
    except ValueError:  # not the main thread
        prev_sigterm = None
    buf = Observation()
    # (seq, digest) of the observations answered lately. The executor publishes each
    # observation once: a second copy is a replay by another process, and answering it (its
    # request flag set, say) would command from a state the arm has left.
    answered: Deque[Tuple[int, int]] = deque(maxlen=ANSWERED_KEPT)
    latest_digest = 0
    try:
        while True:
            _read_feedback(conn, fb)
            now = time.monotonic()
            latest: Optional[Observation] = None
            while True:
                o = conn.receive()
                if o is None:
                    break
                summ.observations += 1
                bad = observation_problem(o)
                if bad:
                    summ.bad_observations += 1
                    log.warning("observation %d skipped: %s", o.seq, bad)
                    continue
                digest = wire.observation_digest(o)
                if (int(o.seq), digest) in answered:
                    summ.replayed_observations += 1
                    log.warning("observation %d already answered: a replay, skipped", o.seq)
                    continue
                latest_digest = digest
                # Only an episode start carries over from an older observation of a burst: a
                # request the newest observation does not repeat is not answered late (the chunk
                # computed meanwhile, or the next one due, answers it).
                pending |= int(o.flags) & ACCUMULATED_FLAGS
                if latest is not None:
                    summ.superseded_observations += 1
                latest = o
                latest_rx_ns = time.monotonic_ns()
                fb.observation(o)
            if latest is None:
                if last_obs_t is None:
                    if now - t0 > connect_timeout_s:
                        hint = (f"is `corridor bridge robot --key-prefix {zenoh.key_prefix}` reachable "
                                f"({', '.join([*zenoh.connect, *zenoh.listen]) or zenoh.config_file}), next to a running executor?"
                                if zenoh is not None else f"is corridor-executor running with --prefix {prefix}?")
                        raise ExecutorNotFoundError(f"no observation on {conn.obs_name} within {connect_timeout_s:g} s: {hint}")
                else:
                    if now - last_obs_t > idle_timeout_s:
                        summ.stop_reason = f"no observation for {idle_timeout_s:g} s"
                        break
                    if now - last_presence_check > 0.2:
                        last_presence_check = now
                        if not conn.executor_present():
                            summ.stop_reason = "the executor left (no observation publisher)"
                            break
                if duration_s is not None and now - t0 > duration_s:
                    summ.stop_reason = f"duration {duration_s:g} s"
                    break
                # Block on the executor's observation wake-up (corridor_sdk.wake) when it can be had,
                # 50 ms at most (the checks above run that often); without it, sleep poll_s.
                waiter = getattr(conn, "waiter", False)
                if waiter is False:
                    conn.waiter = waiter = None
                    if zenoh is None and getattr(conn, "node", None) is not None:
                        try:
                            from corridor_sdk.wake import ObservationWaiter
                            conn.waiter = waiter = ObservationWaiter(prefix, node=conn.node)
                        except (ImportError, RuntimeError) as e:  # not installed, or no wake-up service
                            log.info("polling for observations every %g s (no wake-up: %s)", poll_s, e)
                if waiter is None:
                    time.sleep(poll_s)
                else:
                    waiter.wait(0.05)
                continue
            last_obs_t = now
            flags = pending | int(latest.flags)
            reason = trig.decide(int(latest.seq), flags)
            if reason is None:
                continue
            pending = 0
            if flags & OBS_FLAG_EPISODE_START:
                summ.episodes_started += 1
                pol.reset()
                trig.reset()
            ctypes.memmove(ctypes.addressof(buf), ctypes.addressof(latest), ctypes.sizeof(buf))
            view = ObservationView(buf)
            if frames is not None:
                try:
                    view.frame = frames.frame_for(buf, frame_timeout_s, own_only=mode == "lockstep")
                except NoFrameError as e:
                    summ.frames_missing += 1
                    log.warning("observation %d not answered: %s", latest.seq, e)
                    continue
            a0 = time.perf_counter()
            result = pol.act(view)
            acts_ms.append((time.perf_counter() - a0) * 1e3)
            try:
                pc = prepare_chunk(result, kk, epsilon, limits)
            except ValueError as e:
                if not skip_invalid:
                    raise
                summ.invalid_chunks += 1
                log.warning("chunk for observation %d not sent: %s", latest.seq, e)
                continue
            delay_ns = lat.draw_ns()
            delays_ms.append(delay_ns / 1e6)
            send_ns: Optional[int] = None
            if int(latest.flags) & OBS_FLAG_SIM_CLOCK:
                send_ns = int(latest.time_ns) + delay_ns  # the executor holds it until its clock is there
            else:
                wait_ns = latest_rx_ns + delay_ns - time.monotonic_ns()
                if wait_ns > 0:
                    time.sleep(wait_ns / 1e9)
            # The records that came while act() ran (or the delay was slept) are read before the
            # chunk goes out: a gap among them (the queue holds 4) cannot hide this chunk's first one.
            _read_feedback(conn, fb)
            reached = conn.send(lambda c: write_chunk(c, pc, seq=seq + 1, session=sess, obs_seq=int(latest.seq),
                                                      obs_time_ns=int(latest.time_ns), obs_digest=latest_digest,
                                                      step_period_ns=step_period_ns, send_time_ns=send_ns))
            seq += 1
            fb.sent(seq, int(latest.time_ns))
            answered.append((int(latest.seq), latest_digest))
            trig.sent(int(latest.seq), pc.t)
            if summ.first_seq is None:
                summ.first_seq = seq
                log.info("first chunk: T = %d, K = %d; anchors %s", pc.t, pc.k,
                         "from the policy" if not pc.anchors_derived else
                         f"derived by select_anchors (RDP epsilon = {epsilon * 1e3:g} mm + DP) on the planned delta p"
                         f"{' = the commanded delta pos' if pc.planned_derived else ''}: the corridor means 'follow your own plan'")
            summ.last_seq = seq
            summ.chunks_sent += 1
            summ.reasons[reason] = summ.reasons.get(reason, 0) + 1
            if not reached:
                summ.chunks_unheard += 1
            summ.planned_from_dpos += pc.planned_derived
            summ.anchors_derived += pc.anchors_derived
            summ.anchors_from_policy += not pc.anchors_derived
            log.debug("chunk %d for observation %d (%s), reached %s", seq, latest.seq, reason, reached)
            if max_chunks is not None and summ.chunks_sent >= max_chunks:
                summ.stop_reason = f"{max_chunks} chunks sent"
                break
    except KeyboardInterrupt:
        summ.stop_reason = "interrupted"
    finally:
        if prev_sigterm is not None:
            signal.signal(signal.SIGTERM, prev_sigterm)
        try:
            _read_feedback(conn, fb)  # what came after the last observation (the final records)
        finally:
            summ.refused = conn.refused()
            conn.close()
        summ.duration_s = round(time.monotonic() - t0, 3)
        if acts_ms:
            summ.act_ms_p50 = round(float(np.median(acts_ms)), 4)
            summ.act_ms_max = round(float(np.max(acts_ms)), 4)
        if delays_ms:
            summ.delay_ms_p50 = round(float(np.median(delays_ms)), 3)
            summ.delay_ms_max = round(float(np.max(delays_ms)), 3)
        summ.telemetry_records = fb.records
        summ.executor_states = fb.transitions()
        summ.executor_faults = fb.faults()
        summ.measured_delay_ms_p50, summ.measured_delay_ms_max = fb.delay_ms()
        summ.measured_chunks = len(fb.delays_ns)
        summ.delay_steps_max, summ.delay_steps_last = fb.delay_steps_max, fb.delay_steps_last
        summ.anchors = _anchor_note(summ, kk, epsilon)
    faults = summ.executor_faults
    log.log(logging.WARNING if faults else logging.INFO, "served %d chunks (%d observations) in %.1f s; anchors %s; stop: %s%s",
            summ.chunks_sent, summ.observations, summ.duration_s, summ.anchors, summ.stop_reason,
            f"; the executor refused chunks or faulted {sum(faults.values())} times: {fault_note(faults)}" if faults else "")
    return summ


def _read_feedback(conn: Any, fb: ExecutorFeedback) -> None:
    """Hand every pending telemetry record to ``fb`` (non-blocking)."""
    while True:
        t = conn.receive_telemetry()
        if t is None:
            return
        fb.record(t)


def _raise_interrupt(signum, frame):  # SIGTERM ends serve() like Ctrl-C
    raise KeyboardInterrupt


# ---------------------------------------------------------------------------------------------
# Built-in examples
class LinePolicy(Policy):
    """Move the end effector in a straight line toward ``obs.goal`` (reach), at most
    ``speed`` m/s, accelerating over the first ``ramp_steps`` when the arm is at rest; no
    rotation; gripper open. The plan and the anchors are left to the SDK."""

    def __init__(self, t: int = 20, speed: float = 0.15, gain: float = 0.3, ramp_steps: int = 4):
        self.t, self.speed, self.gain, self.ramp = t, speed, gain, ramp_steps

    def act(self, obs: ObservationView):
        vmax = self.speed * STEP_PERIOD_NS * 1e-9  # m per step
        resting = bool(np.all(np.abs(obs.qd) < 1e-3))
        p = np.array(obs.ee_cmd_pos, dtype=np.float64)
        out = np.zeros((self.t, ACTION_COLS))
        out[:, GRIPPER] = -1.0
        for i in range(self.t):
            d = (np.asarray(obs.goal) - p) * self.gain
            lim = vmax * min(1.0, (i + 1) / self.ramp) if resting else vmax
            n = float(np.linalg.norm(d))
            if n > lim:
                d *= lim / n
            out[i, DPOS] = d
            p = p + d
        return out


class HoldPolicy(Policy):
    """Stand still (T = 10 zero steps, gripper open)."""

    def act(self, obs: ObservationView):
        a = np.zeros((10, ACTION_COLS))
        a[:, GRIPPER] = -1.0
        return a


EXAMPLES: Dict[str, Callable[[], Policy]] = {"line": LinePolicy, "hold": HoldPolicy}


def add_serve_arguments(ap: argparse.ArgumentParser) -> None:
    """The options of :func:`serve` on a command line (``python -m corridor_vla.sdk`` and
    ``python -m corridor_vla.serve``); :func:`serve_cli` reads them back."""
    ap.add_argument("--prefix", default="corridor", help="iceoryx2 service prefix (the executor's --prefix)")
    ap.add_argument("--mode", choices=["lockstep", "async"], default="lockstep", help="lockstep for --clock sim, async for --clock wall")
    ap.add_argument("--threshold", type=float, default=0.5, help="async: new chunk when at most threshold x T steps remain")
    ap.add_argument("--connect-timeout-s", type=float, default=10.0, help="give up when no observation came this long after the start")
    ap.add_argument("--idle-timeout-s", type=float, default=10.0, help="stop when no observation came this long")
    ap.add_argument("--seconds", type=float, default=None, help="stop after this long")
    ap.add_argument("--summary-json", help="write the serve summary here")
    lat = ap.add_argument_group("latency (an evaluation condition: each answer delayed, as by a slower model)")
    lat.add_argument("--latency-ms", type=float, default=0.0, metavar="MS", help="delay of each chunk sent (ms; default 0)")
    lat.add_argument("--latency-jitter-ms", type=float, default=0.0, metavar="MS",
                     help="plus a uniform jitter in +-MS per chunk (clamped at a delay of 0)")
    lat.add_argument("--latency-seed", type=int, default=0, help="seed of the jitter's draws (the same seed, the same delays)")
    z = ap.add_argument_group("Zenoh (a policy on another machine: talk to `corridor bridge robot` directly, no iceoryx2 here)")
    z.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT", help="e.g. tcp/ROBOT_HOST:7447 (repeatable)")
    z.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT", help="e.g. tcp/0.0.0.0:7447 (repeatable)")
    z.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 configuration (TLS, access control); endpoints above override its own")
    z.add_argument("--key-prefix", default="corridor", help="the robot bridge's --key-prefix")
    ap.add_argument("-v", "--verbose", action="store_true")


def setup_logging(verbose: bool) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def serve_cli(policy: Policy, a: argparse.Namespace, prog: str, **kw: Any) -> int:
    """Serve ``policy`` with the options of :func:`add_serve_arguments` (``kw``: more
    :func:`serve` arguments) and print the summary as one JSON line. Exit code: 0; 3 no
    executor; 2 another error (one line on stderr); 130 interrupted."""
    link = None
    if a.zenoh_connect or a.zenoh_listen or a.zenoh_config:
        link = ZenohLink(connect=a.zenoh_connect, listen=a.zenoh_listen, config_file=a.zenoh_config, key_prefix=a.key_prefix)
    try:
        s = serve(policy, prefix=a.prefix, mode=a.mode, threshold=a.threshold, connect_timeout_s=a.connect_timeout_s,
                  idle_timeout_s=a.idle_timeout_s, duration_s=a.seconds, zenoh=link, latency_ms=a.latency_ms,
                  latency_jitter_ms=a.latency_jitter_ms, latency_seed=a.latency_seed, **kw)
    except (SdkError, ValueError, ImportError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 3 if isinstance(e, ExecutorNotFoundError) else 2
    d = s.to_dict()
    print(json.dumps(d), flush=True)
    if a.summary_json:
        with open(a.summary_json, "w") as f:
            json.dump(d, f, indent=2)
    return 130 if s.stop_reason == "interrupted" else 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m corridor_vla.sdk", description="Serve a built-in example policy to corridor-executor.",
                                 epilog="e.g. corridor-executor --clock sim --task reach --episodes 3 --prefix demo & "
                                        "python -m corridor_vla.sdk --example line --prefix demo")
    ap.add_argument("--example", choices=sorted(EXAMPLES), default="line", help="line: straight toward obs.goal (reach); hold: stand still")
    add_serve_arguments(ap)
    a = ap.parse_args(argv)
    setup_logging(a.verbose)
    return serve_cli(EXAMPLES[a.example](), a, "corridor_vla.sdk")


if __name__ == "__main__":
    raise SystemExit(main())

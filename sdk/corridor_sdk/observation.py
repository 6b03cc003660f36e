"""What the policy sees: an observation as numpy views, and the check that it is usable."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Optional

import numpy as np

from . import wire
from .wire import OBS_FLAG_EPISODE_START, OBS_FLAG_REQUEST_CHUNK, Observation

if TYPE_CHECKING:
    from .camera import FrameView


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

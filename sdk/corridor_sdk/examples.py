"""Built-in example policies (``python -m corridor_sdk --example line``)."""

from __future__ import annotations

from typing import Callable, Dict

import numpy as np

from .chunks import ACTION_COLS, STEP_PERIOD_NS
from .observation import ObservationView
from .policy import Policy
from .wire import DPOS, GRIPPER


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

"""The LeRobot features of a CorridorVLA-RT dataset, defined once for the converter and the policy worker.

A LeRobot policy sees ``observation.state`` and ``observation.environment_state``; both are built
from fields of the executor's ``corridor::Observation`` (the names below are its field names, the
ones ``corridor_sdk.ObservationView`` exposes), so a policy trained on the converted dataset
gets at run time exactly what it was trained on:

- ``observation.state`` (11): joint positions ``q`` (7), the gripper command in force
  ``gripper`` (1, -1 open .. +1 closed), the measured EE position ``ee_pos`` (3);
- ``observation.environment_state`` (6): the cube position ``object`` (3) and the task's
  ``goal`` (3). ACT needs an environment state or an image among its inputs.

Those are the fields the project's own model reads (``corridor_vla.data.STATE_FIELDS``), read
from the same parquet columns. The recording's other columns (the LIBERO-style EE state, joint
velocities, the cube orientation, the realized and planned displacements, the executed chunk
row, the seed, ...) go under ``corridor.*`` names: LeRobot types every ``observation.*`` key as a
policy input and every ``action*`` key as an output (``dataset_to_policy_features``), so extra
columns under those prefixes would change what a policy trained with ``lerobot-train`` expects.
"""

from __future__ import annotations

from typing import Dict, List, Sequence, Tuple

#: (Observation field, width) in ``observation.state`` order.
STATE_PARTS: Tuple[Tuple[str, int], ...] = (("q", 7), ("gripper", 1), ("ee_pos", 3))
#: (Observation field, width) in ``observation.environment_state`` order.
ENV_PARTS: Tuple[Tuple[str, int], ...] = (("object", 3), ("goal", 3))

#: The action columns (the recorder's ``action``: the executed chunk row).
ACTION_NAMES: List[str] = ["dx", "dy", "dz", "rx", "ry", "rz", "gripper"]

FPS = 20  # one chunk step is 50 ms


def _names(parts: Sequence[Tuple[str, int]]) -> List[str]:
    out: List[str] = []
    for field, n in parts:
        out += [field] if n == 1 else [f"{field}.{'xyz'[i]}" if n == 3 else f"{field}.{i}" for i in range(n)]
    return out


STATE_NAMES = _names(STATE_PARTS)
ENV_NAMES = _names(ENV_PARTS)


def vector(parts: Sequence[Tuple[str, int]], fields: Dict[str, object]):
    """Concatenate the named fields (arrays or scalars; each of its declared width) in order."""
    import numpy as np

    out = []
    for name, n in parts:
        if name not in fields:
            raise ValueError(f"observation field {name!r} missing (need {', '.join(p for p, _ in parts)})")
        v = np.asarray(fields[name], dtype=np.float32).reshape(-1)
        if v.shape != (n,):
            raise ValueError(f"observation field {name!r} has {v.size} values, expected {n}")
        out.append(v)
    return np.concatenate(out)

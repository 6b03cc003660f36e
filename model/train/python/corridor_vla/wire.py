"""The wire contract of the Rust crate (``corridor::msg``) for Python: :mod:`corridor_sdk.wire`.

The capacities, the extended-action columns, the executor states, the fault classes, the task
ids, the state fields and the messages' ctypes mirrors are the SDK's (``corridor_sdk.wire``,
built from its ``contract.json``, which the Rust crate writes and ``make test`` keeps fresh;
``model/train/tests/test_wire.py`` also holds it to this package's extension). Re-exported here,
with what needs the compiled extension: :func:`corridor_section`, the bundle's ``[corridor]``
table checked and written by the Rust type.
"""

from __future__ import annotations

from typing import Optional

from corridor_sdk.wire import *  # noqa: F401,F403

from . import _corridor


def corridor_section(selection: str, rdp_epsilon: Optional[float], space: str, sigma: float, k: int) -> str:
    """The ``[corridor]`` table of a bundle manifest (header included), checked and written by
    the Rust type the policy process and the executor read it into; ValueError when invalid."""
    return "[corridor]\n" + _corridor.corridor_section(selection, rdp_epsilon, space, float(sigma), int(k))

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
derives them from the plan by the corridor's own selection (:mod:`corridor_sdk.anchors`, RDP
epsilon = 1 mm + DP minimax, K = 3), so the executor's corridor check means "follow your own
plan" -- the log and the summary say so.

Example (reach: move toward the goal, at most 5 mm per step)::

    import numpy as np
    from corridor_sdk import Policy, serve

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
try the built-in one: ``python -m corridor_sdk --example line --prefix corridor``.

The modules, one concern each: :mod:`~corridor_sdk.wire` (the Rust contract, from the shipped
``contract.json``), :mod:`~corridor_sdk.observation` (what the policy sees),
:mod:`~corridor_sdk.chunks` (what it returns, checked; :func:`freeze`),
:mod:`~corridor_sdk.anchors` (the corridor's anchor selection in numpy),
:mod:`~corridor_sdk.policy`, :mod:`~corridor_sdk.loop` (:func:`serve`),
:mod:`~corridor_sdk.iox` (the iceoryx2 transport), :mod:`~corridor_sdk.zenoh_link` (Zenoh, for a
policy on another machine: ``pip install corridor-sdk[zenoh]``), :mod:`~corridor_sdk.camera`
(a vision policy's frames), :mod:`~corridor_sdk.feedback` (the executor's telemetry read back),
:mod:`~corridor_sdk.cli` and :mod:`~corridor_sdk.examples`.

Of the observations that queued while ``act`` computed only the newest is answered, and only if
it asks (an episode start on any of them carries over). ``serve(..., latency_ms=...)`` delays
each answer as a slower model would (:class:`Latency`: an evaluation condition, seeded). While
serving, the executor's telemetry (``{prefix}/telemetry``) is read back: state changes and
faults are logged, and the summary counts the transitions, the faults by name and the measured
delay. ``serve(policy, frames=ImageSubscriber(...))`` hands each observation's camera frame to
``act`` as ``obs.frame``.

Needs numpy and the official iceoryx2 Python bindings (0.10, the version of the executor's
iceoryx2 crate); no Rust, no PyTorch. The executor owns the services: :func:`serve` opens them
(waiting up to ``connect_timeout_s`` for the executor to create them) and never creates them.
"""

from __future__ import annotations

from .anchors import select_anchors
from .camera import FrameError, FrameSpec, FrameView, ImageSubscriber, check_frame, frame_problem
from .chunks import (
    ACTION_COLS,
    D_SENT,
    DEFAULT_EPSILON,
    DEFAULT_K,
    STEP_PERIOD_NS,
    Chunk,
    ChunkLimits,
    PreparedChunk,
    catch_up_weights,
    freeze,
    prepare_chunk,
    write_chunk,
)
from .cli import add_serve_arguments, main, serve_cli, setup_logging
from .errors import CameraNotFoundError, ChunkPublisherTakenError, ContractError, ExecutorNotFoundError, NoFrameError, SdkError
from .examples import EXAMPLES, HoldPolicy, LinePolicy
from .iox import Connection, check_contract
from .loop import ACCUMULATED_FLAGS, ANSWERED_KEPT, Latency, ServeSummary, Trigger, serve
from .observation import ObservationView, observation_problem
from .policy import FunctionPolicy, Policy
from .wire import OBS_FLAG_SIM_CLOCK, ActionChunk, ImageFrame, Observation, Telemetry
from .zenoh_link import ZenohConnection, ZenohLink

__version__ = "0.1.0"

__all__ = [
    "ACCUMULATED_FLAGS", "ACTION_COLS", "ActionChunk", "ImageFrame", "Observation", "Telemetry", "ANSWERED_KEPT", "CameraNotFoundError", "Chunk", "ChunkLimits", "ChunkPublisherTakenError",
    "Connection", "ContractError", "DEFAULT_EPSILON", "DEFAULT_K", "D_SENT", "EXAMPLES", "ExecutorNotFoundError", "FrameError",
    "FrameSpec", "FrameView", "FunctionPolicy", "HoldPolicy", "ImageSubscriber", "Latency", "LinePolicy", "NoFrameError",
    "OBS_FLAG_SIM_CLOCK", "ObservationView", "Policy", "PreparedChunk", "STEP_PERIOD_NS", "SdkError", "ServeSummary", "Trigger",
    "ZenohConnection", "ZenohLink", "add_serve_arguments", "catch_up_weights", "check_contract", "check_frame", "frame_problem",
    "freeze", "main", "observation_problem", "prepare_chunk", "select_anchors", "serve", "serve_cli", "setup_logging",
    "write_chunk",
]

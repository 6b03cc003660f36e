"""Serve a LeRobot policy checkpoint (ACT, diffusion, ... trained by ``lerobot-train`` on a dataset of
:mod:`corridor_lerobot.export`) to ``corridor-executor`` through the project's Python SDK.

    .venv-lerobot/bin/python -m corridor_lerobot.serve --checkpoint OUT/checkpoints/last/pretrained_model \\
        --prefix P [--mode lockstep|async] [--steps N] [--threads 1]

Per chunk: the executor's observation becomes the LeRobot features (:mod:`corridor_lerobot.features`:
``observation.state`` = q, gripper, ee_pos; ``observation.environment_state`` = object, goal;
``task`` = the task's name, which state-only ACT and diffusion do not read), goes through the checkpoint's own pre-processor (LeRobot's
normalization and batching), ``policy.predict_action_chunk``, and its post-processor
(de-normalization), step by step as ``lerobot.async_inference.policy_server`` does. The first
``--steps`` rows (default: the policy's ``n_action_steps``) are the T x 7 chunk
``[dpos 3, drot 3, gripper]``; the SDK derives the planned delta p and the anchors (the corridor
then means "follow your own plan"). A row beyond the executor's per-step bounds is scaled back
to them (counted: ``rows_limited``) and the gripper clamped to [-1, 1] (``gripper_clamped``).

The SDK is ``corridor_sdk`` (``pip install ./sdk``, pure Python: no compiled extension, so it
runs in this Python 3.12 venv).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from .features import ENV_PARTS, STATE_PARTS, vector

log = logging.getLogger("corridor_lerobot.serve")

def sdk():
    """``corridor_sdk``, imported on first use (the CLI's errors need no iceoryx2)."""
    import corridor_sdk

    return corridor_sdk


def load_policy(path: Path, device: str = "cpu"):
    """(policy, preprocessor, postprocessor, config) of a ``pretrained_model`` folder."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    path = Path(path)
    if not (path / "config.json").exists():
        raise FileNotFoundError(f"{path}: no config.json (pass a checkpoint's pretrained_model folder, e.g. "
                                "OUT/checkpoints/last/pretrained_model)")
    cfg = PreTrainedConfig.from_pretrained(str(path))
    cfg.device = device
    policy = get_policy_class(cfg.type).from_pretrained(str(path), config=cfg)
    policy.to(device)
    policy.eval()
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(path),
                                         preprocessor_overrides={"device_processor": {"device": device}})
    return policy, pre, post, cfg


def observation_features(obs) -> dict:
    """The LeRobot features of an SDK ``ObservationView`` (numpy float32)."""
    fields = {"q": obs.q[:7], "gripper": obs.gripper, "ee_pos": obs.ee_pos, "object": obs.object, "goal": obs.goal}
    return {"observation.state": vector(STATE_PARTS, fields), "observation.environment_state": vector(ENV_PARTS, fields)}


class LeRobotPolicy:
    """An SDK policy around a LeRobot checkpoint (built lazily so that the class is defined
    without importing the SDK; see :func:`make`)."""


def make(path: Path, steps: Optional[int] = None, device: str = "cpu"):
    """The SDK ``Policy`` for checkpoint ``path``."""
    import torch

    S = sdk()
    from corridor_sdk.wire import DPOS, DROT, GRIPPER, GRIPPER_RANGE  # the columns, from the contract

    policy, pre, post, cfg = load_policy(path, device)
    n_out = int(getattr(cfg, "n_action_steps", None) or getattr(cfg, "chunk_size", None) or getattr(cfg, "horizon"))
    t = int(steps or n_out)
    limits = S.ChunkLimits()

    class Policy(S.Policy, LeRobotPolicy):
        def __init__(self):
            self.policy, self.pre, self.post, self.cfg, self.t = policy, pre, post, cfg, t
            self.chunks = 0
            self.rows = 0
            self.rows_limited = 0  # dpos or drot scaled back to the executor's per-step bound
            self.gripper_clamped = 0  # gripper outside [-1, 1] (by a hair, mostly) clamped
            self.infer_ms = []

        def reset(self):
            self.policy.reset()

        @torch.no_grad()
        def act(self, obs):
            t0 = time.perf_counter()
            f = observation_features(obs)
            batch = {k: torch.from_numpy(v) for k, v in f.items()}
            batch["task"] = obs.task  # the task's name; ACT and diffusion (state-only) do not read it
            batch = self.pre(batch)
            chunk = self.policy.predict_action_chunk(batch)  # (1, T', 7), normalized
            if chunk.ndim == 2:
                chunk = chunk.unsqueeze(0)
            rows = [self.post(chunk[:, i, :]) for i in range(min(self.t, chunk.shape[1]))]
            a = torch.stack(rows, dim=1)[0].to("cpu", torch.float64).numpy()
            a = np.asarray(a, dtype=np.float64).copy()
            n = np.linalg.norm(a[:, DPOS], axis=1)
            over = n > limits.max_step_translation * 0.999
            a[over, DPOS] *= (limits.max_step_translation * 0.999 / n[over])[:, None]
            r = np.linalg.norm(a[:, DROT], axis=1)
            rover = r > limits.max_step_rotation * 0.999
            a[rover, DROT] *= (limits.max_step_rotation * 0.999 / r[rover])[:, None]
            g = np.clip(a[:, GRIPPER], *GRIPPER_RANGE)
            self.rows_limited += int(np.count_nonzero(over | rover))
            self.gripper_clamped += int(np.count_nonzero(g != a[:, GRIPPER]))
            self.rows += len(a)
            a[:, GRIPPER] = g
            self.chunks += 1
            self.infer_ms.append((time.perf_counter() - t0) * 1e3)
            return a

    return Policy()


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m corridor_lerobot.serve", description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", type=Path, required=True, help="a pretrained_model folder written by lerobot-train")
    ap.add_argument("--steps", type=int, help="rows of each predicted chunk sent (default: the policy's n_action_steps)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    S = sdk()
    S.add_serve_arguments(ap)
    a = ap.parse_args(argv)
    S.setup_logging(a.verbose)
    import torch

    torch.set_num_threads(a.threads)
    try:
        pol = make(a.checkpoint, a.steps)
    except (FileNotFoundError, ValueError, KeyError) as e:
        print(f"corridor_lerobot.serve: error: {e}", file=sys.stderr)
        return 2
    log.info("LeRobot %s policy from %s: chunks of T = %d", pol.cfg.type, a.checkpoint, pol.t)
    rc = S.serve_cli(pol, a, "corridor_lerobot.serve")
    print(json.dumps({"lerobot_policy": pol.cfg.type, "chunks": pol.chunks, "rows": pol.rows, "rows_limited": pol.rows_limited,
                      "gripper_clamped": pol.gripper_clamped,
                      "infer_ms_p50": round(float(np.median(pol.infer_ms)), 3) if pol.infer_ms else None}), flush=True)
    return rc


if __name__ == "__main__":
    raise SystemExit(main())

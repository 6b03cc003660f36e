"""Serve a trained CorridorVLA checkpoint from PyTorch to ``corridor-executor`` (no ONNX export).

    python -m corridor_vla.serve --checkpoint runs/train/checkpoint.pt [--seed S] [--prefix P] \\
        [--mode lockstep|async] [--threads N] [--manifest-out DIR]

The project's own policy through the Python SDK (``corridor_sdk``): each chunk is the flow
sampler of ``CorridorVLA.sample_normalized`` on the checkpoint's weights, and it is the chunk
``corridor-policy --mode onnx --bundle B --seed S`` sends for the bundle ``corridor_vla.export``
makes of the same checkpoint, given the same observations (to float rounding; the tests hold
it to 1e-4):

* the state is the manifest's fields (``q``, ``gripper``, ``ee_pos``, ``object``, ``goal``) of
  the observation as f32, normalized with the checkpoint's statistics in f32;
* the noise z_1 is the Rust sampler's ChaCha8 + Box-Muller stream (``corridor_vla.noise``):
  seeded from ``--seed``, and reseeded at each episode start from the seed and that first
  observation's task, object and goal (``episode_noise_seed``), as ``corridor-policy`` does;
* N Euler steps (the checkpoint's ``export.flow_steps``) from s = 1 to 0; actions are
  de-normalized, the gripper clamped to [-1, 1]; the planned delta p is the chunk's dp columns;
  the K anchors come from the anchor head (x dp_scale);
* a chunk that fails the executor's bounds is counted and not sent (``invalid_chunks`` in the
  summary), as ``corridor-policy`` counts it;
* ``--chunking`` (default ``drop``) as ``corridor-policy``'s: with a plan and a delay reported in
  the observation, the sampler is guided with the same weights (``_corridor.rtc_mask``) and the
  frozen rows are copied exactly; ``aggregate`` averages the overlap with the plan.

A vision checkpoint (trained with an ``[image]`` table) is served with the camera's frames: the
observation's own frame from ``{prefix}/image`` in lockstep (``corridor-camera serve``, next to
``corridor-executor --publish-scene``), the newest within the checkpoint's ``max_age_ms``
otherwise (``sdk.ImageSubscriber``); its state is the checkpoint's ``[data] state_fields``.

``--manifest-out DIR`` writes ``DIR/manifest.toml`` (the bundle manifest without the graphs), so
that ``corridor-executor --bundle DIR`` enforces the corridor this checkpoint was trained with,
as it does for ``corridor run --bundle``.

Exit codes: 0 served until the executor left; 2 a bad checkpoint, option or chunk (one line on
stderr); 3 no executor within ``--connect-timeout-s``; 130 interrupted.
"""

from __future__ import annotations

import argparse
import logging
import pickle
import sys
import time
import zipfile
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

import corridor_sdk as sdk

from . import _corridor, wire
from .noise import SamplerNoise
from .smooth import smooth_chunk
from .wire import DP, GRIPPER, K_MAX, PLAN_COLS, T_MAX

#: ``--chunking`` and ``--rtc-guidance`` values, as corridor-policy's.
CHUNKINGS = ("drop", "aggregate", "rtc")
GUIDANCES = ("none", "inpaint", "pull")

log = logging.getLogger("corridor_vla.serve")


class CheckpointError(ValueError):
    """The checkpoint cannot be served (missing, unreadable, or of a shape the wire cannot carry)."""


def _one_line(e: BaseException) -> str:
    # torch's state-dict errors span lines ("Error(s) in loading state_dict ...:\n\tsize
    # mismatch for ..."): keep the first two, joined, so the message stays one line.
    lines = [x.strip() for x in str(e).splitlines() if x.strip()]
    return " ".join(lines[:2]) if lines else type(e).__name__


class TorchPolicy(sdk.Policy):
    """A CorridorVLA checkpoint as an SDK policy, sampling as the Rust ONNX sampler does.

    ``seed``: the base seed of the noise (``corridor-policy --seed``); ``threads``: torch
    intra-op threads (None: leave torch's setting). Raises :class:`CheckpointError`.
    """

    def __init__(self, checkpoint: str | Path, seed: int = 0, threads: Optional[int] = None, noise_scale: Optional[float] = None,
                 smooth_sigma: Optional[float] = None, chunking: str = "drop", rtc_guidance: str = "none", rtc_beta: float = 5.0,
                 rtc_horizon: int = 0, rtc_catch_up: int = 10, aggregate_old_weight: float = 0.3):
        path = Path(checkpoint)
        if chunking not in CHUNKINGS or rtc_guidance not in GUIDANCES:
            raise CheckpointError(f"chunking {chunking!r} / rtc_guidance {rtc_guidance!r}: one of {CHUNKINGS} / {GUIDANCES}")
        if not (0 <= rtc_horizon <= T_MAX and 0 <= rtc_catch_up <= T_MAX and 0.0 <= rtc_beta <= 100.0 and 0.0 <= aggregate_old_weight <= 1.0):
            raise CheckpointError(f"rtc_horizon {rtc_horizon} and rtc_catch_up {rtc_catch_up} in 0..={T_MAX}, rtc_beta {rtc_beta} "
                                  f"in [0, 100], aggregate_old_weight {aggregate_old_weight} in [0, 1]")
        # What a chunk does about the plan that runs while it is computed: corridor-policy's
        # --chunking and its options (docs/method.md, "Latency and real-time chunking").
        self.chunking, self.rtc_horizon, self.rtc_catch_up = chunking, int(rtc_horizon), int(rtc_catch_up)
        self.rtc_guidance, self.rtc_beta = rtc_guidance, (None if rtc_guidance == "inpaint" else float(rtc_beta))
        self.aggregate_old_weight = np.float32(aggregate_old_weight)
        if not path.exists():
            raise CheckpointError(f"checkpoint {path} not found (python -m corridor_vla.train writes OUT/checkpoint.pt)")
        if not path.is_file():
            raise CheckpointError(f"checkpoint {path} is not a file (pass OUT/checkpoint.pt, not the folder)")
        import torch  # after the cheap checks: importing torch takes seconds

        from .data import FIELD_WIDTHS, N_JOINTS
        from .export import load_checkpoint
        from .train import state_fields

        if threads is not None:
            torch.set_num_threads(int(threads))
        self.torch = torch
        try:
            model, cfg, stats, step_ms, ck = load_checkpoint(path)
        except KeyError as e:
            raise CheckpointError(f"{path} is not a CorridorVLA checkpoint: no {e} entry") from None
        except (pickle.UnpicklingError, zipfile.BadZipFile, EOFError, RuntimeError, TypeError, ValueError, AttributeError) as e:
            # torch.load of a non-checkpoint (UnpicklingError, RuntimeError "failed finding
            # central directory"), weights of another shape than the config (RuntimeError
            # "size mismatch"), a config the model code does not know (TypeError).
            raise CheckpointError(f"{path} cannot be loaded as a CorridorVLA checkpoint: {_one_line(e)}") from None
        mc = model.cfg
        t, d, k = mc.t, mc.d, mc.k
        fields = state_fields(cfg)
        s_dim = sum(FIELD_WIDTHS[f] for f in fields)
        problems = []
        if mc.anchors not in ("delta", "off"):
            problems.append(f"model.anchors = {mc.anchors!r}: a chunk carries anchor increments, only 'delta' models "
                            "(and 'off' ones, whose anchors are read off their own chunk) are served")
        if not 1 <= t <= T_MAX:
            problems.append(f"T = {t} steps, the chunk carries 1..={T_MAX}")
        if d != wire.D_MIN:
            problems.append(f"D = {d} columns, the served chunk is [dpos 3, drot 3, gripper, planned dp 3] = {wire.D_MIN}")
        if not 1 <= k <= min(K_MAX, t):
            problems.append(f"K = {k} anchors, the chunk carries 1..=min(K_MAX = {K_MAX}, T = {t})")
        for name, arr, want in (("state_mean", stats.state_mean, s_dim), ("state_std", stats.state_std, s_dim),
                                ("action_mean", stats.action_mean, d), ("action_std", stats.action_std, d)):
            if arr.shape != (want,):
                problems.append(f"stats.{name} has shape {tuple(arr.shape)}, the model needs ({want},)")
        if not (np.all(np.isfinite(stats.state_std)) and np.all(stats.state_std > 0) and np.all(np.isfinite(stats.action_std))
                and np.isfinite(stats.dp_scale) and stats.dp_scale > 0):
            problems.append("the normalization statistics are not finite and positive")
        if problems:
            raise CheckpointError(f"{path}: " + "; ".join(problems))
        self.model, self.cfg, self.path = model, cfg, path
        from .export import chunk_anchor_rule

        self.chunk_anchor_rule = chunk_anchor_rule(cfg)  # None: the anchor head's anchors
        self.t, self.d, self.k = t, d, k
        self.n_tasks = mc.n_tasks
        self.flow_steps = int(cfg["export"]["flow_steps"])
        from .export import with_noise_scale

        try:
            with_noise_scale(cfg, noise_scale, smooth_sigma)
        except ValueError as e:
            raise CheckpointError(str(e)) from None
        # The sampling temperature (the manifest's flow.noise_scale): z_1 = scale x N(0, 1).
        self.noise_scale = np.float32(cfg["export"].get("noise_scale", 1.0))
        # The chunk smoothing (the manifest's flow.smooth_sigma; docs/method.md, "Chunk smoothing").
        self.smooth_sigma = float(cfg["export"].get("smooth_sigma", 0.0))
        self.step_period_ns = int(round(step_ms * 1e6))
        self.state_fields, self.n_joints = list(fields), N_JOINTS
        # A vision checkpoint: the frames it needs (sdk.FrameSpec of the frames it was trained on).
        self.frames_info = ck.get("frames")
        self.frame_spec = None
        if mc.image is not None:
            fi = self.frames_info
            self.frame_spec = sdk.FrameSpec(int(fi["cameras_hash"]), len(fi["cameras"]), int(fi["width"]), int(fi["height"]),
                                            int(round(float(cfg["image"]["max_age_ms"]) * 1e6)))
        # What the Rust sampler reads from the manifest: the f32 statistics (written there with
        # 9 significant digits, which round-trip f32) and the anchors' std, dp_scale as f32.
        self.state_mean, self.state_std = stats.state_mean.astype(np.float32), stats.state_std.astype(np.float32)
        self.action_mean, self.action_std = stats.action_mean.astype(np.float32), stats.action_std.astype(np.float32)
        self.anchor_std = np.float32(stats.dp_scale)
        self.stats = stats
        self.noise = SamplerNoise(seed)
        self.seed = self.noise.base

    def reset(self) -> None:
        self.noise.reset()

    def state(self, obs: sdk.ObservationView) -> np.ndarray:
        """The raw state vector (f32), as ``corridor::msg::write_state`` builds it: each
        manifest field of the observation cast to f32, joints by the model's count."""
        raw = obs.raw
        parts = []
        for f in self.state_fields:
            v = getattr(raw, f)
            a = np.array([v], dtype=np.float64) if isinstance(v, float) else np.ctypeslib.as_array(v)
            parts.append(a[: self.n_joints] if f in ("q", "qd") else a)
        return np.concatenate(parts).astype(np.float32)

    def act(self, obs: sdk.ObservationView) -> sdk.Chunk:
        if obs.n_joints < self.n_joints:
            raise ValueError(f"the observation has {obs.n_joints} joints, the checkpoint's state needs {self.n_joints}")
        if not 0 <= obs.task_id < self.n_tasks:
            raise ValueError(f"task id {obs.task_id} is unknown to the checkpoint ({self.n_tasks} tasks: {', '.join(wire.TASK_NAMES[: self.n_tasks])})")
        st = (self.state(obs) - self.state_mean) / self.state_std
        if not np.all(np.isfinite(st)):
            # Checked before the noise is drawn, as the Rust sampler refuses it before sampling.
            raise ValueError("the normalized state is not finite")
        torch = self.torch
        image = None
        if self.frame_spec is not None:
            f = obs.frame
            if f is None:
                raise ValueError("a vision checkpoint needs the observation's camera frame (serve it with frames=sdk.ImageSubscriber(...))")
            problem = sdk.frame_problem(f.raw, obs, self.frame_spec)
            if problem is not None:
                raise ValueError(f"the observation's frame is not usable: {problem}")
            image = torch.from_numpy(np.array(f.pixels))[None]
        z0 = (self.noise.draw(obs, self.t * self.d) * self.noise_scale).reshape(1, self.t, self.d)
        raw = obs.raw
        plan_rows = min(int(raw.plan_steps), self.t)
        plan = np.ctypeslib.as_array(raw.plan)[:plan_rows].astype(np.float32)  # (rows, PLAN_COLS) as the executor sent them
        guide, frozen = self._guidance(raw, plan, torch, z0)
        with torch.no_grad():
            z, an = self.model.sample_normalized(torch.from_numpy(st)[None], torch.tensor([obs.task_id], dtype=torch.int64),
                                                 torch.from_numpy(z0), self.flow_steps, image=image, guide=guide)
        acts = z[0].numpy() * self.action_std + self.action_mean
        # A flow sample that overshoots [-1, 1] a little means fully open/closed (as in Rust).
        acts[:, GRIPPER] = np.clip(acts[:, GRIPPER], *wire.GRIPPER_RANGE)
        acts = smooth_chunk(acts, self.smooth_sigma)
        cols = min(self.d, PLAN_COLS)
        if self.chunking == "rtc":
            # The catch-up: what the sampled rows moved beyond the plan's during the frozen steps,
            # added back after them (corridor-policy's freeze_with_catch_up), then the frozen rows
            # exactly as reported (the executor checks them bit for bit).
            motion = [*range(6), *range(DP.start, DP.stop)]
            diff = np.zeros(len(motion), np.float32)
            for i in range(frozen):
                diff += acts[i, motion] - plan[i, motion]
            acts[:frozen, :cols] = plan[:frozen, :cols]
            n = min(frozen + self.rtc_catch_up, self.t) - frozen
            if frozen and n > 0:
                w = np.asarray(_corridor.rtc_catch_up_weights(n), np.float32)
                for j in range(n):
                    acts[frozen + j, motion] += diff * w[j]
        elif self.chunking == "aggregate" and plan_rows:
            w = self.aggregate_old_weight
            acts[:plan_rows, :cols] = w * plan[:, :cols] + (np.float32(1.0) - w) * acts[:plan_rows, :cols]
            acts[:, GRIPPER] = np.clip(acts[:, GRIPPER], *wire.GRIPPER_RANGE)
        if self.chunk_anchor_rule is not None:
            from .data import chunk_anchors

            anchors = chunk_anchors(acts[:, DP], *self.chunk_anchor_rule).astype(np.float32)
        else:
            anchors = an[0].numpy() * self.anchor_std
        return sdk.Chunk(acts[:, : GRIPPER + 1], planned_dp=acts[:, DP], anchors=anchors, frozen=frozen)

    def _guidance(self, raw, plan: np.ndarray, torch, z0: np.ndarray):
        """The sampler's guidance toward the reported plan and the rows frozen, as corridor-policy
        computes them (the extension's ``rtc_mask``: the same Rust arithmetic)."""
        if self.chunking != "rtc" or plan.shape[0] == 0:
            return None, 0
        if self.rtc_guidance == "none":
            frozen, _ = _corridor.rtc_mask(int(raw.delay_steps), int(raw.plan_steps), self.t, 0)
            return None, frozen
        frozen, w = _corridor.rtc_mask(int(raw.delay_steps), int(raw.plan_steps), self.t, self.rtc_horizon)
        w = np.asarray(w, np.float32)
        if not w.any():
            return None, frozen
        cols = min(self.d, PLAN_COLS)
        y = np.zeros((self.t, self.d), np.float32)
        y[: plan.shape[0], :cols] = (plan[:, :cols] - self.action_mean[:cols]) / self.action_std[:cols]
        wz = np.zeros((self.t, self.d), np.float32)
        wz[:, :cols] = w[:, None]
        return (torch.from_numpy(y)[None], torch.from_numpy(wz)[None], self.rtc_beta), frozen

    def manifest(self) -> str:
        """The bundle manifest of this checkpoint (what ``corridor_vla.export`` writes)."""
        from .export import manifest_text

        return manifest_text(self.cfg, self.stats, self.step_period_ns / 1e6, self.frames_info)


def _u64(text: str) -> int:
    try:
        v = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 0 <= v < 1 << 64:
        raise argparse.ArgumentTypeError(f"{v} is not a u64 (0..=2^64-1)")
    return v


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m corridor_vla.serve", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Serve a CorridorVLA PyTorch checkpoint to corridor-executor through the Python SDK (iceoryx2, or Zenoh), "
                    "sampling exactly as corridor-policy does for the checkpoint's exported bundle: same normalization, same "
                    "noise (ChaCha8 from --seed, reseeded per episode from its first observation), same gripper clamp, "
                    "anchors from the anchor head. No ONNX export needed.",
        epilog="example (lockstep simulated time):\n"
               "  corridor-executor --clock sim --task reach --episodes 3 --prefix demo &\n"
               "  python -m corridor_vla.serve --checkpoint runs/train/checkpoint.pt --prefix demo --seed 0\n"
               "the same chunks from Rust: python -m corridor_vla.export --checkpoint ... --out B, then\n"
               "  corridor-policy --mode onnx --bundle B --seed 0 --lockstep --prefix demo\n"
               "exit codes: 0 served until the executor left; 2 bad checkpoint/option/chunk; 3 no executor; 130 interrupted")
    ap.add_argument("--checkpoint", required=True, help="OUT/checkpoint.pt written by python -m corridor_vla.train")
    ap.add_argument("--seed", type=_u64, default=0, help="base seed of the sampler's noise, as corridor-policy --seed (default 0)")
    ap.add_argument("--noise-scale", type=float, default=None, help="sampling temperature in [0, 1] (default: the checkpoint's "
                    "export.noise_scale, as corridor_vla.export writes it to the manifest)")
    ap.add_argument("--smooth-sigma", type=float, default=None, help="chunk smoothing in chunk steps, [0, 10] (default: the "
                    "checkpoint's export.smooth_sigma, as corridor_vla.export writes it to the manifest)")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1: the executor shares the machine)")
    ap.add_argument("--chunking", choices=CHUNKINGS, default="drop", help="what a chunk does about the plan that runs while it is "
                    "computed, as corridor-policy --chunking (default drop; rtc: real-time chunking)")
    ap.add_argument("--rtc-guidance", choices=GUIDANCES, default="none", help="--chunking rtc: how the sampler is "
                    "steered toward the plan, as corridor-policy --rtc-guidance (default none)")
    ap.add_argument("--rtc-beta", type=float, default=5.0, help="--rtc-guidance pull: the guidance clip (default 5)")
    ap.add_argument("--rtc-horizon", type=int, default=0, help="--chunking rtc: steps past the frozen ones guided too (default 0)")
    ap.add_argument("--rtc-catch-up", type=int, default=10, help="--chunking rtc: steps over which the chunk rejoins the path "
                    "its policy planned after the frozen ones (default 10)")
    ap.add_argument("--aggregate-old-weight", type=float, default=0.3, help="--chunking aggregate: weight of the old plan (default 0.3)")
    ap.add_argument("--manifest-out", metavar="DIR", help="also write DIR/manifest.toml, for corridor-executor --bundle DIR "
                                                           "(enforce the corridor this checkpoint was trained with)")
    sdk.add_serve_arguments(ap)
    a = ap.parse_args(argv)
    sdk.setup_logging(a.verbose)
    prog = "corridor_vla.serve"
    if a.threads < 1:
        print(f"{prog}: error: --threads {a.threads}: at least 1", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    try:
        pol = TorchPolicy(a.checkpoint, seed=a.seed, threads=a.threads, noise_scale=a.noise_scale, smooth_sigma=a.smooth_sigma,
                          chunking=a.chunking, rtc_guidance=a.rtc_guidance, rtc_beta=a.rtc_beta, rtc_horizon=a.rtc_horizon,
                          rtc_catch_up=a.rtc_catch_up, aggregate_old_weight=a.aggregate_old_weight)
    except CheckpointError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except ImportError as e:
        print(f"{prog}: error: PyTorch is needed to serve a checkpoint ({e}; bash scripts/setup.sh train)", file=sys.stderr)
        return 2
    if a.manifest_out:
        out = Path(a.manifest_out)
        try:
            out.mkdir(parents=True, exist_ok=True)
            (out / "manifest.toml").write_text(pol.manifest())
        except OSError as e:
            print(f"{prog}: error: cannot write {out / 'manifest.toml'}: {e}", file=sys.stderr)
            return 2
        log.info("wrote %s (for corridor-executor --bundle %s)", out / "manifest.toml", out)
    log.info("checkpoint %s: T = %d, D = %d, K = %d, %d flow steps, step %.0f ms, %d parameters; noise seed %d; loaded in %.1f s",
             pol.path, pol.t, pol.d, pol.k, pol.flow_steps, pol.step_period_ns / 1e6, sum(p.numel() for p in pol.model.parameters()),
             pol.seed, time.monotonic() - t0)
    kw = {}
    if pol.frame_spec is not None:
        if a.zenoh_connect or a.zenoh_listen or a.zenoh_config:
            print(f"{prog}: error: a vision checkpoint needs the camera's frames, which do not cross the Zenoh bridge; serve it on "
                  "the robot host", file=sys.stderr)
            return 2
        try:
            kw["frames"] = sdk.ImageSubscriber(a.prefix, pol.frame_spec, connect_timeout_s=a.connect_timeout_s)
        except sdk.SdkError as e:
            print(f"{prog}: error: {e}", file=sys.stderr)
            return 3 if isinstance(e, sdk.CameraNotFoundError) else 2
        log.info("vision checkpoint: frames of %s from %s/image", ", ".join(pol.frames_info["cameras"]), a.prefix)
    # skip_invalid: a sampled chunk over the executor's bounds is counted and not sent, as
    # corridor-policy does, instead of ending the run.
    return sdk.serve_cli(pol, a, prog, step_period_ns=pol.step_period_ns, skip_invalid=True, **kw)


if __name__ == "__main__":
    raise SystemExit(main())

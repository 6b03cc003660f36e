"""Export a trained CorridorVLA checkpoint as a policy bundle and verify it.

    python -m corridor_vla.export --checkpoint OUT/checkpoint.pt --out model/bundles/default \\
        [--policy-bin target/release/corridor-policy] [--weights raw|ema] [--no-verify]
    python -m corridor_vla.export --checkpoint A/checkpoint.pt B/checkpoint.pt --out BUNDLE   # an ensemble

Writes ``encoder.onnx`` (``state`` f32 [1, S], ``task`` i64 [1] -> ``context`` f32 [1, L, d],
``anchors`` f32 [1, K, 3]), ``expert.onnx`` (``context``, ``z`` f32 [1, T, D], ``s`` f32 [1] ->
``v`` f32 [1, T, D]), opset 17, and ``manifest.toml`` (corridor-policy-bundle/v1, see
model/README.md and model/src/bundle.rs) with the normalization statistics and the corridor the
model was trained with (``[corridor]``: the anchor selection and epsilon of ``[data]``, the
corridor space and sigma of ``[loss]``, K); copies the training config and metrics beside them
when they exist.

A vision checkpoint (trained with an ``[image]`` table) exports an encoder with a third input,
``image`` uint8 [1, V, H, W, 3] (the camera frames exactly as ``ImageFrame`` carries them; the
conversion to floats is inside the graph), and a manifest with ``[image]`` (input name, cameras,
width, height, cameras_hash of the frames it was trained on, max_age_ms) and the state fields it
was trained on in ``[state] fields``.

Verification (``verify_bundle``), printed as one JSON line and written to ``OUT/export_check.json``:

1. ``onnx.checker`` on both graphs;
2. **Rust parity**: ``corridor-policy --mode onnx --lockstep --seed S`` serves the bundle on a
   private iceoryx2 prefix; this process publishes observations (``wire.Observation``, the
   ctypes mirror of the Rust type) built from dataset-like states and receives the
   ``wire.ActionChunk`` answers. The
   PyTorch sampler is run on the *same noise* -- the Rust sampler's ChaCha8 + Box-Muller stream,
   reproduced bit for bit in numpy (``corridor_vla.noise``), reseeded per episode as the Rust
   sampler is (the probes form two episodes) -- and the chunks (actions de-normalized, gripper
   clamped, and anchors) must agree to ``tol`` (1e-4) max abs difference.
   Needs the ``iceoryx2`` Python package (scripts/requirements-train.txt) and a built
   ``corridor-policy``; without them the check is reported as skipped, not passed.
   For a vision bundle each observation is preceded by its camera frame on ``{prefix}/image``
   (random probe images); a binary that refuses the bundle (no image support) makes the check
   "skipped" with its message.
3. For a vision bundle, **ONNX Runtime parity** in this process (``corridor_vla.ort``): the
   bundle's graphs on the probe states and images, sampled with the same noise and Euler steps,
   against PyTorch (``ort_parity``, same ``tol``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np
import torch
from torch import nn

from . import portable, wire
from .data import FIELD_WIDTHS, N_JOINTS, STATE_FIELDS, Stats, chunk_anchors
from .noise import SamplerNoise, rust_noise  # noqa: F401  (rust_noise: re-exported, the tests' and users' name)
from .policy import EnsembleVLA, LossConfig
from .smooth import check_sigma, smooth_chunk
from .train import build_model, state_fields
from .wire import OBS_FLAG_EPISODE_START, OBS_FLAG_REQUEST_CHUNK, Observation

OPSET = 17
REPO = Path(__file__).resolve().parents[4]


# ---------------------------------------------------------------------------------------------
# ONNX export
class _EncoderGraph(nn.Module):
    def __init__(self, model):
        super().__init__()
        self.enc = model.encoder

    def forward(self, state, task, image=None):
        ctx, anchors = self.enc(state, task) if image is None else self.enc(state, task, image)
        return ctx, anchors


class _ExpertGraph(nn.Module):
    def __init__(self, model):
        super().__init__()
        self.exp = model.expert

    def forward(self, context, z, s):
        return self.exp(context, z, s)


def _load_one(path: str | Path, weights: Optional[str]):
    ck = torch.load(path, weights_only=False, map_location="cpu")
    cfg = ck["config"]
    cfg = {**cfg, "loss": {**cfg["loss"], "loss_backend": "torch"}}  # no loss needed here
    weights = weights or cfg.get("export", {}).get("weights", "raw")
    if weights not in ("raw", "ema"):
        raise ValueError(f"weights {weights!r}: expected 'raw' or 'ema'")
    if weights == "ema" and "model_ema" not in ck:
        raise ValueError(f"{path}: no averaged weights in this checkpoint (trained with train.ema_decay = 0); use weights 'raw'")
    model = build_model(cfg)
    model.load_state_dict(ck["model_ema" if weights == "ema" else "model"])
    model.eval()
    if cfg.get("image") is not None and "frames" not in ck:
        raise ValueError(f"{path}: a vision checkpoint without the frames it was trained on (checkpoint 'frames')")
    return model, cfg, Stats.from_dict(ck["stats"]), float(ck.get("step_period_ms", 50.0)), ck


def checkpoint_list(path) -> List[Path]:
    """``path`` as a list of checkpoint paths (one path, or several for an ensemble)."""
    return [Path(p) for p in path] if isinstance(path, (list, tuple)) else [Path(path)]


def load_checkpoint(path, weights: Optional[str] = None):
    """The checkpoint's model in eval mode, its config, statistics and step period. ``weights``:
    "raw" (the optimizer's last weights) or "ema" (their moving average, docs/method.md "Weight
    averaging"); default the config's ``[export] weights``.

    ``path`` may be a list of checkpoints: trainings of one model config on one dataset (the same
    normalization statistics and step period; e.g. several training seeds), loaded as one
    :class:`EnsembleVLA` (docs/method.md, "Ensembles"); the config returned is the first's."""
    paths = checkpoint_list(path)
    loaded = [_load_one(p, weights) for p in paths]
    if len(loaded) == 1:
        return loaded[0]
    model0, cfg0, stats0, step0, ck0 = loaded[0]
    for p, (_, cfg, stats, step_ms, ck) in zip(paths[1:], loaded[1:]):
        d0, d = stats0.to_dict(), stats.to_dict()
        same_stats = d0.keys() == d.keys() and all(np.array_equal(np.asarray(d0[k]), np.asarray(d[k])) for k in d0)
        if not same_stats or step_ms != step0:
            raise ValueError(f"{p}: not trained on the same data as {paths[0]} (other normalization statistics or step period); "
                             "an ensemble's members must share them")
        if ck0.get("frames") != ck.get("frames"):
            raise ValueError(f"{p}: trained on other camera frames than {paths[0]}; an ensemble's members must share them")
        for sec in ("data", "model", "loss", "image"):
            a, b = cfg.get(sec) or {}, cfg0.get(sec) or {}
            if {k: v for k, v in a.items() if k != "loss_backend"} != {k: v for k, v in b.items() if k != "loss_backend"}:
                raise ValueError(f"{p}: its [{sec}] config differs from {paths[0]}'s; an ensemble's members must share it")
    ens = EnsembleVLA([m for m, *_ in loaded])
    ens.member_seeds = [int(cfg["train"]["seed"]) for _, cfg, *_ in loaded]
    return ens, cfg0, stats0, step0, ck0


def _fmt(xs) -> str:
    return "[" + ", ".join(f"{float(x):.9g}" for x in xs) + "]"


def corridor_section(cfg) -> str:
    """The manifest's ``[corridor]`` table from the training config: the ground-truth anchors'
    selection (``data.anchor_mode``, ``data.epsilon`` in metres), the loss's corridor space and
    sigma (``loss.corridor_space``, ``loss.sigma``, defaults from ``LossConfig``) and K (``data.k``)."""
    d, lc = cfg["data"], LossConfig(**cfg["loss"])
    eps = float(d["epsilon"]) if d["anchor_mode"] == "rdp" else None  # uniform selection has no epsilon
    return wire.corridor_section(d["anchor_mode"], eps, lc.corridor_space, lc.sigma, d["k"])


def anchor_source_lines(cfg) -> str:
    """A model without an anchor head (``model.anchors = "off"``) has its anchors read off its
    own chunk by the runtime, labelled as in training (docs/method.md, "Policies without an
    anchor head"); the encoder's anchor output is then zeros, kept for the graph contract."""
    if cfg["model"].get("anchors", "delta") != "off":
        return ""
    return f'source = "chunk"\nlabel = "{LossConfig(**cfg["loss"]).anchor_target}"\n'


def image_section(cfg, frames: Dict) -> str:
    """The manifest's ``[image]`` table of a vision policy: the encoder input that takes the
    frames, the cameras (view order), the size and cameras_hash of the frames it was trained on
    (checkpoint ``frames``, from the datasets' frames/meta.json) and the oldest frame the runtime
    may use (``[image] max_age_ms``; ``corridor::msg::FrameSpec``)."""
    age = float(cfg["image"]["max_age_ms"])
    if not (np.isfinite(age) and age >= 0.0):
        raise ValueError(f"[image] max_age_ms = {age}: expected milliseconds >= 0")
    return (f"[image]\ninput = \"image\"\ncameras = {json.dumps(list(frames['cameras']))}\nwidth = {int(frames['width'])}\n"
            f"height = {int(frames['height'])}\ncameras_hash = {int(frames['cameras_hash'])}\nmax_age_ms = {age}\n\n")


def manifest_text(cfg, stats: Stats, step_period_ms: float, frames: Optional[Dict] = None) -> str:
    """The bundle manifest; ``frames`` (a vision checkpoint's ``frames``) adds ``[image]``."""
    e, d = cfg["export"], cfg["data"]
    image = image_section(cfg, frames) if cfg.get("image") is not None else ""
    return f"""# CorridorVLA policy bundle (written by corridor_vla.export; see model/README.md)
format = "corridor-policy-bundle/v1"
name = "{e['name']}"
version = "{e['version']}"

[chunk]
t = {d['t']}
d = 10
k = {d['k']}
step_period_ms = {step_period_ms}
layout = "corridor-v1"

[flow]
steps = {e['flow_steps']}
noise_scale = {float(e.get('noise_scale', 1.0))}
smooth_sigma = {float(e.get('smooth_sigma', 0.0))}

[state]
fields = {json.dumps(state_fields(cfg))}
n_joints = {N_JOINTS}
mean = {_fmt(stats.state_mean)}
std = {_fmt(stats.state_std)}

[action]
mean = {_fmt(stats.action_mean)}
std = {_fmt(stats.action_std)}

[anchors]
mean = [0.0, 0.0, 0.0]
std = {_fmt([stats.dp_scale] * 3)}
{anchor_source_lines(cfg)}
{image}{corridor_section(cfg)}"""


def monitor_section(calibration: Dict) -> str:
    """The manifest's optional ``[monitor]`` table: the run-time corridor's tolerance floors
    calibrated on the training demonstrations (``sim-bridge record`` writes
    ``corridor_calibration.json`` beside the data; docs/method.md, "Calibrating the run-time
    corridor"). The executor uses them under ``--bundle``."""
    for key in ("delta_min", "drift_min"):
        v = calibration.get(key)
        if not isinstance(v, (int, float)) or not (0.0 < float(v) < 1.0):
            raise ValueError(f"corridor calibration: {key} = {v!r}, expected metres in (0, 1)")
    of = calibration.get("source", "successful expert episodes recorded through the executor")
    src = (f"q{calibration['quantile']} x {calibration['margin']} of {calibration['checks']} corridor checks "
           f"(increment: min of {calibration.get('sustain', 1)} in a row) of {of}")
    return (f"\n[monitor]\ndelta_min = {float(calibration['delta_min']):.6g}\ndrift_min = {float(calibration['drift_min']):.6g}\n"
            f"source = {json.dumps(src)}\n")


def with_noise_scale(cfg: Dict, noise_scale: Optional[float], smooth_sigma: Optional[float] = None) -> Dict:
    """``cfg`` with ``export.noise_scale`` (None: the checkpoint's, default 1) and
    ``export.smooth_sigma`` (None: the checkpoint's, default 0) overridden; ValueError outside
    the manifest's ranges ([0, 1]; [0, 10] steps)."""
    if noise_scale is not None:
        if not (np.isfinite(noise_scale) and 0.0 <= noise_scale <= 1.0):
            raise ValueError(f"noise_scale {noise_scale} not in [0, 1]")
        cfg["export"]["noise_scale"] = float(noise_scale)
    if smooth_sigma is not None:
        cfg["export"]["smooth_sigma"] = check_sigma(smooth_sigma)
    return cfg


def export_bundle(checkpoint: str | Path, out: str | Path, metrics: Optional[str | Path] = None, calibration: Optional[str | Path] = None,
                  noise_scale: Optional[float] = None, smooth_sigma: Optional[float] = None, weights: Optional[str] = None) -> Dict:
    model, cfg, stats, step_ms, ck = load_checkpoint(checkpoint, weights)
    cfg = with_noise_scale(cfg, noise_scale, smooth_sigma)
    if model.cfg.anchors not in ("delta", "off"):
        raise SystemExit(
            f"model.anchors = {model.cfg.anchors!r}: the bundle contract carries anchor *increments*; only 'delta' models "
            "(and 'off' ones, whose anchors are read off their own chunk) export"
        )
    outp = Path(out)
    outp.mkdir(parents=True, exist_ok=True)
    s_dim = sum(model.cfg.field_widths)
    t, dd = model.cfg.t, model.cfg.d
    state = torch.zeros(1, s_dim)
    task = torch.zeros(1, dtype=torch.int64)
    ic = model.cfg.image
    # A vision encoder's third input: the frames, uint8 [1, V, H, W, 3] as ImageFrame carries them.
    enc_in = (state, task) if ic is None else (state, task, torch.zeros(1, ic.views, ic.height, ic.width, 3, dtype=torch.uint8))
    enc_names = ["state", "task"] if ic is None else ["state", "task", "image"]
    with torch.no_grad():
        ctx, _ = model.encoder(*enc_in)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(_EncoderGraph(model), enc_in, str(outp / "encoder.onnx"), input_names=enc_names,
                          output_names=["context", "anchors"], opset_version=OPSET, dynamo=False, do_constant_folding=True)
        torch.onnx.export(_ExpertGraph(model), (ctx, torch.zeros(1, t, dd), torch.ones(1)), str(outp / "expert.onnx"),
                          input_names=["context", "z", "s"], output_names=["v"], opset_version=OPSET, dynamo=False,
                          do_constant_folding=True)
    # Softmax written out so the graphs give the same bits on AVX-512 and AVX2 CPUs (corridor_vla.portable).
    for g in portable.GRAPHS:
        portable.make_portable(outp / g)
    text = manifest_text(cfg, stats, step_ms, ck.get("frames"))
    members = checkpoint_list(checkpoint)
    if len(members) > 1:
        seeds = ", ".join(str(x) for x in model.member_seeds)
        text = text.replace("\n", f"\n# An ensemble of {len(members)} trainings (training seeds {seeds}): the flow velocity and the anchors "
                            "are the members' means (docs/method.md, \"Ensembles\").\n", 1)
    if calibration is not None:
        cal = json.loads(Path(calibration).read_text())
        text += monitor_section(cal)
        if Path(calibration).resolve() != (outp / "corridor_calibration.json").resolve():
            shutil.copy(calibration, outp / "corridor_calibration.json")
    (outp / "manifest.toml").write_text(text)
    for i, ck in enumerate(members):
        # The first member's files under their usual names, the others' as NAME.member<i>.EXT.
        ck_dir, tag = ck.parent, "" if i == 0 else f".member{i + 1}"
        cfg_out = outp / f"train_config{tag}.toml"
        if (ck_dir / "train_config.toml").exists() and (ck_dir / "train_config.toml").resolve() != cfg_out.resolve():
            shutil.copy(ck_dir / "train_config.toml", cfg_out)
        m = Path(metrics) if metrics and i == 0 else ck_dir / "metrics.jsonl"
        m_out = outp / f"metrics{tag}.jsonl"
        if m.exists() and m.resolve() != m_out.resolve():
            shutil.copy(m, m_out)
    size = sum(f.stat().st_size for f in outp.iterdir() if f.is_file())
    return {"bundle": str(outp), "bytes": size, "context_shape": list(ctx.shape)}


def _observation(seq: int, state: np.ndarray, task: int, flags: int, fields: Optional[List[str]] = None) -> Observation:
    """An Observation whose manifest fields (``fields``, default q, gripper, ee_pos, object, goal)
    carry ``state``."""
    o = Observation()
    o.seq, o.time_ns, o.episode, o.task_id, o.n_joints, o.flags = seq, seq * 50_000_000, 1, task, N_JOINTS, flags
    at = 0
    for f in fields or STATE_FIELDS:  # a state field is named after the Observation field it reads
        w = FIELD_WIDTHS[f]
        vals = state[at : at + w]
        at += w
        if isinstance(getattr(o, f), float):  # a scalar field (gripper)
            setattr(o, f, float(vals[0]))
        else:
            getattr(o, f)[: len(vals)] = [float(v) for v in vals]
    o.ee_quat[0] = 1.0
    o.ee_cmd_quat[0] = 1.0
    return o


def probe_observations(states: np.ndarray, tasks: np.ndarray, episode_starts=(0,), fields: Optional[List[str]] = None) -> List[Observation]:
    """One chunk request per state (seq 1, 2, ...); the indices in ``episode_starts`` also carry
    ``OBS_FLAG_EPISODE_START``, so the sampler reseeds its noise there (``noise.episode_noise_seed``)."""
    starts = set(episode_starts)
    return [_observation(i + 1, st, int(tk), OBS_FLAG_REQUEST_CHUNK | (OBS_FLAG_EPISODE_START if i in starts else 0), fields)
            for i, (st, tk) in enumerate(zip(states, tasks))]


def probe_frames(observations: List[Observation], images: np.ndarray, cameras_hash: int) -> List:
    """The camera frame of each probe observation (``wire.ImageFrame``: same seq, time and
    episode, ``images[i]`` uint8 (V, H, W, 3) as pixels)."""
    out = []
    for i, (o, im) in enumerate(zip(observations, images)):
        f = wire.ImageFrame()
        v, h, w, _ = im.shape
        f.seq, f.obs_seq, f.time_ns, f.send_time_ns, f.cameras_hash = i + 1, o.seq, o.time_ns, o.time_ns, int(cameras_hash)
        f.episode, f.views, f.width, f.height = o.episode, v, w, h
        np.ctypeslib.as_array(f.pixels)[: im.size] = np.ascontiguousarray(im, dtype=np.uint8).reshape(-1)
        out.append(f)
    return out


class PolicyExited(RuntimeError):
    """The policy binary of the parity check exited (e.g. it refused the bundle)."""


def rust_chunks(bundle: Path, policy_bin: Path, observations: List[Observation], seed: int, timeout_s: float = 20.0,
                frames: Optional[List] = None, extra: Optional[List[str]] = None):
    """Serve ``bundle`` with the real binary (lockstep) and collect its chunk for each
    observation, in order (``loopback.ExecutorEnd.answers``); ``frames``: the camera frame to
    publish on ``{prefix}/image`` before each observation (a vision bundle); ``extra``: more
    ``corridor-policy`` options."""
    from .loopback import CameraEnd, ExecutorEnd

    prefix = f"corridor-export-check-{os.getpid()}-{time.monotonic_ns() % 10**9}"
    proc = subprocess.Popen(
        [str(policy_bin), "--mode", "onnx", "--bundle", str(bundle), "--lockstep", "--seed", str(seed), "--prefix", prefix, "--poll-us", "200",
         *(extra or [])],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )

    def alive() -> None:
        if proc.poll() is not None:
            raise PolicyExited(f"corridor-policy exited {proc.returncode}: {proc.stderr.read().decode(errors='replace')[-2000:]}")

    end = cam = None
    try:
        if frames is not None:
            cam = CameraEnd(prefix)
        end = ExecutorEnd(prefix, create=False, timeout_s=timeout_s, alive=alive)  # the policy creates the services
        end.wait_policy(timeout_s, alive)
        if cam is not None:  # and its frame subscriber: a frame sent before it is there is lost (no history)
            deadline = time.monotonic() + timeout_s
            while cam.subscribers() == 0:
                alive()
                if time.monotonic() > deadline:
                    raise RuntimeError(f"corridor-policy did not subscribe {prefix}/image within {timeout_s:g} s")
                time.sleep(0.01)
        return end.answers(observations, timeout_s, alive, before=None if cam is None else (lambda i: cam.publish(frames[i])))
    finally:
        if end is not None:
            end.close()
        if cam is not None:
            cam.close()
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()


def _probe_states(stats: Stats, n: int, rng: np.random.Generator, fields: Optional[List[str]] = None) -> np.ndarray:
    """Plausible raw states: the mean plus 0.5 std of noise per component, gripper at +-1."""
    fields = fields or STATE_FIELDS
    s = stats.state_mean + 0.5 * stats.state_std * rng.standard_normal((n, len(stats.state_mean))).astype(np.float32)
    g = rng.random(n) < 0.5
    if "gripper" in fields:
        gi = fields.index("gripper")
        g_at = sum(FIELD_WIDTHS[f] for f in fields[:gi])
        s[:, g_at] = np.where(g, -1.0, 1.0)
    return s.astype(np.float32)


def chunk_anchor_rule(cfg) -> Optional[tuple]:
    """``(k, mode, epsilon, label)`` for ``data.chunk_anchors`` when the model has no anchor head
    (``model.anchors = "off"``), else None (the head's anchors)."""
    if cfg["model"].get("anchors", "delta") != "off":
        return None
    d = cfg["data"]
    return (int(d["k"]), d["anchor_mode"], float(d["epsilon"]), LossConfig(**cfg["loss"]).anchor_target)


def finish_chunk(z: np.ndarray, an: np.ndarray, stats: Stats, chunk_anchor_rule: Optional[tuple] = None, smooth_sigma: float = 0.0):
    """Normalized sampler output (z (T, D), anchors (K, 3)) -> the chunk as the Rust policy sends
    it: de-normalized, gripper clamped, smoothed, anchors from the head or the chunk."""
    acts = z * stats.action_std + stats.action_mean
    acts[:, wire.GRIPPER] = np.clip(acts[:, wire.GRIPPER], *wire.GRIPPER_RANGE)
    acts = smooth_chunk(acts, smooth_sigma)
    if chunk_anchor_rule is not None:
        anc = chunk_anchors(acts.astype(np.float32)[:, wire.DP], *chunk_anchor_rule)
    else:
        anc = an * stats.dp_scale
    return acts.astype(np.float32), anc.astype(np.float32)


def torch_chunk(model, stats: Stats, state: np.ndarray, task: int, noise: np.ndarray, steps: int,
                chunk_anchor_rule: Optional[tuple] = None, smooth_sigma: float = 0.0, image: Optional[np.ndarray] = None):
    """``image``: a vision model's frames, uint8 (V, H, W, 3)."""
    st = torch.from_numpy(((state.astype(np.float32) - stats.state_mean) / stats.state_std).astype(np.float32))[None]
    z0 = torch.from_numpy(noise.reshape(1, model.cfg.t, model.cfg.d))
    im = None if image is None else torch.from_numpy(np.ascontiguousarray(image, dtype=np.uint8))[None]
    with torch.no_grad():
        z, an = model.sample_normalized(st, torch.tensor([task], dtype=torch.int64), z0, steps, image=im)
    return finish_chunk(z[0].numpy(), an[0].numpy(), stats, chunk_anchor_rule, smooth_sigma)


def _ort_parity(bundle: Path, model, stats: Stats, cfg, states, tasks, images, obs, seed: int, steps: int, scale, sigma: float,
                tol: float) -> Dict:
    """The bundle's graphs in ONNX Runtime (this process) against PyTorch on the same probes and
    noise: ``ort_parity`` pass / FAIL / skipped and the largest differences."""
    from .ort import BundleSessions, OrtUnavailable

    try:
        sess = BundleSessions(bundle)
    except OrtUnavailable as e:
        return {"ort_parity": "skipped", "ort_reason": str(e)}
    n = model.cfg.t * model.cfg.d
    noise = SamplerNoise(seed)
    worst_a = worst_k = 0.0
    for st, tk, im, o in zip(states, tasks, images, obs):
        if o.flags & OBS_FLAG_EPISODE_START:
            noise.reset()
        z1 = noise.draw(o, n) * scale
        a, k = torch_chunk(model, stats, st, int(tk), z1, steps, chunk_anchor_rule(cfg), sigma, image=im)
        st_n = ((st.astype(np.float32) - stats.state_mean) / stats.state_std).astype(np.float32)
        z, an = sess.sample_normalized(st_n, int(tk), z1.reshape(model.cfg.t, model.cfg.d), steps, im)
        oa, ok_ = finish_chunk(z, an, stats, chunk_anchor_rule(cfg), sigma)
        worst_a = max(worst_a, float(np.abs(a - oa).max()))
        worst_k = max(worst_k, float(np.abs(k - ok_).max()))
    ok = max(worst_a, worst_k) <= tol
    return {"ort_parity": "pass" if ok else "FAIL", "ort_max_abs_diff_actions": worst_a, "ort_max_abs_diff_anchors": worst_k,
            "encoder_inputs": sess.encoder_inputs}


def verify_bundle(checkpoint: str | Path, bundle: str | Path, policy_bin: Optional[str | Path] = None, n_probe: int = 6,
                  seed: int = 7, tol: float = 1e-4, noise_scale: Optional[float] = None, smooth_sigma: Optional[float] = None,
                  weights: Optional[str] = None) -> Dict:
    import onnx

    bundle = Path(bundle)
    for g in ("encoder.onnx", "expert.onnx"):
        onnx.checker.check_model(onnx.load(str(bundle / g)))
    model, cfg, stats, _, ck = load_checkpoint(checkpoint, weights)
    cfg = with_noise_scale(cfg, noise_scale, smooth_sigma)
    steps = int(cfg["export"]["flow_steps"])
    sigma = float(cfg["export"].get("smooth_sigma", 0.0))
    scale = np.float32(cfg["export"].get("noise_scale", 1.0))  # z_1 = scale x N(0, 1), as the Rust sampler
    rng = np.random.default_rng(seed)
    fields = state_fields(cfg)
    states = _probe_states(stats, n_probe, rng, fields)
    tasks = np.arange(n_probe) % model.cfg.n_tasks
    ic = model.cfg.image
    # A vision bundle's probes also have frames: random images (drawn after the states, so a
    # state bundle's probes are what they always were).
    images = [None] * n_probe if ic is None else rng.integers(0, 256, (n_probe, ic.views, ic.height, ic.width, 3), dtype=np.uint8)
    # Two episodes: the second start reseeds the noise from its own first observation, as the
    # Rust sampler does (noise.SamplerNoise), so the per-episode seeding is checked too.
    obs = probe_observations(states, tasks, episode_starts=(0, n_probe // 2), fields=fields)
    rep: Dict = {"onnx_checker": "ok", "probes": n_probe, "episodes": 2, "seed": seed, "tol": tol}
    if ic is not None:
        rep.update(_ort_parity(bundle, model, stats, cfg, states, tasks, images, obs, seed, steps, scale, sigma, tol))
    pb = Path(policy_bin) if policy_bin else REPO / "target" / "release" / "corridor-policy"
    try:
        import iceoryx2  # noqa: F401
    except ImportError:
        rep.update(rust_parity="skipped", reason="the iceoryx2 Python package is not installed (scripts/requirements-train.txt)")
        return rep
    if not pb.exists():
        rep.update(rust_parity="skipped", reason=f"{pb} not built (cargo build --release -p corridor-model --bin corridor-policy)")
        return rep
    if ic is None:
        rust = rust_chunks(bundle, pb, obs, seed)
    else:
        try:
            rust = rust_chunks(bundle, pb, obs, seed, frames=probe_frames(obs, images, ck["frames"]["cameras_hash"]))
        except PolicyExited as e:  # the binary refused the bundle, e.g. one without the camera path
            msg = str(e).strip().splitlines()
            rep.update(rust_parity="skipped", reason=f"corridor-policy did not serve this vision bundle: {msg[-1] if msg else e}",
                       policy_bin=str(pb))
            return rep
    n = model.cfg.t * model.cfg.d
    worst_a = worst_k = 0.0
    other = other_image = float("inf")
    noise, noise_other = SamplerNoise(seed), SamplerNoise(seed + 1)
    for i, (st, tk, o) in enumerate(zip(states, tasks, obs)):
        if o.flags & OBS_FLAG_EPISODE_START:
            noise.reset()
            noise_other.reset()
        z0 = noise.draw(o, n) * scale
        a, k = torch_chunk(model, stats, st, int(tk), z0, steps, chunk_anchor_rule(cfg), sigma, image=images[i])
        ra, rk = rust[i]
        worst_a = max(worst_a, float(np.abs(a - ra).max()))
        worst_k = max(worst_k, float(np.abs(k - rk).max()))
        # Control: the same comparison with another seed's noise must *not* agree, or the
        # check would not be testing the noise path at all.
        z1 = noise_other.draw(o, n) * scale
        a2, _ = torch_chunk(model, stats, st, int(tk), z1, steps, chunk_anchor_rule(cfg), sigma, image=images[i])
        other = min(other, float(np.abs(a2 - ra).max()))
        if ic is not None:
            # And a vision bundle's: the same noise with another image must not agree either, or
            # the Rust side's frames would not be tested.
            a3, _ = torch_chunk(model, stats, st, int(tk), z0, steps, chunk_anchor_rule(cfg), sigma, image=255 - images[i])
            other_image = min(other_image, float(np.abs(a3 - ra).max()))
    ok = max(worst_a, worst_k) <= tol  # the control is reported (a converged model may barely depend on the noise)
    rep.update(rust_parity="pass" if ok else "FAIL", max_abs_diff_actions=worst_a, max_abs_diff_anchors=worst_k,
               control_other_seed_min_diff=other, policy_bin=str(pb))
    if ic is not None:
        rep["control_other_image_min_diff"] = other_image
    return rep


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m corridor_vla.export", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True, nargs="+", help="OUT/checkpoint.pt of a training; several: an ensemble of "
                    "trainings of one config on one dataset (e.g. training seeds), the members' mean velocity and anchors "
                    "(docs/method.md, Ensembles)")
    ap.add_argument("--out", required=True, help="bundle folder")
    ap.add_argument("--metrics", help="metrics file to copy into the bundle (default: beside the checkpoint)")
    ap.add_argument("--calibration", help="corridor_calibration.json from sim-bridge record: the bundle's calibrated [monitor] tolerances")
    ap.add_argument("--policy-bin", help="corridor-policy binary (default target/release/corridor-policy)")
    ap.add_argument("--probes", type=int, default=6, help="observations compared in the parity check")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--tol", type=float, default=1e-4)
    ap.add_argument("--noise-scale", type=float, help="sampling temperature written to the manifest's [flow] noise_scale, "
                    "in [0, 1] (default: the checkpoint's export.noise_scale; see docs/method.md, Sampling)")
    ap.add_argument("--smooth-sigma", type=float, help="chunk smoothing written to the manifest's [flow] smooth_sigma, a Gaussian "
                    "kernel's std in chunk steps, in [0, 10], 0 = none (default: the checkpoint's export.smooth_sigma; "
                    "see docs/method.md, Chunk smoothing)")
    ap.add_argument("--weights", choices=["raw", "ema"], help="which weights of the checkpoint: the optimizer's last ('raw') or "
                    "their moving average ('ema', needs train.ema_decay > 0); default: the checkpoint's export.weights")
    ap.add_argument("--no-verify", action="store_true")
    ap.add_argument("--require-rust", action="store_true", help="fail when the Rust parity check cannot run")
    a = ap.parse_args(argv)
    try:
        with_noise_scale({"export": {}}, a.noise_scale, a.smooth_sigma)  # refuse a bad value before loading anything
    except ValueError as e:
        ap.error(str(e))
    try:
        ckpt = a.checkpoint[0] if len(a.checkpoint) == 1 else a.checkpoint
        info = export_bundle(ckpt, a.out, a.metrics, a.calibration, a.noise_scale, a.smooth_sigma, a.weights)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(info), flush=True)
    if a.no_verify:
        return 0
    rep = verify_bundle(ckpt, a.out, a.policy_bin, a.probes, a.seed, a.tol, a.noise_scale, a.smooth_sigma, a.weights)
    rep["bundle_bytes"] = info["bytes"]
    Path(a.out, "export_check.json").write_text(json.dumps(rep, indent=2) + "\n")
    print(json.dumps(rep), flush=True)
    if rep["rust_parity"] == "FAIL" or rep.get("ort_parity") == "FAIL":
        return 1
    if rep["rust_parity"] == "skipped" and a.require_rust:
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

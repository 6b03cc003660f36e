"""A small CorridorVLA policy in PyTorch (docs/method.md, the paper at small scale).

Encoder (runs once per chunk): one token per state field (``q``, ``gripper``, ``ee_pos``,
``object``, ``goal``: a linear embedding each), one task token (embedding of the task id), and
K learnable **anchor tokens** appended; a bidirectional pre-LN transformer over all of them.
Outputs the context (all output tokens, ``[B, L, d]``) and, from the anchor tokens, the anchor
head's predicted increments ``dp~`` (K x 3, in the anchors' normalized units).

Action expert (runs N times per chunk): flow matching over the extended chunk ``[a, dp]``
(T x D). The chunk is cut into T/p patches of p steps (one token each); the context tokens
(projected to the expert width) and a token of the flow time s are prepended, s's embedding is
also added to every token, and a bidirectional transformer predicts the velocity v.

Objective (per sample, batch mean)::

    L = L_FM + lambda_dp * L_dp + lambda_corr * w(s) * (L_buf + L_cons),   w(s) = 1 - s

``z_s = (1 - s) x + s xi`` (s = 1 is noise), ``L_FM = |v - (xi - x)|^2`` (mean over T x D),
``x~ = z_s - s v``; the corridor terms act on ``g(x~)`` (the dp columns of the data estimate)
against the ground-truth chunk and its ground-truth anchors, so their gradient reaches v.
Units: the dp columns are normalized with one isotropic scale (``dp_scale``, metres, mean 0),
so ``g(x~)`` in normalized units is the displacement in metres / dp_scale: the corridor and
anchor losses see the true geometry, only rescaled.

Default lambdas (documented in configs/default.toml): lambda_dp = 0.5, lambda_corr = 0.1,
Huber beta = 0.5 (dp_scale units, ~ 2-3 mm). With dp_scale ~ 5 mm the corridor terms start at
O(1-10) for an untrained expert and fall to O(0.01-0.1), i.e. a tenth of L_FM or less, so they
shape the chunk's geometry without swamping the flow-matching fit.

Vision (``ModelConfig.image``, the training config's ``[image]`` table; docs in
configs/vision.toml and model/train/README.md): the encoder also takes the camera frames,
uint8 ``[B, V, H, W, 3]`` exactly as ``ImageFrame`` carries them; inside the graph they become
floats in [-2, 2] ((x / 255 - 0.5) / 0.25), and each view goes through its own small conv stem
(:class:`ImageStem`: strided 3x3/5x5 convolutions with GroupNorm and GELU, then a spatial softmax
that turns each of ``keypoints`` feature maps into the expected (x, y) image position of its
activation) whose keypoints a linear map turns into ``tokens`` encoder tokens per view, placed
after the state (and relative) tokens. Without ``image`` nothing of this exists and the encoder
is the state policy's, parameter for parameter.

Ablations (``LossConfig`` / ``ModelConfig``): ``anchors = "delta" | "pos" | "off"`` (anchor
targets dp at the anchor steps / cumulative positions P there / no anchor tokens, head nor
L_dp), ``extra_a`` (the dp columns carry the realized displacement, or -- off -- the commanded
dpos; see data.py), ``buffer`` / ``consistency`` (L_buf, L_cons), ``anchor_mode = "rdp" |
"uniform"`` (data.py), ``corridor_space = "increment" | "position"``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List, Optional, Tuple

import torch
from torch import nn
import torch.nn.functional as F

from . import _corridor
from .wire import DP, GRIPPER, GRIPPER_RANGE


@dataclass

class ImageConfig:
    """The image stem of a vision policy (one per view)."""

    views: int = 2
    height: int = 64
    width: int = 64
    channels: List[int] = field(default_factory=lambda: [16, 32, 32])  # conv widths: 5x5 stride 2, 3x3 stride 2, then 3x3 stride 1
    keypoints: int = 32  # spatial-softmax keypoints per view (a 1x1 conv to this many maps)
    tokens: int = 2  # encoder tokens per view, a linear map of its keypoints


@dataclass
class ModelConfig:
    t: int = 50
    d: int = 10
    k: int = 3
    field_widths: List[int] = field(default_factory=lambda: [7, 1, 3, 3, 3])
    n_tasks: int = 3
    enc_dim: int = 96
    enc_layers: int = 2
    enc_heads: int = 4
    exp_dim: int = 96
    exp_layers: int = 3
    exp_heads: int = 4
    patch: int = 5
    ff_mult: int = 2
    anchors: str = "delta"  # "delta" | "pos" | "off"
    # Relative-position tokens (docs/method.md, "Relative-position tokens"): "A-B" for two
    # 3-wide state fields, e.g. "goal-ee_pos", one more encoder token from A - B in metres,
    # computed inside the graph from the de-normalized state (the bundle contract is unchanged).
    relative: List[str] = field(default_factory=list)
    field_names: List[str] = field(default_factory=list)  # the state fields, in order (needed by `relative`)
    # Camera frames as more encoder tokens (a vision policy); None: the state policy.
    image: Optional[ImageConfig] = None


# Metres per unit of a relative-position token's input (the workspace is a few decimetres).
RELATIVE_SCALE_M = 0.1


def relative_pairs(cfg: ModelConfig) -> List[Tuple[int, int]]:
    """State-vector offsets (a, b) of each ``cfg.relative`` entry "A-B"; ValueError when a name is
    not a 3-wide field of ``cfg.field_names``."""
    offs, at = {}, 0
    for n, w in zip(cfg.field_names, cfg.field_widths):
        offs[n] = (at, w)
        at += w
    out = []
    for r in cfg.relative:
        a, dash, b = r.partition("-")
        for f in (a, b):
            if not dash or f not in offs or offs[f][1] != 3:
                raise ValueError(f"model.relative entry {r!r}: expected 'A-B' with A and B 3-wide state fields of {cfg.field_names}")
        out.append((offs[a][0], offs[b][0]))
    return out


@dataclass
class LossConfig:
    lambda_dp: float = 0.5
    lambda_corr: float = 0.1
    # What the anchor head is trained to predict at anchor k (docs/method.md, "Anchor targets"):
    # "step" -- the paper's label, the single-step increment dp at tau_k; "segment_mean" -- the
    # mean increment over the segment (tau_{k-1}, tau_k], which does not jump when tau_k moves by
    # a step between neighbouring frames.
    anchor_target: str = "step"
    anchor_penalty: str = "huber"
    anchor_beta: float = 0.5
    buffer: bool = True
    consistency: bool = True
    corridor_space: str = "increment"
    sigma: float = 1.0
    time_beta: Tuple[float, float] = (1.5, 1.0)  # s ~ Beta(a, b) (SmolVLA), s in [0.001, 1]
    loss_backend: str = "auto"  # "rust" | "torch" | "auto" (rust when the extension imports)
    loss_threads: int = 1  # threads of the Rust loss per batch (0 = all cores); 1 avoids oversubscribing torch


class Attention(nn.Module):
    """Plain multi-head self-attention (exports to basic ONNX ops)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        assert dim % heads == 0
        self.h, self.dh = heads, dim // heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        qkv = self.qkv(x).reshape(b, n, 3, self.h, self.dh).permute(2, 0, 3, 1, 4)
        q, k, v = qkv[0], qkv[1], qkv[2]
        att = torch.softmax((q @ k.transpose(-1, -2)) * (1.0 / math.sqrt(self.dh)), dim=-1)
        y = (att @ v).transpose(1, 2).reshape(b, n, c)
        return self.out(y)


class Block(nn.Module):
    def __init__(self, dim: int, heads: int, ff_mult: int) -> None:
        super().__init__()
        self.n1 = nn.LayerNorm(dim)
        self.att = Attention(dim, heads)
        self.n2 = nn.LayerNorm(dim)
        self.ff = nn.Sequential(nn.Linear(dim, ff_mult * dim), nn.GELU(approximate="tanh"), nn.Linear(ff_mult * dim, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.att(self.n1(x))
        return x + self.ff(self.n2(x))


def _conv_out(n: int, k: int, stride: int) -> int:
    return (n + 2 * (k // 2) - k) // stride + 1


class ImageStem(nn.Module):
    """One view, float (B, 3, H, W) -> (B, tokens, dim): convolutions, a spatial softmax per
    keypoint map (expected x, y in [-1, 1] over the map, a learned temperature), a linear map of
    the 2 x keypoints coordinates to the tokens."""

    def __init__(self, ic: ImageConfig, dim: int) -> None:
        super().__init__()
        if not ic.channels:
            raise ValueError("image.channels: at least one convolution")
        layers: List[nn.Module] = []
        cin, h, w = 3, ic.height, ic.width
        for i, c in enumerate(ic.channels):
            k, st = (5, 2) if i == 0 else ((3, 2) if i == 1 else (3, 1))
            layers += [nn.Conv2d(cin, c, k, st, padding=k // 2), nn.GroupNorm(max(1, c // 8), c), nn.GELU(approximate="tanh")]
            cin, h, w = c, _conv_out(h, k, st), _conv_out(w, k, st)
        layers.append(nn.Conv2d(cin, ic.keypoints, 1))
        self.net = nn.Sequential(*layers)
        self.log_temp = nn.Parameter(torch.zeros(1))
        self.out = nn.Linear(2 * ic.keypoints, ic.tokens * dim)
        self.tokens, self.dim, self.hw = ic.tokens, dim, (h, w)
        ys = torch.linspace(-1.0, 1.0, h)[:, None].expand(h, w)
        xs = torch.linspace(-1.0, 1.0, w)[None, :].expand(h, w)
        self.register_buffer("coords", torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=1), persistent=False)  # (h*w, 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f = self.net(x)
        b, c = f.shape[0], f.shape[1]
        att = torch.softmax(f.reshape(b, c, -1) * torch.exp(self.log_temp), dim=-1)
        kp = att @ self.coords  # (B, keypoints, 2)
        return self.out(kp.reshape(b, -1)).reshape(b, self.tokens, self.dim)


def image_to_float(image: torch.Tensor) -> torch.Tensor:
    """uint8 (B, V, H, W, 3) -> float (B, V, 3, H, W) in [-2, 2]: (x / 255 - 0.5) / 0.25."""
    x = image.to(torch.float32) * (1.0 / 255.0)
    return ((x - 0.5) * 4.0).permute(0, 1, 4, 2, 3)


class Encoder(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        dm = cfg.enc_dim
        self.widths = list(cfg.field_widths)
        self.fields = nn.ModuleList([nn.Linear(w, dm) for w in self.widths])
        self.task = nn.Embedding(cfg.n_tasks, dm)
        self.n_anchor_tokens = 0 if cfg.anchors == "off" else cfg.k
        self.rel = relative_pairs(cfg)
        if self.rel:
            # The state normalization, so the graph can difference raw positions (set from the
            # dataset's statistics before training: `set_state_stats`; saved with the weights).
            s_dim = sum(self.widths)
            self.register_buffer("state_mean", torch.zeros(s_dim))
            self.register_buffer("state_std", torch.ones(s_dim))
            self.rel_lin = nn.ModuleList([nn.Linear(3, dm) for _ in self.rel])
        ic = cfg.image
        self.n_image_tokens = ic.views * ic.tokens if ic is not None else 0
        n_tok = len(self.widths) + len(self.rel) + self.n_image_tokens + 1 + self.n_anchor_tokens
        self.pos = nn.Parameter(torch.randn(1, n_tok, dm) * 0.02)
        if self.n_anchor_tokens:
            self.anchor_tokens = nn.Parameter(torch.randn(1, cfg.k, dm) * 0.02)
            self.anchor_head = nn.Sequential(nn.LayerNorm(dm), nn.Linear(dm, 3))
        self.blocks = nn.ModuleList([Block(dm, cfg.enc_heads, cfg.ff_mult) for _ in range(cfg.enc_layers)])
        self.norm = nn.LayerNorm(dm)
        self.n_tokens = n_tok
        if ic is not None:  # created last: the state policy's parameters are initialized as without it
            self.stems = nn.ModuleList([ImageStem(ic, dm) for _ in range(ic.views)])

    def forward(self, state: torch.Tensor, task: torch.Tensor, image: Optional[torch.Tensor] = None) -> Tuple[torch.Tensor, torch.Tensor]:
        """``image``: uint8 (B, V, H, W, 3), required by a vision encoder and refused otherwise."""
        b = state.shape[0]
        toks = []
        at = 0
        for w, lin in zip(self.widths, self.fields):
            toks.append(lin(state[:, at : at + w]))
            at += w
        if self.rel:
            raw = state * self.state_std + self.state_mean
            for (a, bb), lin in zip(self.rel, self.rel_lin):
                toks.append(lin((raw[:, a : a + 3] - raw[:, bb : bb + 3]) * (1.0 / RELATIVE_SCALE_M)))
        if self.n_image_tokens:
            if image is None:
                raise ValueError("a vision encoder needs the camera frames (image)")
            views = image_to_float(image)
            img = torch.cat([stem(views[:, v]) for v, stem in enumerate(self.stems)], dim=1)  # (B, V * tokens, d)
            toks.append(self.task(task))
            x = torch.cat([torch.stack(toks[:-1], dim=1), img, toks[-1][:, None]], dim=1)
        else:
            if image is not None:
                raise ValueError("this encoder takes no image (model.image is not set)")
            toks.append(self.task(task))
            x = torch.stack(toks, dim=1)
        if self.n_anchor_tokens:
            x = torch.cat([x, self.anchor_tokens.expand(b, -1, -1)], dim=1)
        x = x + self.pos
        for blk in self.blocks:
            x = blk(x)
        if self.n_anchor_tokens:
            anchors = self.anchor_head(x[:, -self.n_anchor_tokens :])
        else:
            anchors = x.new_zeros(b, self.cfg.k, 3)
        return self.norm(x), anchors

    @torch.no_grad()
    def set_state_stats(self, mean, std) -> None:
        """The state normalization the relative tokens undo (no-op without them)."""
        if self.rel:
            self.state_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
            self.state_std.copy_(torch.as_tensor(std, dtype=torch.float32))


def time_embedding(s: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(torch.arange(half, dtype=torch.float32, device=s.device) * (-math.log(1000.0) / max(half - 1, 1)))
    ang = 100.0 * s[:, None] * freqs[None, :]  # periods from ~0.06 to ~60 in s
    return torch.cat([torch.sin(ang), torch.cos(ang)], dim=-1)


class Expert(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        assert cfg.t % cfg.patch == 0, "chunk length T must be a multiple of the patch size"
        self.cfg = cfg
        h = cfg.exp_dim
        self.n_patch = cfg.t // cfg.patch
        self.inp = nn.Linear(cfg.patch * cfg.d, h)
        self.pos = nn.Parameter(torch.randn(1, self.n_patch, h) * 0.02)
        self.ctx = nn.Linear(cfg.enc_dim, h)
        self.s_mlp = nn.Sequential(nn.Linear(32, h), nn.SiLU(), nn.Linear(h, h))
        self.blocks = nn.ModuleList([Block(h, cfg.exp_heads, cfg.ff_mult) for _ in range(cfg.exp_layers)])
        self.norm = nn.LayerNorm(h)
        self.outp = nn.Linear(h, cfg.patch * cfg.d)

    def forward(self, context: torch.Tensor, z: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        b = z.shape[0]
        c = self.cfg
        se = self.s_mlp(time_embedding(s.reshape(-1).expand(b) if s.numel() == 1 else s.reshape(-1), 32))  # (B, h)
        x = self.inp(z.reshape(b, self.n_patch, c.patch * c.d)) + self.pos + se[:, None, :]
        ctx = self.ctx(context) + se[:, None, :]
        n_ctx = ctx.shape[1] + 1
        x = torch.cat([ctx, se[:, None, :], x], dim=1)
        for blk in self.blocks:
            x = blk(x)
        y = self.outp(self.norm(x[:, n_ctx:]))
        return y.reshape(b, c.t, c.d)


def backend_available(name: str) -> bool:
    if name == "torch":
        return True
    try:
        import corridor_vla._corridor  # noqa: F401

        return True
    except ImportError:
        return False


def resolve_backend(name: str) -> str:
    if name == "auto":
        return "rust" if backend_available("rust") else "torch"
    if name == "rust" and not backend_available("rust"):
        raise ImportError("loss_backend = 'rust' but corridor_vla._corridor is not built (run model/train/build.sh)")
    if name not in ("rust", "torch"):
        raise ValueError(f"loss_backend must be 'rust', 'torch' or 'auto', got {name!r}")
    return name


class CorridorVLA(nn.Module):
    def __init__(self, cfg: ModelConfig, loss: Optional[LossConfig] = None) -> None:
        super().__init__()
        self.cfg = cfg
        self.loss_cfg = loss or LossConfig()
        self.encoder = Encoder(cfg)
        self.expert = Expert(cfg)
        self.backend = resolve_backend(self.loss_cfg.loss_backend)
        lc = self.loss_cfg
        if self.backend == "rust":
            from .torch_ops import AnchorLoss, CorridorLoss

            th = lc.loss_threads if lc.loss_threads > 0 else None
            self._corr = CorridorLoss(space=lc.corridor_space, sigma=lc.sigma, buffer=lc.buffer, consistency=lc.consistency, threads=th)
            self._anch = AnchorLoss(penalty=lc.anchor_penalty, beta=lc.anchor_beta, threads=th)

    # -- losses ---------------------------------------------------------------------------------
    def _corridor_terms(self, pred: torch.Tensor, gt: torch.Tensor, idx: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        lc = self.loss_cfg
        if not (lc.buffer or lc.consistency):
            return pred.new_zeros(())
        if self.backend == "rust":
            return self._corr(pred, gt, idx, w)
        from . import reference

        lb, lcons = reference.corridor_loss(pred, gt, idx, lc.corridor_space, lc.sigma, lc.buffer, lc.consistency)
        return (w * (lb + lcons)).mean()

    def _anchor_term(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        lc = self.loss_cfg
        if self.backend == "rust":
            return self._anch(pred, target)
        from . import reference

        return reference.anchor_loss(pred, target, lc.anchor_penalty, lc.anchor_beta).mean()

    def loss(
        self, state: torch.Tensor, task: torch.Tensor, x: torch.Tensor, idx: torch.Tensor, gen: Optional[torch.Generator] = None,
        image: Optional[torch.Tensor] = None,
    ) -> Tuple[torch.Tensor, dict]:
        """state (B, S) normalized, task (B,), x (B, T, D) normalized chunk, idx (B, K) anchors;
        image uint8 (B, V, H, W, 3) for a vision model."""
        lc = self.loss_cfg
        b = x.shape[0]
        a, bb = lc.time_beta
        s = torch.distributions.Beta(torch.tensor(a), torch.tensor(bb)).sample((b,)).to(x) * 0.999 + 0.001
        xi = torch.randn(x.shape, generator=gen, dtype=x.dtype, device=x.device)
        st = s[:, None, None]
        z = (1 - st) * x + st * xi
        ctx, anchors = self.encoder(state, task) if image is None else self.encoder(state, task, image)
        v = self.expert(ctx, z, s)
        l_fm = F.mse_loss(v, xi - x)
        total = l_fm
        logs = {"l_fm": float(l_fm.detach())}
        gt_dp = x[..., DP]
        if self.cfg.anchors != "off" and lc.lambda_dp > 0:
            from .torch_ops import anchor_targets

            space = "increment" if self.cfg.anchors == "delta" else "position"
            target = anchor_targets(gt_dp, idx, space, lc.anchor_target)
            l_dp = self._anchor_term(anchors, target)
            total = total + lc.lambda_dp * l_dp
            logs["l_dp"] = float(l_dp.detach())
        if lc.lambda_corr > 0 and (lc.buffer or lc.consistency):
            x_hat = z - st * v
            l_corr = self._corridor_terms(x_hat[..., DP].contiguous(), gt_dp.contiguous(), idx, (1 - s).detach())
            total = total + lc.lambda_corr * l_corr
            logs["l_corr"] = float(l_corr.detach())
        logs["loss"] = float(total.detach())
        return total, logs

    # -- sampling -------------------------------------------------------------------------------
    @torch.no_grad()
    def sample_normalized(self, state: torch.Tensor, task: torch.Tensor, noise: torch.Tensor, steps: int = 10,
                          image: Optional[torch.Tensor] = None, guide: Optional[Tuple[torch.Tensor, torch.Tensor, Optional[float]]] = None
                          ) -> Tuple[torch.Tensor, torch.Tensor]:
        """Euler from s = 1 to 0 exactly as the Rust sampler: s_i = 1 - i/N, z <- z - v/N.

        ``guide = (y, w, beta)``: real-time chunking's guidance toward the plan ``y`` (normalized,
        like ``z``) with per-element weights ``w`` (the soft mask, broadcast to ``z``), as the Rust
        sampler does (docs/method.md): ``beta = None`` inpaints, setting the guided rows on the flow
        path ``w (1 - s') y + w s' noise + (1 - w)(z - v/N)`` after each step; a float pulls,
        ``z <- z - v/N + min(beta, (1 - tau)/(tau r^2)) / N * w * (y - (z - s v))``."""
        ctx, anchors = self.encoder(state, task) if image is None else self.encoder(state, task, image)
        z = noise.clone()
        dt = torch.tensor(1.0 / steps, dtype=torch.float32)
        one = torch.tensor(1.0, dtype=torch.float32)
        for i in range(steps):
            s_i = torch.full((z.shape[0],), 1.0, dtype=torch.float32) - torch.tensor(float(i), dtype=torch.float32) * dt
            v = self.expert(ctx, z, s_i)
            if guide is None:
                z = z - dt * v
                continue
            y, w, beta = guide
            s = s_i[0]
            if beta is None:
                s_next = one - torch.tensor(float(i + 1), dtype=torch.float32) * dt
                z = w * ((one - s_next) * y + s_next * noise) + (one - w) * (z - dt * v)
            else:
                k = dt * torch.tensor(_corridor.rtc_guidance_weight(float(s), float(beta)), dtype=torch.float32)
                z = z + (-dt * v + k * w * (y - (z - s * v)))
        return z, anchors


class _EnsembleEncoder(nn.Module):
    """The members' encoders on one input: their contexts side by side along the token axis,
    their anchors averaged."""

    def __init__(self, encoders: List[nn.Module]) -> None:
        super().__init__()
        self.members = nn.ModuleList(encoders)

    def forward(self, state: torch.Tensor, task: torch.Tensor, image: Optional[torch.Tensor] = None) -> Tuple[torch.Tensor, torch.Tensor]:
        outs = [m(state, task) if image is None else m(state, task, image) for m in self.members]
        ctx = torch.cat([c for c, _ in outs], dim=1)
        anchors = sum(a for _, a in outs) * (1.0 / len(outs))
        return ctx, anchors


class _EnsembleExpert(nn.Module):
    """The members' flow experts, each on its own part of the context: their velocities averaged."""

    def __init__(self, experts: List[nn.Module], lengths: List[int]) -> None:
        super().__init__()
        self.members = nn.ModuleList(experts)
        self.lengths = list(lengths)

    def forward(self, ctx: torch.Tensor, z: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        parts = torch.split(ctx, self.lengths, dim=1)
        return sum(m(c, z, s) for m, c in zip(self.members, parts)) * (1.0 / len(self.members))


class EnsembleVLA(nn.Module):
    """Several trainings of one model config on one dataset, sampled as one policy: the flow's
    velocity is the members' mean and so are the anchors (docs/method.md, "Ensembles"). It has
    the same ``encoder`` / ``expert`` / ``sample_normalized`` interface as :class:`CorridorVLA`,
    so it exports to the same two-graph bundle contract (the context is the members' contexts
    concatenated, which the runtime reads off the encoder's declared output)."""

    def __init__(self, models: List[CorridorVLA]) -> None:
        super().__init__()
        if len(models) < 2:
            raise ValueError("an ensemble needs at least two models")
        cfg = models[0].cfg
        for i, m in enumerate(models[1:], 2):
            if m.cfg != cfg:
                raise ValueError(f"ensemble member {i} has another model config than member 1: {m.cfg} vs {cfg}")
        self.cfg = cfg
        with torch.no_grad():
            st = torch.zeros(1, sum(cfg.field_widths))
            tk = torch.zeros(1, dtype=torch.int64)
            im = () if cfg.image is None else (torch.zeros(1, cfg.image.views, cfg.image.height, cfg.image.width, 3, dtype=torch.uint8),)
            lengths = [int(m.encoder(st, tk, *im)[0].shape[1]) for m in models]
        self.encoder = _EnsembleEncoder([m.encoder for m in models])
        self.expert = _EnsembleExpert([m.expert for m in models], lengths)

    sample_normalized = CorridorVLA.sample_normalized


def denormalize(z: torch.Tensor, anchors_n: torch.Tensor, action_mean, action_std, anchor_mean, anchor_std):
    am = torch.as_tensor(action_mean, dtype=torch.float32)
    a_s = torch.as_tensor(action_std, dtype=torch.float32)
    acts = z * a_s + am
    acts[..., GRIPPER] = acts[..., GRIPPER].clamp(*GRIPPER_RANGE)
    anc = anchors_n * torch.as_tensor(anchor_std, dtype=torch.float32) + torch.as_tensor(anchor_mean, dtype=torch.float32)
    return acts, anc


def count_params(m: nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())

"""PyTorch adapters over the Rust corridor core.

The extension computes each loss and its analytic gradient in one pass on the CPU. The autograd
Functions here call it in ``forward``, keep the gradient, and in ``backward`` scale it by the
upstream gradient (the losses are per sample, so that is one scalar per sample). Tensors on
another device are moved to the CPU for the call and the results moved back, so a GPU model can
use the loss unchanged (at the cost of one transfer of the (B, T, 3) slice each way).

``pred`` is differentiable; ``gt``, ``target`` and the anchor indices are data and get no
gradient. float32 and float64 run natively; float16/bfloat16 are computed in float32 and the
results cast back. Max and min are subgradients at the arg-max/arg-min, as in the core.
Double backward is not supported (the gradient is not itself differentiable here).
"""

from __future__ import annotations

from typing import Literal, Optional, Tuple, Union

import numpy as np
import torch
from torch import nn
from torch.autograd.function import once_differentiable

from . import _corridor

Space = Literal["increment", "position"]
Reduction = Literal["mean", "sum", "none"]
Indices = Union[torch.Tensor, np.ndarray]

_SPACES = ("increment", "position")
_REDUCTIONS = ("mean", "sum", "none")


def _compute_dtype(x: torch.Tensor, name: str) -> torch.dtype:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.dtype in (torch.float32, torch.float64):
        return x.dtype
    if x.is_floating_point():
        return torch.float32
    raise TypeError(f"{name} must be a floating-point tensor, got {x.dtype}")


def _as_numpy(x: torch.Tensor, dtype: torch.dtype) -> np.ndarray:
    """A numpy view of ``x`` on the CPU in ``dtype``: no copy for a contiguous CPU tensor of that
    dtype (the extension then reads the tensor's own memory)."""
    x = x.detach()
    if x.device.type != "cpu" or x.dtype != dtype:
        x = x.to(device="cpu", dtype=dtype)
    if x.is_neg():
        x = x.resolve_neg()
    # .numpy() of a non-contiguous tensor would also work (the extension copies strided input
    # itself), but one contiguous copy here is as cheap and keeps the extension's fast path.
    return (x if x.is_contiguous() else x.contiguous()).numpy()


def _indices_numpy(anchors: Indices) -> np.ndarray:
    if isinstance(anchors, np.ndarray):
        return anchors
    if not isinstance(anchors, torch.Tensor):
        raise TypeError(f"anchors must be a torch.Tensor or numpy.ndarray, got {type(anchors).__name__}")
    if anchors.is_floating_point() or anchors.is_complex() or anchors.dtype == torch.bool:
        raise TypeError(f"anchors must have an integer dtype (int64, int32), got {anchors.dtype}")
    a = anchors.detach()
    if a.device.type != "cpu":
        a = a.cpu()
    return a.contiguous().numpy()


def _back(a: np.ndarray, like: torch.Tensor) -> torch.Tensor:
    """The extension's output as a tensor on ``like``'s device and dtype (no copy on the CPU)."""
    return torch.from_numpy(a).to(device=like.device, dtype=like.dtype)


def _check_space(space: str) -> None:
    if space not in _SPACES:
        raise ValueError(f"space must be 'increment' or 'position', got {space!r}")


class _SavedGrad:
    """The analytic gradient kept for backward.

    On the CPU it stays a numpy array and backward scales it with numpy: for a (B, T, 3)
    buffer the multiply is microseconds, and torch would hand it to its intra-op thread pool,
    whose barrier costs more than the work (milliseconds when the cores are shared). On another
    device it is moved there once and scaled by torch."""

    def __init__(self, grad: np.ndarray, like: torch.Tensor) -> None:
        self.device, self.dtype = like.device, like.dtype
        self.np = grad if like.device.type == "cpu" else None
        self.t = None if like.device.type == "cpu" else _back(grad, like)

    def scaled(self, go: torch.Tensor, factor: float) -> torch.Tensor:
        """``grad * go`` for a reduced (0-d) or per-sample (B,) upstream gradient ``go``."""
        if self.np is not None:
            if go.dim() == 0:
                up = self.np.dtype.type(float(go) * factor)
            else:
                g = go.detach().to(device="cpu").numpy()
                up = g.reshape((-1,) + (1,) * (self.np.ndim - 1)).astype(self.np.dtype, copy=False)
            return torch.from_numpy(self.np * up).to(dtype=self.dtype)
        up = go * factor if go.dim() == 0 else go.reshape((-1,) + (1,) * (self.t.dim() - 1))
        return self.t * up.to(self.t.dtype)


class CorridorLossFunction(torch.autograd.Function):
    """``(l_buf, l_cons) = f(pred, gt, anchors)``, per sample, differentiable in ``pred``."""

    @staticmethod
    def forward(ctx, pred, gt, anchors, space="increment", sigma=1.0, buffer=True, consistency=True, threads=None):
        dtype = _compute_dtype(pred, "pred")
        _compute_dtype(gt, "gt")
        # gt follows pred's dtype: the extension requires one dtype and gt is data, not a leaf.
        l_buf, l_cons, g_buf, g_cons = _corridor.corridor_loss(
            _as_numpy(pred, dtype),
            _as_numpy(gt, dtype),
            _indices_numpy(anchors),
            None,
            space,
            float(sigma),
            bool(buffer),
            bool(consistency),
            threads,
        )
        ctx.g_buf, ctx.g_cons = _SavedGrad(g_buf, pred), _SavedGrad(g_cons, pred)
        return _back(l_buf, pred), _back(l_cons, pred)

    @staticmethod
    @once_differentiable
    def backward(ctx, go_buf, go_cons):
        grad = None
        if ctx.needs_input_grad[0]:
            grad = (ctx.g_buf.scaled(go_buf, 1.0) + ctx.g_cons.scaled(go_cons, 1.0)).to(device=ctx.g_buf.device)
        return grad, None, None, None, None, None, None, None


class AnchorLossFunction(torch.autograd.Function):
    """``L_dp = f(pred, target)`` per sample, differentiable in ``pred``."""

    @staticmethod
    def forward(ctx, pred, target, penalty="huber", beta=0.01, threads=None):
        dtype = _compute_dtype(pred, "pred")
        _compute_dtype(target, "target")
        loss, grad = _corridor.anchor_loss(_as_numpy(pred, dtype), _as_numpy(target, dtype), penalty, float(beta), threads)
        ctx.grad = _SavedGrad(grad, pred)
        return _back(loss, pred)

    @staticmethod
    @once_differentiable
    def backward(ctx, go):
        grad = ctx.grad.scaled(go, 1.0).to(device=ctx.grad.device) if ctx.needs_input_grad[0] else None
        return grad, None, None, None, None


def corridor_loss_terms(
    pred: torch.Tensor,
    gt: torch.Tensor,
    anchors: Indices,
    space: Space = "increment",
    sigma: float = 1.0,
    buffer: bool = True,
    consistency: bool = True,
    threads: Optional[int] = None,
) -> Tuple[torch.Tensor, torch.Tensor]:
    """Per-sample ``(L_buf, L_cons)``, each (B,), differentiable in ``pred`` (B, T, 3)."""
    return CorridorLossFunction.apply(pred, gt, anchors, space, sigma, buffer, consistency, threads)


def anchor_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    penalty: Literal["huber", "l1"] = "huber",
    beta: float = 0.01,
    threads: Optional[int] = None,
) -> torch.Tensor:
    """Per-sample ``L_dp`` (B,), differentiable in ``pred`` (B, K, 3)."""
    return AnchorLossFunction.apply(pred, target, penalty, beta, threads)


def _reduce_numpy(per_sample: np.ndarray, reduction: str) -> Tuple[np.ndarray, float]:
    """The reduced loss and the factor d(reduced)/d(per_sample_b) (the same for every b)."""
    b = per_sample.shape[0]
    if reduction == "mean":
        # np.mean of an empty batch would warn and give NaN; torch's mean gives NaN too.
        return np.asarray(per_sample.mean() if b else np.nan, dtype=per_sample.dtype), 1.0 / b if b else 0.0
    if reduction == "sum":
        return np.asarray(per_sample.sum(), dtype=per_sample.dtype), 1.0
    return per_sample, 1.0


def _corridor_sum(pred: np.ndarray, gt: np.ndarray, anchors: np.ndarray, w, space, sigma, buffer, consistency, threads):
    """One extension call: per-sample ``L_buf``, ``L_cons`` (numpy, (B,)) and the weighted
    gradient of their sum as a CPU tensor (B, T, 3), written into buffers allocated here (no
    zero fill, no second gradient buffer, no numpy add)."""
    grad = torch.empty(pred.shape, dtype=_TORCH_DTYPE[pred.dtype.type])
    l_buf, l_cons = np.empty(pred.shape[:1], pred.dtype), np.empty(pred.shape[:1], pred.dtype)
    _corridor._corridor_loss_sum_into(
        pred, gt, anchors, w, l_buf, l_cons, grad.numpy(), space, float(sigma), bool(buffer), bool(consistency), threads
    )
    return l_buf, l_cons, grad


_TORCH_DTYPE = {np.float32: torch.float32, np.float64: torch.float64}


class _CorridorLossFused(torch.autograd.Function):
    """``reduce(weights * (L_buf + L_cons))`` in one autograd node: one extension call writes the
    losses and the weighted gradient of their sum, numpy does the (B,) sum and reduction, and
    backward scales that gradient in place and hands it to autograd (which adopts it as
    ``pred.grad`` without a copy). Few torch ops matter here: at training batch sizes each costs
    more than the whole per-sample arithmetic."""

    @staticmethod
    def forward(ctx, pred, gt, anchors, weights, space, sigma, buffer, consistency, reduction, threads):
        dtype = _compute_dtype(pred, "pred")
        _compute_dtype(gt, "gt")
        w = None
        if weights is not None:
            _compute_dtype(weights, "weights")
            w = _as_numpy(weights, dtype)
        ctx.args = (_as_numpy(pred, dtype), _as_numpy(gt, dtype), _indices_numpy(anchors), w, space, sigma, buffer, consistency, threads)
        l_buf, l_cons, grad = _corridor_sum(*ctx.args)
        per = l_buf + l_cons
        out, factor = _reduce_numpy(per if w is None else per * w, reduction)
        ctx.factor, ctx.grad, ctx.device, ctx.dtype = factor, grad, pred.device, pred.dtype
        # d(out)/d(weights_b) = per_b (times the reduction factor).
        ctx.per = _SavedGrad(per, weights) if weights is not None else None
        return _back(out, pred)

    @staticmethod
    @once_differentiable
    def backward(ctx, go):
        g_pred = None
        if ctx.needs_input_grad[0]:
            grad, ctx.grad = ctx.grad, None
            if grad is None:  # a second backward through a retained graph: the first one took it
                grad = _corridor_sum(*ctx.args)[2]
            g = grad.numpy()
            if go.dim() == 0:
                up = float(go) * ctx.factor
                if up != 1.0:
                    np.multiply(g, g.dtype.type(up), out=g)
            else:
                np.multiply(g, go.detach().to(device="cpu").numpy().reshape(-1, 1, 1).astype(g.dtype, copy=False), out=g)
            del g
            g_pred = grad.to(device=ctx.device, dtype=ctx.dtype)
        g_w = None
        if ctx.needs_input_grad[3]:
            g_w = ctx.per.scaled(go, ctx.factor).reshape(-1).to(device=ctx.per.device)
        return g_pred, None, None, g_w, None, None, None, None, None, None


class _AnchorLossFused(torch.autograd.Function):
    """``reduce(L_dp)`` in one autograd node (see :class:`_CorridorLossFused`)."""

    @staticmethod
    def forward(ctx, pred, target, penalty, beta, reduction, threads):
        dtype = _compute_dtype(pred, "pred")
        _compute_dtype(target, "target")
        loss, grad = _corridor.anchor_loss(_as_numpy(pred, dtype), _as_numpy(target, dtype), penalty, beta, threads)
        out, factor = _reduce_numpy(loss, reduction)
        ctx.factor, ctx.grad = factor, _SavedGrad(grad, pred)
        return _back(out, pred)

    @staticmethod
    @once_differentiable
    def backward(ctx, go):
        g = ctx.grad.scaled(go, ctx.factor).to(device=ctx.grad.device) if ctx.needs_input_grad[0] else None
        return g, None, None, None, None, None


class CorridorLoss(nn.Module):
    """``weights * (L_buf + L_cons)``, reduced over the batch.

    forward(pred (B, T, 3), gt (B, T, 3), anchors (B, K), weights=None (B,)): ``weights`` is the
    per-sample factor of ``L_corr``, typically ``w(s) = 1 - s`` of the flow-matching noise level
    (it may itself require grad). ``reduction``: "mean" (default), "sum" or "none" (per sample).
    For the two terms separately, use :func:`corridor_loss_terms`.
    """

    def __init__(
        self,
        space: Space = "increment",
        sigma: float = 1.0,
        buffer: bool = True,
        consistency: bool = True,
        reduction: Reduction = "mean",
        threads: Optional[int] = None,
    ) -> None:
        super().__init__()
        _check_space(space)
        if not (np.isfinite(sigma) and sigma >= 0):
            raise ValueError(f"sigma must be finite and >= 0, got {sigma}")
        if reduction not in _REDUCTIONS:
            raise ValueError(f"reduction must be 'mean', 'sum' or 'none', got {reduction!r}")
        self.space, self.sigma, self.buffer, self.consistency = space, float(sigma), bool(buffer), bool(consistency)
        self.reduction, self.threads = reduction, threads

    def forward(self, pred: torch.Tensor, gt: torch.Tensor, anchors: Indices, weights: Optional[torch.Tensor] = None) -> torch.Tensor:
        return _CorridorLossFused.apply(
            pred, gt, anchors, weights, self.space, self.sigma, self.buffer, self.consistency, self.reduction, self.threads
        )

    def extra_repr(self) -> str:
        return (
            f"space={self.space!r}, sigma={self.sigma}, buffer={self.buffer}, "
            f"consistency={self.consistency}, reduction={self.reduction!r}"
        )


class AnchorLoss(nn.Module):
    """``L_dp = (1/K) sum_k rho(|pred_k - target_k|)`` per sample, reduced over the batch.

    forward(pred (B, K, 3), target (B, K, 3)). ``penalty``: "huber" (PyTorch SmoothL1 convention,
    transition ``beta`` in metres) or "l1".
    """

    def __init__(
        self,
        penalty: Literal["huber", "l1"] = "huber",
        beta: float = 0.01,
        reduction: Reduction = "mean",
        threads: Optional[int] = None,
    ) -> None:
        super().__init__()
        if penalty not in ("huber", "l1"):
            raise ValueError(f"penalty must be 'huber' or 'l1', got {penalty!r}")
        if penalty == "huber" and not (np.isfinite(beta) and beta > 0):
            raise ValueError(f"beta must be finite and > 0, got {beta}")
        if reduction not in _REDUCTIONS:
            raise ValueError(f"reduction must be 'mean', 'sum' or 'none', got {reduction!r}")
        self.penalty, self.beta, self.reduction, self.threads = penalty, float(beta), reduction, threads

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return _AnchorLossFused.apply(pred, target, self.penalty, self.beta, self.reduction, self.threads)

    def extra_repr(self) -> str:
        return f"penalty={self.penalty!r}, beta={self.beta}, reduction={self.reduction!r}"


def select_anchors(
    dp: torch.Tensor,
    k: int,
    mode: Literal["rdp", "uniform"] = "rdp",
    epsilon: float = _corridor.DEFAULT_RDP_EPSILON,
    threads: Optional[int] = None,
) -> Tuple[torch.Tensor, torch.Tensor]:
    """Ground-truth anchors of ``dp`` (B, T, 3): ``(indices (B, K) int64, max_error (B,))`` on dp's device."""
    dtype = _compute_dtype(dp, "dp")
    idx, err = _corridor.select_anchors(_as_numpy(dp, dtype), k, mode, float(epsilon), threads)
    return torch.from_numpy(idx).to(dp.device), _back(err, dp)


def corridor_width(
    dp: torch.Tensor,
    gt: torch.Tensor,
    anchors: Indices,
    space: Space = "increment",
    sigma: float = 1.0,
    threads: Optional[int] = None,
) -> torch.Tensor:
    """delta (B,) of ``dp`` against ``gt``'s anchor polyline (not differentiable; for metrics)."""
    dtype = _compute_dtype(dp, "dp")
    _compute_dtype(gt, "gt")
    w = _corridor.corridor_width(_as_numpy(dp, dtype), _as_numpy(gt, dtype), _indices_numpy(anchors), space, float(sigma), threads)
    return _back(w, dp)


def anchor_targets(dp: torch.Tensor, anchors: torch.Tensor, space: Space = "increment", target: str = "step") -> torch.Tensor:
    """The anchor targets (B, K, 3) of ``dp`` (B, T, 3) at ``anchors`` (B, K): the increments
    ``dp[tau_k]`` (``target = "step"``, the paper's choice), the mean increment over the segment
    ``(tau_{k-1}, tau_k]`` (``"segment_mean"``, tau_{-1} = -1; docs/method.md, "Anchor
    targets"), or, for the position ablation, the cumulative positions ``P[tau_k]``. Plain torch
    indexing, so it is differentiable and stays on the device."""
    _check_space(space)
    if target not in ("step", "segment_mean"):
        raise ValueError(f"anchor target must be 'step' or 'segment_mean', got {target!r}")
    idx = anchors.to(device=dp.device, dtype=torch.int64)
    g = idx[..., None].expand(-1, -1, 3)
    if space != "increment":
        return dp.cumsum(dim=1).gather(1, g)
    if target == "step":
        return dp.gather(1, g)
    c = dp.cumsum(dim=1).gather(1, g)
    prev_c = torch.cat([torch.zeros_like(c[:, :1]), c[:, :-1]], dim=1)
    prev_i = torch.cat([torch.full_like(idx[:, :1], -1), idx[:, :-1]], dim=1)
    n = (idx - prev_i).clamp(min=1).to(dp.dtype)[..., None]
    return (c - prev_c) / n

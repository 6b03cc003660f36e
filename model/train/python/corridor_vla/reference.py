"""Plain numpy / PyTorch implementations of the corridor formulas (docs/method.md).

These are the reference the tests hold the Rust extension to, and readable documentation of
what it computes. They are written for clarity, not speed (the benchmark uses them as the
baseline). Conventions match the core (``corridor/src/loss.rs``):

- anchors are 0-based step indices ``i = tau - 1``, strictly increasing, the last one ``T - 1``;
- anchor selection works on the cumulative points ``P_0 = 0, P_1, ..., P_T`` (step ``i`` ends at
  point ``i + 1``); RDP(eps) prunes, a DP picks the K anchors minimising the worst distance of
  the points to the segment spanning them; ties go to the earliest ``tau_{K-1}``, then
  ``tau_{K-2}``, ...;
- ``delta = sigma * max_tau dist(point_tau, polyline)``; increment space: points ``dp_tau``,
  polyline through ``gt[anchors]``; position space: points ``P~_tau``, polyline
  ``0, P[anchors]``;
- ``L_buf = relu(delta(pred) - delta(gt))`` (no 1/K sum_k factor), ``L_cons = sum_j w_j
  |C(pred)_j - C(gt)_j|^2`` at the anchors with ``w = 2 tau / (T (T + 1))``;
- ``L_dp = mean_k rho(|pred_k - target_k|)``, Huber in PyTorch's SmoothL1 convention.

The selection (``corridor_sdk.anchors``, the SDK's numpy port, re-exported here) reproduces the
core's floating-point operations in the same order, so its indices and errors agree exactly, not
just approximately.
"""

from __future__ import annotations

import itertools
from typing import Tuple

import numpy as np

# The anchor selection in numpy is the SDK's (re-exported here: the reference the tests hold the
# extension to).
from corridor_sdk.anchors import TIE_RTOL, cumulative_points, polyline_error, rdp_keep, select_anchors, select_anchors_one, span_cost

__all__ = ["TIE_RTOL", "cumulative_points", "polyline_error", "rdp_keep", "select_anchors", "select_anchors_one", "span_cost",
           "brute_force_anchors", "point_polyline_d2", "anchor_polyline", "corridor_width", "corridor_loss", "anchor_loss"]


def brute_force_anchors(dp: np.ndarray, k: int) -> Tuple[np.ndarray, float]:
    """The global minimax optimum by enumeration (small T only), with the core's tie rule:
    among the selections within ``TIE_RTOL * (opt + extent)`` of the optimum the smallest
    ``tau_{K-1}``, then ``tau_{K-2}``, ..."""
    t = len(dp)
    alls = [(polyline_error(dp, head + (t - 1,)), head + (t - 1,)) for head in itertools.combinations(range(t - 1), k - 1)]
    opt = min(e for e, _ in alls)
    extent = float(np.linalg.norm(np.cumsum(dp, axis=0), axis=1).max())
    bound = opt + TIE_RTOL * (opt + extent)
    sel = min((s for e, s in alls if e <= bound), key=lambda s: tuple(reversed(s)))
    return np.array(sel, dtype=np.int64), opt


# ------------------------------------------------------------------------------------------
# Width and losses (torch, differentiable by autograd)
# ------------------------------------------------------------------------------------------


def _torch():
    import torch

    return torch


def _safe_sqrt(x):
    """sqrt with gradient 0 at 0 (the core's subgradient on the polyline), not inf."""
    torch = _torch()
    pos = x > 0
    return torch.where(pos, torch.where(pos, x, torch.ones_like(x)).sqrt(), torch.zeros_like(x))


def point_polyline_d2(points, verts):
    """Squared distance (B, N) of ``points`` (B, N, 3) to the polyline through ``verts`` (B, V, 3)."""
    if verts.shape[1] == 1:
        return ((points - verts) ** 2).sum(-1)
    a = verts[:, :-1]  # (B, S, 3)
    ab = verts[:, 1:] - a
    l2 = (ab * ab).sum(-1)  # (B, S)
    inv = _pos_inv(l2)
    ap = points[:, :, None, :] - a[:, None]  # (B, N, S, 3)
    t = ((ap * ab[:, None]).sum(-1) * inv[:, None]).clamp(0.0, 1.0)
    c = a[:, None] + ab[:, None] * t[..., None]
    d2 = ((points[:, :, None, :] - c) ** 2).sum(-1)  # (B, N, S)
    return d2.min(dim=-1).values


def _pos_inv(l2):
    torch = _torch()
    pos = l2 > 0
    return torch.where(pos, 1.0 / torch.where(pos, l2, torch.ones_like(l2)), torch.zeros_like(l2))


def _gather(x, anchors):
    torch = _torch()
    return x.gather(1, anchors.to(torch.int64)[..., None].expand(-1, -1, 3))


def anchor_polyline(gt, anchors, space: str = "increment"):
    """Vertices of the ground-truth anchor polyline: ``gt[anchors]`` (B, K, 3) in increment
    space, ``0, P[anchors]`` (B, K + 1, 3) in position space."""
    torch = _torch()
    if space == "increment":
        return _gather(gt, anchors)
    if space == "position":
        p = _gather(gt.cumsum(dim=1), anchors)
        return torch.cat([torch.zeros_like(p[:, :1]), p], dim=1)
    raise ValueError(f"space must be 'increment' or 'position', got {space!r}")


def corridor_width(dp, gt, anchors, space: str = "increment", sigma: float = 1.0):
    """delta (B,) of ``dp`` (B, T, 3) against the anchor polyline of ``gt`` at ``anchors`` (B, K)."""
    verts = anchor_polyline(gt, anchors, space)
    pts = dp if space == "increment" else dp.cumsum(dim=1)
    return sigma * _safe_sqrt(point_polyline_d2(pts, verts).max(dim=1).values)


def corridor_loss(pred, gt, anchors, space: str = "increment", sigma: float = 1.0, buffer: bool = True, consistency: bool = True):
    """Per-sample ``(L_buf, L_cons)`` (B,) each; gradients by autograd (``gt`` is treated as data)."""
    torch = _torch()
    gt = gt.detach()
    b, t, _ = pred.shape
    zero = pred.new_zeros(b) + 0.0 * pred.sum()  # zeros that are still part of the graph
    if buffer:
        l_buf = torch.relu(corridor_width(pred, gt, anchors, space, sigma) - corridor_width(gt, gt, anchors, space, sigma))
    else:
        l_buf = zero
    if consistency:
        diff = _gather((pred - gt).cumsum(dim=1), anchors)  # (B, K, 3)
        tau = anchors.to(pred.dtype) + 1.0
        w = 2.0 * tau / (t * (t + 1.0))
        l_cons = (w * (diff * diff).sum(-1)).sum(-1)
    else:
        l_cons = zero
    return l_buf, l_cons


def anchor_loss(pred, target, penalty: str = "huber", beta: float = 0.01):
    """Per-sample ``L_dp`` (B,) of ``pred`` (B, K, 3) against ``target`` (B, K, 3)."""
    torch = _torch()
    d = pred - target.detach()
    r2 = (d * d).sum(-1)
    r = _safe_sqrt(r2)
    if penalty == "huber":
        rho = torch.where(r < beta, 0.5 * r2 / beta, r - 0.5 * beta)
    elif penalty == "l1":
        rho = r
    else:
        raise ValueError(f"penalty must be 'huber' or 'l1', got {penalty!r}")
    return rho.mean(dim=-1)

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

The selection reference reproduces the core's floating-point operations in the same order, so
its indices and errors agree exactly, not just approximately.
"""

from __future__ import annotations

import itertools
from typing import Tuple

import numpy as np

# ------------------------------------------------------------------------------------------
# Anchor selection (numpy)
# ------------------------------------------------------------------------------------------


def cumulative_points(dp: np.ndarray) -> np.ndarray:
    """``P_0 = 0, P_1, ..., P_T`` (T + 1, 3) of one chunk's displacements (T, 3), in float64."""
    dp = np.asarray(dp, dtype=np.float64)
    return np.concatenate([np.zeros((1, 3)), np.cumsum(dp, axis=0)], axis=0)


def span_cost(pts: np.ndarray, lo: int, hi: int) -> float:
    """Worst distance of the points strictly between ``lo`` and ``hi`` to the segment
    ``pts[lo] -> pts[hi]`` (each component expression in the core's order, for exact agreement)."""
    if hi - lo < 2:
        return 0.0
    a = pts[lo]
    ab = pts[hi] - a
    l2 = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2]
    inv = 1.0 / l2 if l2 > 0.0 else 0.0
    p = pts[lo + 1 : hi]
    ap = p - a
    t = np.clip((ap[:, 0] * ab[0] + ap[:, 1] * ab[1] + ap[:, 2] * ab[2]) * inv, 0.0, 1.0)
    c = a + ab * t[:, None]
    e = p - c
    d2 = e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1] + e[:, 2] * e[:, 2]
    return float(np.sqrt(max(0.0, float(d2.max()))))


def polyline_error(dp: np.ndarray, anchors) -> float:
    """The selection objective: worst span cost of the polyline ``0, P[a_1 + 1], ..., P[a_K + 1]``."""
    pts = cumulative_points(dp)
    lo, worst = 0, 0.0
    for a in anchors:
        hi = int(a) + 1
        worst = max(worst, span_cost(pts, lo, hi))
        lo = hi
    return worst


def rdp_keep(pts: np.ndarray, epsilon: float) -> np.ndarray:
    """Ramer-Douglas-Peucker on ``pts`` (T + 1, 3): a boolean mask of the kept points."""
    n = len(pts) - 1
    keep = np.zeros(n + 1, dtype=bool)
    keep[0] = keep[n] = True
    stack = [(0, n)] if n >= 2 else []
    while stack:
        lo, hi = stack.pop()
        a = pts[lo]
        ab = pts[hi] - a
        l2 = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2]
        inv = 1.0 / l2 if l2 > 0.0 else 0.0
        p = pts[lo + 1 : hi]
        ap = p - a
        t = np.clip((ap[:, 0] * ab[0] + ap[:, 1] * ab[1] + ap[:, 2] * ab[2]) * inv, 0.0, 1.0)
        e = p - (a + ab * t[:, None])
        d2 = e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1] + e[:, 2] * e[:, 2]
        j = int(np.argmax(d2))  # first maximum, like the core
        if np.sqrt(d2[j]) > epsilon:
            at = lo + 1 + j
            keep[at] = True
            if at - lo >= 2:
                stack.append((lo, at))
            if hi - at >= 2:
                stack.append((at, hi))
    return keep


# corridor::anchors::TIE_RTOL: errors within this relative tolerance count as equal.
TIE_RTOL = 1e-9


def _minimax(pts: np.ndarray, nodes: np.ndarray, k: int) -> Tuple[np.ndarray, float]:
    """DP over candidate ``nodes`` (point indices, nodes[0] = 0, nodes[-1] = T) picking k >= 1."""
    m = len(nodes) - 1
    cost = np.zeros((m + 1, m + 1))
    for a in range(m):
        for b in range(a + 1, m + 1):
            cost[a, b] = span_cost(pts, int(nodes[a]), int(nodes[b]))
    f = np.full((k + 1, m + 1), np.inf)
    f[1, 1:] = cost[0, 1:]
    for j in range(2, k + 1):
        for b in range(j, m + 1):
            f[j, b] = min(max(f[j - 1, a], cost[a, b]) for a in range(j - 1, b))
    opt = f[k, m]
    # Ties under the core's relative tolerance (corridor::anchors::TIE_RTOL).
    extent = max((float(np.linalg.norm(pts[n])) for n in range(1, int(nodes[m]) + 1)), default=0.0)
    bound = opt + TIE_RTOL * (opt + extent)
    idx = np.zeros(k, dtype=np.int64)
    cur = m
    for j in range(k, 1, -1):
        idx[j - 1] = nodes[cur] - 1
        pick = j - 1
        for a in range(j - 1, cur):
            if f[j - 1, a] <= bound and cost[a, cur] <= bound:
                pick = a
                break
        cur = pick
    idx[0] = nodes[cur] - 1
    err = max(span_cost(pts, int(lo), int(hi)) for lo, hi in zip(np.concatenate([[0], idx[:-1] + 1]), idx + 1))
    return idx, float(err)


def select_anchors_one(dp: np.ndarray, k: int, mode: str = "rdp", epsilon: float = 1e-3) -> Tuple[np.ndarray, float]:
    """Anchors (K,) int64 and the achieved worst-case error of one chunk ``dp`` (T, 3)."""
    t = len(dp)
    if not 1 <= k <= t:
        raise ValueError(f"need 1 <= k <= T, got k = {k}, T = {t}")
    if mode == "uniform":
        idx = np.array([(2 * kk * t + k) // (2 * k) - 1 for kk in range(1, k + 1)], dtype=np.int64)
        return idx, polyline_error(dp, idx)
    if mode != "rdp":
        raise ValueError(f"mode must be 'rdp' or 'uniform', got {mode!r}")
    pts = cumulative_points(dp)
    keep = rdp_keep(pts, epsilon)
    cand = np.flatnonzero(keep[1:]) + 1
    if len(cand) < k:
        cand = np.arange(1, t + 1)
    return _minimax(pts, np.concatenate([[0], cand]), k)


def select_anchors(dp: np.ndarray, k: int, mode: str = "rdp", epsilon: float = 1e-3) -> Tuple[np.ndarray, np.ndarray]:
    """Batched :func:`select_anchors_one`: ``(indices (B, K) int64, max_error (B,) float64)``."""
    dp = np.asarray(dp)
    out = [select_anchors_one(c, k, mode, epsilon) for c in dp]
    if not out:
        return np.zeros((0, k), dtype=np.int64), np.zeros(0)
    return np.stack([o[0] for o in out]), np.array([o[1] for o in out])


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

"""Chunk smoothing: a Gaussian kernel along the chunk's steps on the motion columns (dpos, drot,
planned dp), not the gripper; the numpy twin of the Rust policy's ``model/src/smooth.rs``
(docs/method.md, "Chunk smoothing"). The export check and ``test_serve.py`` hold the two to 1e-4."""

from __future__ import annotations

import math

import numpy as np

from .wire import DP, DPOS, DROT

SIGMA_MAX = 10.0
COLS = list(range(DPOS.start, DPOS.stop)) + list(range(DROT.start, DROT.stop)) + list(range(DP.start, DP.stop))


def check_sigma(sigma: float) -> float:
    """``sigma`` as a float; ValueError unless finite in [0, SIGMA_MAX] (the manifest's range)."""
    s = float(sigma)
    if not (math.isfinite(s) and 0.0 <= s <= SIGMA_MAX):
        raise ValueError(f"smooth_sigma {sigma} not in [0, {SIGMA_MAX}] steps")
    return s


def weights(t: int, sigma: float) -> np.ndarray:
    """(t, t) row-normalized weights: exp(-(i-j)^2 / (2 sigma^2)) for |i - j| <= ceil(3 sigma)."""
    r = math.ceil(3.0 * sigma)
    i = np.arange(t, dtype=np.float64)
    u = (i[:, None] - i[None, :]) / sigma
    w = np.where(np.abs(i[:, None] - i[None, :]) <= r, np.exp(-0.5 * u * u), 0.0)
    return w / w.sum(axis=1, keepdims=True)


def smooth_chunk(acts: np.ndarray, sigma: float) -> np.ndarray:
    """``acts`` (T, D >= 10) with the motion columns filtered (computed in float64, returned in
    the input's dtype); unchanged for sigma = 0."""
    if sigma <= 0.0:
        return acts
    out = acts.copy()
    out[:, COLS] = (weights(acts.shape[0], sigma) @ acts[:, COLS].astype(np.float64)).astype(acts.dtype)
    return out

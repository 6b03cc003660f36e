"""Shared fixtures: random chunks shaped like the training data (smooth Δp of a few mm per
step plus noise), so the anchor DP and the width arg-max see realistic geometry."""

import numpy as np
import pytest


def random_chunks(rng: np.random.Generator, b: int, t: int, scale: float = 1e-3) -> np.ndarray:
    """(B, T, 3) float64 displacements: a random-walk velocity (smooth curves) plus jitter."""
    vel = np.cumsum(rng.normal(size=(b, t, 3)), axis=1) * (scale / np.sqrt(t))
    return vel + rng.normal(size=(b, t, 3)) * (0.1 * scale)


def perturb(rng: np.random.Generator, gt: np.ndarray, rel: float = 0.3) -> np.ndarray:
    """A "prediction" near gt: gt plus noise of `rel` times gt's typical magnitude."""
    return gt + rng.normal(size=gt.shape) * (rel * np.abs(gt).mean())


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20240611)

"""Type stubs for the compiled extension ``corridor_vla._corridor`` (model/train/src/lib.rs)."""

from typing import Literal

import numpy as np
import numpy.typing as npt

_Float = np.float32 | np.float64
_FloatArray = npt.NDArray[np.float32] | npt.NDArray[np.float64]
_IndexArray = (
    npt.NDArray[np.int64] | npt.NDArray[np.int32] | npt.NDArray[np.uint64] | npt.NDArray[np.uint32] | npt.NDArray[np.uint16]
)

T_MAX: int
"""Largest chunk length T the core accepts."""
K_MAX: int
"""Largest anchor count K the core accepts."""
__version__: str

def select_anchors(
    dp: _FloatArray,
    k: int,
    mode: Literal["rdp", "uniform"] = "rdp",
    epsilon: float = 1e-3,
    threads: int | None = None,
) -> tuple[npt.NDArray[np.int64], _FloatArray]:
    """Ground-truth anchors of each chunk.

    dp: (B, T, 3) per-step displacements. Returns ``indices`` (B, K) int64, 0-based, strictly
    increasing, the last one T - 1, and ``max_error`` (B,) in dp's dtype: the worst distance of
    the cumulative trajectory to the anchor polyline. ``mode="rdp"``: RDP with ``epsilon``
    prunes, DP minimax selects (epsilon = 0: global optimum); ``"uniform"``: round(k T / K).
    Raises ValueError/TypeError naming the argument on bad shapes, dtypes, NaN or parameters.
    """

def corridor_width(
    dp: _FloatArray,
    gt: _FloatArray,
    anchors: _IndexArray,
    space: Literal["increment", "position"] = "increment",
    sigma: float = 1.0,
    threads: int | None = None,
) -> _FloatArray:
    """delta (B,) of each chunk of ``dp`` (B, T, 3) against the polyline through ``gt``'s anchors."""

def corridor_loss(
    pred: _FloatArray,
    gt: _FloatArray,
    anchors: _IndexArray,
    weights: _FloatArray | None = None,
    space: Literal["increment", "position"] = "increment",
    sigma: float = 1.0,
    buffer: bool = True,
    consistency: bool = True,
    threads: int | None = None,
) -> tuple[_FloatArray, _FloatArray, _FloatArray, _FloatArray]:
    """Per-sample corridor terms and their gradients with respect to ``pred``.

    pred, gt: (B, T, 3) predicted / ground-truth displacements (same dtype); anchors: (B, K)
    ground-truth anchor indices. Returns ``(l_buf (B,), l_cons (B,), grad_buf (B, T, 3),
    grad_cons (B, T, 3))``. ``weights`` (B,), e.g. w(s) = 1 - s, scales the gradients (not the
    losses). A term that is off returns zeros.
    """

def anchor_loss(
    pred: _FloatArray,
    target: _FloatArray,
    penalty: Literal["huber", "l1"] = "huber",
    beta: float = 0.01,
    threads: int | None = None,
) -> tuple[_FloatArray, _FloatArray]:
    """Per-sample L_dp = (1/K) sum_k rho(|pred_k - target_k|) (B,) and its gradient (B, K, 3)."""

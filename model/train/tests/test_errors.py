"""Bad input raises TypeError/ValueError whose message names the offending argument."""

import numpy as np
import pytest

import corridor_vla as cv

B, T, K = 4, 50, 3


@pytest.fixture
def good():
    rng = np.random.default_rng(1)
    gt = np.cumsum(rng.normal(size=(B, T, 3)), axis=1) * 1e-4
    pred = gt + rng.normal(size=gt.shape) * 1e-4
    idx, _ = cv.select_anchors(gt, K)
    return pred, gt, idx


def with_value(a, at, v):
    a = a.copy()
    a[at] = v
    return a


SELECT_CASES = [
    (dict(dp=[[[0.0, 0.0, 0.0]]]), TypeError, r"dp must be a numpy.ndarray, got list"),
    (dict(dp=np.zeros((B, T, 3), dtype=np.int64)), TypeError, r"dp must have dtype float32 or float64, got int64"),
    (dict(dp=np.zeros((B, T, 3), dtype=np.float16)), TypeError, r"dp must have dtype float32 or float64"),
    (dict(dp=np.zeros((B, T))), ValueError, r"dp must have shape \(B, T, 3\), got \[4, 50\]"),
    (dict(dp=np.zeros((B, T, 2))), ValueError, r"dp must have shape \(B, T, 3\)"),
    (dict(dp=np.zeros((B, 0, 3))), ValueError, r"dp: chunk length T = 0 is not in 1..=64"),
    (dict(dp=np.zeros((B, 65, 3))), ValueError, r"dp: chunk length T = 65"),
    (dict(k=0), ValueError, r"k: anchor count K = 0"),
    (dict(k=-2), ValueError, r"k must be >= 1, got -2"),
    (dict(k=9), ValueError, r"k: anchor count K = 9 is not in 1..=8"),
    (dict(dp=np.zeros((B, 2, 3))), ValueError, r"k = 3 anchors exceed the chunk length T = 2 of dp"),
    (dict(mode="dp"), ValueError, r"mode must be 'rdp' or 'uniform', got \"dp\""),
    (dict(epsilon=-1.0), ValueError, r"epsilon must be finite and >= 0, got -1"),
    (dict(epsilon=float("nan")), ValueError, r"epsilon must be finite"),
    (dict(dp=with_value(np.zeros((B, T, 3)), (2, 7, 1), np.nan)), ValueError, r"dp\[2, 7, 1\] is not finite \(NaN\)"),
    (dict(dp=with_value(np.zeros((B, T, 3), np.float32), (3, 0, 2), np.inf)), ValueError, r"dp\[3, 0, 2\] is not finite \(inf\)"),
    (dict(threads=0), ValueError, r"threads must be >= 1"),
]


@pytest.mark.parametrize("override,exc,match", SELECT_CASES)
def test_select_anchors_rejects(override, exc, match):
    kw = dict(dp=np.zeros((B, T, 3)), k=K)
    kw.update(override)
    with pytest.raises(exc, match=match):
        cv.select_anchors(**kw)


def loss_cases():
    z = np.zeros((B, T, 3))
    idx = np.tile(np.array([10, 30, 49]), (B, 1))
    return [
        (dict(pred=z.tolist()), TypeError, r"pred must be a numpy.ndarray, got list"),
        (dict(gt=z.astype(np.float32)), TypeError, r"gt must have dtype float64 \(the dtype of pred\), got float32"),
        (dict(gt=z[:, :-1]), ValueError, r"gt must have the shape of pred \[4, 50, 3\], got \[4, 49, 3\]"),
        (dict(pred=z[..., :2], gt=z[..., :2]), ValueError, r"pred must have shape \(B, T, 3\)"),
        (dict(anchors=idx[:-1]), ValueError, r"anchors must have shape \(B, K\) with B = 4, got \[3, 3\]"),
        (dict(anchors=idx[:, :, None]), ValueError, r"anchors must have shape \(B, K\)"),
        (dict(anchors=idx.astype(np.float64)), TypeError, r"anchors must have an integer dtype .* got float64"),
        (dict(anchors=idx.astype(np.int8)), TypeError, r"anchors must have an integer dtype .* got int8"),
        (dict(anchors=np.zeros((B, 0), np.int64)), ValueError, r"anchors: anchor count K = 0"),
        (dict(anchors=np.tile(np.arange(9), (B, 1))), ValueError, r"anchors: anchor count K = 9"),
        (dict(anchors=with_value(idx, (1, 0), -1)), ValueError, r"anchors\[1, 0\] = -1 is negative"),
        (dict(anchors=with_value(idx, (2, 2), 50)), ValueError, r"anchors\[2, 2\] = 50 is out of range for T = 50"),
        (dict(anchors=with_value(idx, (3, 1), 10)), ValueError, r"anchors\[3, 1\] = 10 is not greater than the previous anchor \(10\)"),
        (dict(anchors=with_value(idx, (0, 1), -5).astype(np.int32)), ValueError, r"anchors\[0, 1\] = -5 is negative"),
        (dict(pred=with_value(z, (1, 4, 0), np.nan)), ValueError, r"pred\[1, 4, 0\] is not finite \(NaN\)"),
        (dict(gt=with_value(z, (2, 9, 2), -np.inf)), ValueError, r"gt\[2, 9, 2\] is not finite \(-inf\)"),
        (dict(weights=np.ones(B + 1)), ValueError, r"weights must have shape \(B,\) with B = 4, got \[5\]"),
        (dict(weights=np.ones(B, np.float32)), TypeError, r"weights must have dtype float64 \(the dtype of pred\)"),
        (dict(weights=with_value(np.ones(B), 2, np.nan)), ValueError, r"weights\[2\] is not finite"),
        (dict(weights=[1.0] * B), TypeError, r"weights must be a numpy.ndarray"),
        (dict(space="pos"), ValueError, r"space must be 'increment' or 'position', got \"pos\""),
        (dict(sigma=-1.0), ValueError, r"sigma must be finite and >= 0, got -1"),
        (dict(sigma=float("inf")), ValueError, r"sigma must be finite"),
        (dict(threads=-3), ValueError, r"threads must be >= 1"),
    ]


@pytest.mark.parametrize("override,exc,match", loss_cases())
def test_corridor_loss_rejects(override, exc, match):
    z = np.zeros((B, T, 3))
    kw = dict(pred=z, gt=z, anchors=np.tile(np.array([10, 30, 49]), (B, 1)))
    kw.update(override)
    with pytest.raises(exc, match=match):
        cv.corridor_loss(**kw)


@pytest.mark.parametrize("override,exc,match", [c for c in loss_cases() if "weights" not in c[0]])
def test_corridor_width_rejects(override, exc, match):
    z = np.zeros((B, T, 3))
    kw = dict(dp=z, gt=z, anchors=np.tile(np.array([10, 30, 49]), (B, 1)))
    if "pred" in override:
        override = dict(override)
        override["dp"] = override.pop("pred")
        match = match.replace("pred", "dp")
    kw.update(override)
    with pytest.raises(exc, match=match.replace("of pred", "of dp")):
        cv.corridor_width(**kw)


ANCHOR_CASES = [
    (dict(pred=np.zeros((B, K))), ValueError, r"pred must have shape \(B, K, 3\)"),
    (dict(target=np.zeros((B, K + 1, 3))), ValueError, r"target must have the shape of pred \[4, 3, 3\], got \[4, 4, 3\]"),
    (dict(target=np.zeros((B, K, 3), np.float32)), TypeError, r"target must have dtype float64 \(the dtype of pred\)"),
    (dict(pred=np.zeros((B, 9, 3)), target=np.zeros((B, 9, 3))), ValueError, r"pred: anchor count K = 9"),
    (dict(penalty="l2"), ValueError, r"penalty must be 'huber' or 'l1', got \"l2\""),
    (dict(beta=0.0), ValueError, r"beta must be finite and > 0, got 0"),
    (dict(target=with_value(np.zeros((B, K, 3)), (3, 2, 1), np.nan)), ValueError, r"target\[3, 2, 1\] is not finite"),
    (dict(pred=with_value(np.zeros((B, K, 3)), (0, 1, 1), np.inf)), ValueError, r"pred\[0, 1, 1\] is not finite"),
]


@pytest.mark.parametrize("override,exc,match", ANCHOR_CASES)
def test_anchor_loss_rejects(override, exc, match):
    kw = dict(pred=np.zeros((B, K, 3)), target=np.zeros((B, K, 3)))
    kw.update(override)
    with pytest.raises(exc, match=match):
        cv.anchor_loss(**kw)


def test_l1_accepts_any_beta():
    loss, _ = cv.anchor_loss(np.zeros((1, 1, 3)), np.ones((1, 1, 3)), penalty="l1", beta=0.0)
    assert loss[0] == pytest.approx(np.sqrt(3.0))


def test_torch_adapter_rejects_bad_tensors(good):
    torch = pytest.importorskip("torch")
    pred, gt, idx = good
    p, g, a = torch.tensor(pred), torch.tensor(gt), torch.tensor(idx)
    with pytest.raises(TypeError, match=r"pred must be a floating-point tensor, got torch.int64"):
        cv.CorridorLoss()(p.long(), g, a)
    with pytest.raises(TypeError, match=r"pred must be a torch.Tensor, got ndarray"):
        cv.CorridorLoss()(pred, g, a)
    with pytest.raises(TypeError, match=r"anchors must have an integer dtype"):
        cv.CorridorLoss()(p, g, a.double())
    with pytest.raises(ValueError, match=r"anchors\[1, 0\] = -1 is negative"):
        a2 = a.clone()
        a2[1, 0] = -1
        cv.CorridorLoss()(p, g, a2)
    with pytest.raises(ValueError, match=r"pred\[0, 3, 1\] is not finite"):
        p2 = p.clone()
        p2[0, 3, 1] = float("nan")
        cv.CorridorLoss()(p2, g, a)
    with pytest.raises(ValueError, match=r"space must be"):
        cv.CorridorLoss(space="pos")
    with pytest.raises(ValueError, match=r"reduction must be"):
        cv.CorridorLoss(reduction="avg")
    with pytest.raises(ValueError, match=r"beta must be"):
        cv.AnchorLoss(beta=-1.0)

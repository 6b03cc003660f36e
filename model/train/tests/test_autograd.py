"""The PyTorch adapters: gradcheck (float64), modules, reductions, dtypes and devices."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import corridor_vla as cv  # noqa: E402
from corridor_vla import reference as ref  # noqa: E402
from corridor_vla import torch_ops as ops  # noqa: E402
from corridor_vla.wire import D_MIN, DP  # noqa: E402

from conftest import perturb, random_chunks  # noqa: E402


def unit_scale_batch(rng, b=4, t=12, k=3):
    # Metre-scale data so gradcheck's finite-difference step (1e-6) is tiny against the gaps
    # between competing arg-max points / segments: the loss is smooth around the test point.
    gt = random_chunks(rng, b, t, scale=1.0)
    idx, _ = cv.select_anchors(gt, k, epsilon=0.0)
    pred = perturb(rng, gt, rel=0.5)
    return torch.tensor(pred, requires_grad=True), torch.tensor(gt), torch.tensor(idx)


@pytest.mark.parametrize("space", ["increment", "position"])
@pytest.mark.parametrize("sigma", [1.0, 0.7])
def test_gradcheck_corridor_terms(rng, space, sigma):
    pred, gt, idx = unit_scale_batch(rng)
    l_buf, _ = ops.corridor_loss_terms(pred, gt, idx, space, sigma)
    assert (l_buf > 0).all(), "every sample should exercise the active L_buf branch"
    fn = lambda p: ops.corridor_loss_terms(p, gt, idx, space, sigma)  # noqa: E731
    assert torch.autograd.gradcheck(fn, (pred,), eps=1e-6, atol=1e-7, rtol=1e-5)


@pytest.mark.parametrize("penalty", ["huber", "l1"])
def test_gradcheck_anchor_loss(rng, penalty):
    target = torch.tensor(rng.normal(size=(5, 3, 3)))
    # Residual norms on both sides of beta = 0.5 so both Huber branches are checked.
    pred = (target + torch.tensor(rng.normal(size=(5, 3, 3))) * 0.4).requires_grad_()
    fn = lambda p: ops.anchor_loss(p, target, penalty, 0.5)  # noqa: E731
    assert torch.autograd.gradcheck(fn, (pred,), eps=1e-6, atol=1e-7, rtol=1e-5)


def test_module_mean_weighted_matches_reference(rng):
    gt = random_chunks(rng, 32, 50)
    idx, _ = cv.select_anchors(gt, 3)
    pred = torch.tensor(perturb(rng, gt), requires_grad=True)
    gt_t, idx_t = torch.tensor(gt), torch.tensor(idx)
    s = torch.rand(32, dtype=torch.float64)
    w = (1.0 - s).requires_grad_()
    loss = cv.CorridorLoss()(pred, gt_t, idx_t, weights=w)
    loss.backward()
    p2 = pred.detach().clone().requires_grad_()
    w2 = w.detach().clone().requires_grad_()
    l_buf, l_cons = ref.corridor_loss(p2, gt_t, idx_t)
    want = (w2 * (l_buf + l_cons)).mean()
    want.backward()
    torch.testing.assert_close(loss, want, rtol=1e-10, atol=0)
    torch.testing.assert_close(pred.grad, p2.grad, rtol=1e-8, atol=1e-15)
    torch.testing.assert_close(w.grad, w2.grad, rtol=1e-8, atol=1e-15)


@pytest.mark.parametrize("reduction", ["mean", "sum", "none"])
def test_reductions(rng, reduction):
    gt = random_chunks(rng, 8, 50)
    idx, _ = cv.select_anchors(gt, 3)
    pred = torch.tensor(perturb(rng, gt))
    per = cv.CorridorLoss(reduction="none")(pred, torch.tensor(gt), idx)
    assert per.shape == (8,)
    got = cv.CorridorLoss(reduction=reduction)(pred, torch.tensor(gt), idx)
    want = {"mean": per.mean(), "sum": per.sum(), "none": per}[reduction]
    torch.testing.assert_close(got, want)
    a = cv.AnchorLoss(reduction=reduction)(pred[:, :3], torch.tensor(gt[:, :3]))
    assert a.shape == (() if reduction != "none" else (8,))


def test_anchor_loss_module_matches_reference(rng):
    target = torch.tensor(rng.normal(size=(64, 3, 3)) * 1e-2)
    pred = (target + torch.randn(64, 3, 3, dtype=torch.float64) * 1e-2).requires_grad_()
    m = cv.AnchorLoss(beta=0.01)
    m(pred, target).backward()
    p2 = pred.detach().clone().requires_grad_()
    ref.anchor_loss(p2, target, "huber", 0.01).mean().backward()
    torch.testing.assert_close(pred.grad, p2.grad, rtol=1e-8, atol=1e-15)


def test_float32_and_half_tensors(rng):
    gt = random_chunks(rng, 16, 50)
    idx, _ = cv.select_anchors(gt, 3)
    pred64 = perturb(rng, gt)
    for dt in (torch.float32, torch.bfloat16, torch.float16):
        pred = torch.tensor(pred64, dtype=dt, requires_grad=True)
        loss = cv.CorridorLoss()(pred, torch.tensor(gt, dtype=dt), torch.tensor(idx))
        assert loss.dtype == dt
        loss.backward()
        assert pred.grad.dtype == dt and torch.isfinite(pred.grad.float()).all()


def test_grad_flows_through_slices_of_a_larger_chunk(rng):
    # The typical use: the Δp fields of an extended chunk (B, T, D), a non-contiguous slice.
    gt = random_chunks(rng, 8, 50)
    idx, _ = cv.select_anchors(gt, 3)
    ext = torch.zeros(8, 50, D_MIN, dtype=torch.float64)
    ext[..., DP] = torch.tensor(perturb(rng, gt))
    ext.requires_grad_()
    cv.CorridorLoss()(ext[..., DP], torch.tensor(gt), idx).backward()
    p = ext.detach()[..., DP].clone().requires_grad_()
    cv.CorridorLoss()(p, torch.tensor(gt), idx).backward()
    assert not ext.grad[..., : DP.start].any()
    torch.testing.assert_close(ext.grad[..., DP], p.grad)


def test_select_anchors_and_targets_on_tensors(rng):
    gt = random_chunks(rng, 8, 50)
    idx, err = ops.select_anchors(torch.tensor(gt), 3)
    want_idx, want_err = cv.select_anchors(gt, 3)
    assert idx.dtype == torch.int64
    np.testing.assert_array_equal(idx.numpy(), want_idx)
    np.testing.assert_array_equal(err.numpy(), want_err)
    tg = ops.anchor_targets(torch.tensor(gt), idx)
    np.testing.assert_array_equal(tg.numpy(), np.take_along_axis(gt, want_idx[..., None], axis=1))
    tp = ops.anchor_targets(torch.tensor(gt), idx, space="position")
    np.testing.assert_allclose(tp.numpy(), np.take_along_axis(np.cumsum(gt, 1), want_idx[..., None], axis=1))
    w = ops.corridor_width(torch.tensor(gt), torch.tensor(gt), idx)
    np.testing.assert_array_equal(w.numpy(), cv.corridor_width(gt, gt, want_idx))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_round_trip(rng):
    gt = random_chunks(rng, 8, 50)
    idx, _ = cv.select_anchors(gt, 3)
    pred = torch.tensor(perturb(rng, gt), device="cuda", requires_grad=True)
    loss = cv.CorridorLoss()(pred, torch.tensor(gt, device="cuda"), torch.tensor(idx, device="cuda"))
    loss.backward()
    assert loss.device.type == "cuda" and pred.grad.device.type == "cuda"


@pytest.mark.parametrize("reduction", ["mean", "sum", "none"])
@pytest.mark.parametrize("space", ["increment", "position"])
def test_gradcheck_modules_with_weights(rng, reduction, space):
    pred, gt, idx = unit_scale_batch(rng)
    w = torch.rand(pred.shape[0], dtype=torch.float64, requires_grad=True)
    m = cv.CorridorLoss(space=space, reduction=reduction)
    assert torch.autograd.gradcheck(lambda p, w: m(p, gt, idx, weights=w), (pred, w), eps=1e-6, atol=1e-7, rtol=1e-5)
    target = torch.tensor(rng.normal(size=(5, 3, 3)))
    ap = (target + torch.tensor(rng.normal(size=(5, 3, 3))) * 0.4).requires_grad_()
    am = cv.AnchorLoss(beta=0.5, reduction=reduction)
    assert torch.autograd.gradcheck(lambda p: am(p, target), (ap,), eps=1e-6, atol=1e-7, rtol=1e-5)

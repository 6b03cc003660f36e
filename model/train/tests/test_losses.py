"""Extension vs the plain PyTorch reference: values and gradients of the width and losses."""

import itertools

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import corridor_vla as cv  # noqa: E402
from corridor_vla import reference as ref  # noqa: E402

from conftest import perturb, random_chunks  # noqa: E402

RTOL = 1e-5


def close(got, want, what):
    """Relative agreement at 1e-5 of the batch's scale (a per-element relative test is
    meaningless for entries that are zero, e.g. gradients away from the arg-max)."""
    got, want = np.asarray(got), np.asarray(want)
    scale = max(np.abs(want).max(), 1e-300)
    err = np.abs(got - want).max() / scale
    assert err <= RTOL, f"{what}: max relative difference {err:.3g}"


def reference_terms(pred, gt, idx, **kw):
    p = torch.tensor(pred, requires_grad=True)
    l_buf, l_cons = ref.corridor_loss(p, torch.tensor(gt), torch.tensor(idx), **kw)
    (g_buf,) = torch.autograd.grad(l_buf.sum(), p, retain_graph=True, allow_unused=True)
    (g_cons,) = torch.autograd.grad(l_cons.sum(), p, allow_unused=True)
    g_buf = np.zeros_like(pred) if g_buf is None else g_buf.numpy()
    g_cons = np.zeros_like(pred) if g_cons is None else g_cons.numpy()
    return l_buf.detach().numpy(), l_cons.detach().numpy(), g_buf, g_cons


CONFIGS = list(itertools.product(["increment", "position"], [1.0, 0.5, 2.5], [(True, True), (True, False), (False, True)]))


@pytest.mark.parametrize("space,sigma,terms", CONFIGS)
@pytest.mark.parametrize("t,k", [(50, 3), (50, 1), (17, 5), (64, 8), (3, 3)])
def test_corridor_loss_matches_reference(rng, space, sigma, terms, t, k):
    buffer, consistency = terms
    gt = random_chunks(rng, 96, t)
    idx, _ = cv.select_anchors(gt, k)
    pred = perturb(rng, gt)
    kw = dict(space=space, sigma=sigma, buffer=buffer, consistency=consistency)
    got = cv.corridor_loss(pred, gt, idx, **kw)
    want = reference_terms(pred, gt, idx, **kw)
    for g, w, name in zip(got, want, ["l_buf", "l_cons", "grad_buf", "grad_cons"]):
        assert g.dtype == np.float64
        close(g, w, name)
    if buffer:
        assert (got[0] > 0).mean() > 0.3, "test data should exercise the active branch of L_buf"
    else:
        assert not got[0].any() and not got[2].any()
    if not consistency:
        assert not got[1].any() and not got[3].any()


@pytest.mark.parametrize("space", ["increment", "position"])
def test_corridor_width_matches_reference(rng, space):
    gt = random_chunks(rng, 128, 50)
    idx, _ = cv.select_anchors(gt, 4)
    pred = perturb(rng, gt)
    got = cv.corridor_width(pred, gt, idx, space=space, sigma=1.7)
    want = ref.corridor_width(torch.tensor(pred), torch.tensor(gt), torch.tensor(idx), space, 1.7).numpy()
    close(got, want, "delta")
    # delta(gt) of gt against its own anchors: zero at the anchors, positive elsewhere.
    self_w = cv.corridor_width(gt, gt, idx, space=space)
    assert (self_w >= 0).all()


def test_weights_scale_gradients_not_losses(rng):
    gt = random_chunks(rng, 64, 50)
    idx, _ = cv.select_anchors(gt, 3)
    pred = perturb(rng, gt)
    w = rng.uniform(0.0, 1.0, size=64)
    plain = cv.corridor_loss(pred, gt, idx)
    weighted = cv.corridor_loss(pred, gt, idx, weights=w)
    np.testing.assert_array_equal(plain[0], weighted[0])
    np.testing.assert_array_equal(plain[1], weighted[1])
    np.testing.assert_allclose(weighted[2], plain[2] * w[:, None, None], rtol=1e-15)
    np.testing.assert_allclose(weighted[3], plain[3] * w[:, None, None], rtol=1e-15)


@pytest.mark.parametrize("penalty,beta", [("huber", 0.01), ("huber", 1e-4), ("huber", 1.0), ("l1", 0.01)])
@pytest.mark.parametrize("k", [1, 3, 8])
def test_anchor_loss_matches_reference(rng, penalty, beta, k):
    target = rng.normal(size=(128, k, 3)) * 3e-3
    pred = target + rng.normal(size=target.shape) * 3e-3
    loss, grad = cv.anchor_loss(pred, target, penalty=penalty, beta=beta)
    p = torch.tensor(pred, requires_grad=True)
    want = ref.anchor_loss(p, torch.tensor(target), penalty, beta)
    (want_g,) = torch.autograd.grad(want.sum(), p)
    close(loss, want.detach().numpy(), "loss")
    close(grad, want_g.numpy(), "grad")
    # Huber in PyTorch's SmoothL1 convention: per-anchor rho equals SmoothL1 on the norm.
    if penalty == "huber":
        r = torch.linalg.vector_norm(torch.tensor(pred - target), dim=-1)
        sl1 = torch.nn.functional.smooth_l1_loss(r, torch.zeros_like(r), beta=beta, reduction="none").mean(-1)
        close(loss, sl1.numpy(), "smooth_l1")


def test_float32_agrees_with_float64(rng):
    gt = random_chunks(rng, 64, 50)
    idx, _ = cv.select_anchors(gt, 3)
    pred = perturb(rng, gt)
    f64 = cv.corridor_loss(pred, gt, idx)
    f32 = cv.corridor_loss(pred.astype(np.float32), gt.astype(np.float32), idx.astype(np.int32))
    for a, b in zip(f32, f64):
        assert a.dtype == np.float32
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-6 * np.abs(b).max())


def test_threads_and_layout_do_not_change_results(rng):
    gt = random_chunks(rng, 515, 50)
    idx, _ = cv.select_anchors(gt, 3)
    pred = perturb(rng, gt)
    one = cv.corridor_loss(pred, gt, idx, threads=1)
    variants = [
        cv.corridor_loss(pred, gt, idx, threads=2),
        cv.corridor_loss(pred, gt, idx, threads=9),
        cv.corridor_loss(np.asfortranarray(pred), np.asfortranarray(gt), np.asfortranarray(idx)),
        cv.corridor_loss(np.repeat(pred, 2, axis=0)[::2], gt, idx.astype(np.uint16)),
    ]
    for v in variants:
        for a, b in zip(one, v):
            np.testing.assert_array_equal(a, b)


def test_empty_batch():
    out = cv.corridor_loss(np.zeros((0, 50, 3)), np.zeros((0, 50, 3)), np.zeros((0, 3), dtype=np.int64))
    assert [o.shape for o in out] == [(0,), (0,), (0, 50, 3), (0, 50, 3)]

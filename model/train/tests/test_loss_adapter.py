"""The CorridorLoss adapter's single-call path (`_corridor_loss_sum_into`): the same numbers as the
two-gradient `corridor_loss` it replaced, written into the caller's buffers, and the autograd
node's in-place backward (including a second backward through a retained graph)."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import corridor_vla as cv  # noqa: E402
from corridor_vla import _corridor  # noqa: E402

from conftest import perturb, random_chunks  # noqa: E402


def batch(rng, b=37, t=50, k=3, dtype=np.float64):
    gt = random_chunks(rng, b, t)
    idx, _ = cv.select_anchors(gt, k)
    return perturb(rng, gt).astype(dtype), gt.astype(dtype), idx


def sum_into(pred, gt, idx, w=None, space="increment", sigma=1.0, buffer=True, consistency=True, threads=None):
    b = pred.shape[0]
    lb, lc, g = np.empty(b, pred.dtype), np.empty(b, pred.dtype), np.empty(pred.shape, pred.dtype)
    _corridor._corridor_loss_sum_into(pred, gt, idx, w, lb, lc, g, space, sigma, buffer, consistency, threads)
    return lb, lc, g


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("space", ["increment", "position"])
@pytest.mark.parametrize("terms", [(True, True), (True, False), (False, True)])
def test_sum_into_is_the_sum_of_the_two_gradients(rng, dtype, space, terms):
    pred, gt, idx = batch(rng, dtype=dtype)
    w = rng.uniform(-0.5, 1.0, size=pred.shape[0]).astype(dtype)
    kw = dict(space=space, sigma=1.3, buffer=terms[0], consistency=terms[1])
    for weights in (None, w):
        l_buf, l_cons, g_buf, g_cons = cv.corridor_loss(pred, gt, idx, weights=weights, **kw)
        lb, lc, g = sum_into(pred, gt, idx, weights, **kw)
        np.testing.assert_array_equal(lb, l_buf)
        np.testing.assert_array_equal(lc, l_cons)
        np.testing.assert_array_equal(g, g_buf + g_cons)


def test_sum_into_threads_do_not_change_results(rng):
    pred, gt, idx = batch(rng, b=301)
    one = sum_into(pred, gt, idx, threads=1)
    for n in (2, 3, 7):
        for a, b in zip(one, sum_into(pred, gt, idx, threads=n)):
            np.testing.assert_array_equal(a, b)


def test_sum_into_checks_its_buffers(rng):
    pred, gt, idx = batch(rng, b=4)
    b = pred.shape[0]
    good = lambda: [np.empty(b), np.empty(b), np.empty(pred.shape)]  # noqa: E731
    cases = [
        (0, np.empty(b, np.float32), TypeError, "l_buf must have dtype float64"),
        (1, np.empty(b + 1), ValueError, "l_cons must have shape"),
        (2, np.empty(pred.shape)[:, ::-1], ValueError, "grad must be C-contiguous"),
    ]
    for pos, bad, exc, match in cases:
        outs = good()
        outs[pos] = bad
        with pytest.raises(exc, match=match):
            _corridor._corridor_loss_sum_into(pred, gt, idx, None, *outs, "increment", 1.0, True, True, None)
    ro = np.empty(pred.shape)
    ro.setflags(write=False)
    with pytest.raises(ValueError, match="grad"):
        _corridor._corridor_loss_sum_into(pred, gt, idx, None, np.empty(b), np.empty(b), ro, "increment", 1.0, True, True, None)
    with pytest.raises(ValueError, match="pred must be C-contiguous"):
        _corridor._corridor_loss_sum_into(np.asfortranarray(pred), gt, idx, None, *good(), "increment", 1.0, True, True, None)
    # errors still name the argument and the sample
    bad = pred.copy()
    bad[2, 5, 1] = np.nan
    with pytest.raises(ValueError, match=r"pred\[2, 5, 1\] is not finite"):
        _corridor._corridor_loss_sum_into(bad, gt, idx, None, *good(), "increment", 1.0, True, True, None)


@pytest.mark.parametrize("reduction", ["mean", "sum", "none"])
def test_module_gradient_is_the_scaled_sum(rng, reduction):
    pred_np, gt_np, idx = batch(rng)
    w = torch.tensor(rng.uniform(0, 1, size=pred_np.shape[0]))
    pred = torch.tensor(pred_np, requires_grad=True)
    m = cv.CorridorLoss(reduction=reduction)
    out = m(pred, torch.tensor(gt_np), idx, weights=w)
    go = torch.tensor(0.7) if reduction != "none" else torch.tensor(rng.uniform(-1, 1, size=pred_np.shape[0]))
    out.backward(go)
    _, _, g_buf, g_cons = cv.corridor_loss(pred_np, gt_np, idx, weights=w.numpy())
    factor = 1.0 / pred_np.shape[0] if reduction == "mean" else 1.0
    up = float(go) * factor if go.dim() == 0 else go.numpy()[:, None, None]
    np.testing.assert_array_equal(pred.grad.numpy(), (g_buf + g_cons) * up)


def test_second_backward_through_a_retained_graph(rng):
    pred_np, gt_np, idx = batch(rng)
    pred = torch.tensor(pred_np, requires_grad=True)
    loss = cv.CorridorLoss()(pred, torch.tensor(gt_np), idx)
    loss.backward(retain_graph=True)
    first = pred.grad.clone()
    loss.backward(retain_graph=True)
    torch.testing.assert_close(pred.grad, 2 * first, rtol=1e-15, atol=0)
    loss.backward()
    torch.testing.assert_close(pred.grad, 3 * first, rtol=1e-15, atol=0)


def test_gradient_is_adopted_not_copied(rng, monkeypatch):
    # backward scales the extension's buffer in place and autograd keeps it as pred.grad
    from corridor_vla import torch_ops

    seen = []
    real = torch_ops._corridor_sum

    def spy(*args):
        out = real(*args)
        seen.append(out[2].data_ptr())
        return out

    monkeypatch.setattr(torch_ops, "_corridor_sum", spy)
    pred_np, gt_np, idx = batch(rng, dtype=np.float32)
    pred = torch.tensor(pred_np, requires_grad=True)
    cv.CorridorLoss()(pred, torch.tensor(gt_np), idx).backward()
    assert pred.grad.dtype == torch.float32
    assert seen == [pred.grad.data_ptr()]


def test_split_reports_the_lowest_failing_sample(rng):
    pred, gt, idx = batch(rng, b=300)
    pred[250, 3, 0] = np.inf
    pred[77, 9, 2] = np.nan
    for threads in (2, 5):
        with pytest.raises(ValueError, match=r"pred\[77, 9, 2\] is not finite"):
            sum_into(pred, gt, idx, threads=threads)
        with pytest.raises(ValueError, match=r"pred\[77, 9, 2\] is not finite"):
            cv.corridor_loss(pred, gt, idx, threads=threads)


def test_concurrent_callers_share_the_helpers(rng):
    # several Python threads (the GIL released) calling at once: each result as if alone
    from concurrent.futures import ThreadPoolExecutor

    data = [batch(rng, b=int(rng.integers(40, 200))) for _ in range(6)]
    want = [sum_into(*d, threads=1) for d in data]
    with ThreadPoolExecutor(4) as ex:
        got = list(ex.map(lambda d: sum_into(*d, threads=2), data * 3))
    for g, w in zip(got, want * 3):
        for a, b in zip(g, w):
            np.testing.assert_array_equal(a, b)

#!/usr/bin/env python3
"""Benchmarks (not tests) of the corridor_vla extension, printed as one JSON line.

1. Loss forward + backward on one CPU batch (B = 256, T = 50, K = 3): the Rust loss through the
   PyTorch adapter (`CorridorLoss`, `AnchorLoss`) against the plain PyTorch reference of the same
   formulas (`corridor_vla.reference`), both from a leaf tensor to its `.grad`. Beside them, the
   extension alone (numpy in and out) and an autograd node that computes nothing (the floor
   under any custom loss node: the reference's time over it bounds the adapter's ratio).
2. Anchor labelling of a whole synthetic dataset (20,000 chunks, RDP eps = 1e-3 + DP minimax):
   one `select_anchors` call against the pure numpy implementation (`reference.select_anchors`,
   the same algorithm chunk by chunk, vectorised within each span). The labels are compared.

Both sides use the same cores: torch its intra-op pool, the extension its scoped threads.
Timings are medians over interleaved rounds, so load from other processes hits both sides alike.

    .venv/bin/python model/train/bench.py [--chunks 20000] [--rounds 7] [--iters 30]
"""

import argparse
import json
import os
import platform
import statistics
import time

import numpy as np
import torch

import corridor_vla as cv
from corridor_vla import reference as ref
from corridor_vla import wire


def synthetic_chunks(rng: np.random.Generator, b: int, t: int, scale: float = 1e-3) -> np.ndarray:
    """(B, T, 3) Δp chunks: a random-walk velocity (smooth curves, mm per step) plus jitter."""
    vel = np.cumsum(rng.normal(size=(b, t, 3)), axis=1) * (scale / np.sqrt(t))
    return vel + rng.normal(size=(b, t, 3)) * (0.1 * scale)


def per_call_seconds(fns: dict, rounds: int, iters: int) -> dict:
    """Median over `rounds` of the mean time of `iters` calls, for each fn, rounds interleaved."""
    for f in fns.values():  # warm-up (allocator, thread pools, first-call dispatch)
        for _ in range(3):
            f()
    samples = {name: [] for name in fns}
    for _ in range(rounds):
        for name, f in fns.items():
            t0 = time.perf_counter()
            for _ in range(iters):
                f()
            samples[name].append((time.perf_counter() - t0) / iters)
    return {name: statistics.median(v) for name, v in samples.items()}


def loss_bench(rng, dtype, b, t, k, rounds, iters, threads=None):
    gt_np = synthetic_chunks(rng, b, t)
    idx_np, _ = cv.select_anchors(gt_np, k)
    pred_np = gt_np + rng.normal(size=gt_np.shape) * 3e-4
    gt, idx = torch.tensor(gt_np, dtype=dtype), torch.tensor(idx_np)
    pred_rust = torch.tensor(pred_np, dtype=dtype, requires_grad=True)
    pred_ref = torch.tensor(pred_np, dtype=dtype, requires_grad=True)
    corr = cv.CorridorLoss(threads=threads)
    tgt = torch.tensor(np.take_along_axis(gt_np, idx_np[..., None], axis=1), dtype=dtype)
    a_rust = torch.tensor(np.take_along_axis(pred_np, idx_np[..., None], axis=1), dtype=dtype, requires_grad=True)
    a_ref = a_rust.detach().clone().requires_grad_()
    anch = cv.AnchorLoss(beta=0.01, threads=threads)

    def rust_corridor():
        pred_rust.grad = None
        corr(pred_rust, gt, idx).backward()

    def ref_corridor():
        pred_ref.grad = None
        l_buf, l_cons = ref.corridor_loss(pred_ref, gt, idx)
        (l_buf + l_cons).mean().backward()

    pred_np_t, gt_np_t = pred_rust.detach().numpy(), gt.numpy()

    def rust_raw():
        # The extension alone (numpy in and out, no autograd): the floor under the adapter.
        cv.corridor_loss(pred_np_t, gt_np_t, idx_np, threads=threads)

    pred_floor = pred_rust.detach().clone().requires_grad_()
    shape, fdtype = tuple(pred_rust.shape), pred_rust.dtype

    class _Floor(torch.autograd.Function):
        """An autograd node that computes nothing: forward returns a zero, backward a new
        uninitialised gradient (which autograd adopts as `.grad` without a copy, as it does the
        adapter's). Its time is what any custom loss node costs before its arithmetic."""

        @staticmethod
        def forward(ctx, x):
            return x.new_zeros(())

        @staticmethod
        def backward(ctx, go):
            return torch.empty(shape, dtype=fdtype)

    def floor():
        pred_floor.grad = None
        _Floor.apply(pred_floor).backward()

    def rust_anchor():
        a_rust.grad = None
        anch(a_rust, tgt).backward()

    def ref_anchor():
        a_ref.grad = None
        ref.anchor_loss(a_ref, tgt, "huber", 0.01).mean().backward()

    # Same numbers before timing them (float32 reference rounds differently: loose check).
    rust_corridor(), ref_corridor(), rust_anchor(), ref_anchor()
    tol = 1e-9 if dtype == torch.float64 else 1e-3
    agree = bool(
        torch.allclose(pred_rust.grad, pred_ref.grad, rtol=tol, atol=tol * float(pred_ref.grad.abs().max()))
        and torch.allclose(a_rust.grad, a_ref.grad, rtol=tol, atol=tol * float(a_ref.grad.abs().max()))
    )
    s = per_call_seconds(
        {
            "rust_corridor": rust_corridor,
            "ref_corridor": ref_corridor,
            "rust_raw": rust_raw,
            "floor": floor,
            "rust_anchor": rust_anchor,
            "ref_anchor": ref_anchor,
        },
        rounds,
        iters,
    )
    return {
        "dtype": str(dtype).replace("torch.", ""),
        "threads": "default" if threads is None else threads,
        "gradients_agree": agree,
        "corridor_rust_adapter_us": round(s["rust_corridor"] * 1e6, 1),
        "corridor_torch_reference_us": round(s["ref_corridor"] * 1e6, 1),
        "corridor_ratio": round(s["ref_corridor"] / s["rust_corridor"], 1),
        "corridor_extension_only_us": round(s["rust_raw"] * 1e6, 1),
        # The do-nothing autograd node: the reference over it bounds the ratio of any adapter.
        "autograd_node_floor_us": round(s["floor"] * 1e6, 1),
        "corridor_ratio_bound_at_floor": round(s["ref_corridor"] / s["floor"], 1),
        "anchor_rust_adapter_us": round(s["rust_anchor"] * 1e6, 1),
        "anchor_torch_reference_us": round(s["ref_anchor"] * 1e6, 1),
        "anchor_ratio": round(s["ref_anchor"] / s["rust_anchor"], 1),
    }


def labelling_bench(rng, n, t, k, eps, rounds):
    dp = synthetic_chunks(rng, n, t)
    rust_s, rust1_s = [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        idx, err = cv.select_anchors(dp, k, epsilon=eps)
        rust_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        cv.select_anchors(dp, k, epsilon=eps, threads=1)
        rust1_s.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    ridx, rerr = ref.select_anchors(dp, k, epsilon=eps)
    numpy_s = time.perf_counter() - t0
    rust = statistics.median(rust_s)
    return {
        "chunks": n,
        "epsilon": eps,
        "labels_equal": bool(np.array_equal(idx, ridx) and np.array_equal(err, rerr)),
        "rust_s": round(rust, 4),
        "numpy_s": round(numpy_s, 2),
        "rust_1thread_s": round(statistics.median(rust1_s), 4),
        "rust_us_per_chunk": round(rust / n * 1e6, 2),
        "ratio": round(numpy_s / rust, 1),
        "ratio_1thread": round(numpy_s / statistics.median(rust1_s), 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--anchors", type=int, default=3)
    ap.add_argument("--chunks", type=int, default=20000)
    ap.add_argument("--epsilon", type=float, default=wire.DEFAULT_RDP_EPSILON)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--iters", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    out = {
        "bench": "corridor_vla",
        "B": a.batch,
        "T": a.steps,
        "K": a.anchors,
        "cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "loadavg_1min_at_start": round(os.getloadavg()[0], 2),
    }
    # Default threading on both sides (torch's intra-op pool, the extension's automatic split),
    # then one thread each, then two each: on a small or shared machine torch's thread-pool
    # barriers can dominate its timings, and the single-thread figure isolates the arithmetic.
    default_threads = torch.get_num_threads()
    out["loss_f32"] = loss_bench(rng, torch.float32, a.batch, a.steps, a.anchors, a.rounds, a.iters)
    out["loss_f64"] = loss_bench(rng, torch.float64, a.batch, a.steps, a.anchors, a.rounds, a.iters)
    torch.set_num_threads(1)
    out["loss_f32_1thread"] = loss_bench(rng, torch.float32, a.batch, a.steps, a.anchors, a.rounds, a.iters, threads=1)
    # Two threads on both sides, explicitly (torch's pool at 2, the extension split in two).
    torch.set_num_threads(2)
    out["loss_f32_2threads"] = loss_bench(rng, torch.float32, a.batch, a.steps, a.anchors, a.rounds, a.iters, threads=2)
    torch.set_num_threads(default_threads)
    out["labelling"] = labelling_bench(rng, a.chunks, a.steps, a.anchors, a.epsilon, a.rounds)
    print(json.dumps(out))


if __name__ == "__main__":
    main()

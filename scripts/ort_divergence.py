#!/usr/bin/env python3
"""Which ONNX Runtime operator gives other bits on another CPU: dump every node's output, compare.

A policy bundle's graphs run on the same seeded inputs; `dump` writes every intermediate tensor
(in the graph's topological order) to an .npz, `compare` names the first node whose output
differs between two dumps and by how much. Run `dump` on two machines, or on this one natively
and under an emulated CPU without AVX-512 (docs/reproducibility.md):

    python scripts/ort_divergence.py dump --bundle model/bundles/takeover-r0 --out native.npz
    qemu-x86_64 -cpu Haswell $(which python) scripts/ort_divergence.py dump ... --out avx2.npz
    python scripts/ort_divergence.py compare native.npz avx2.npz

`--opt` picks ONNX Runtime's graph optimization level (the product's sessions use `extended`:
`all` adds the NCHWc layout, whose convolutions give other bits on another CPU). With `--final-only` only the graph outputs are dumped, so the optimizer may fuse as it
does in the product; without it every node output is a graph output, which keeps most fusions
from happening and maps the difference to one operator.

Needs `onnx`, `onnxruntime` and numpy (the onnxruntime wheel `make setup` downloads to
.native/wheels is the library the Rust side loads).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

GRAPHS = ("encoder", "expert")
OPT_LEVELS = ("disable", "basic", "extended", "all")


def _inputs(graph, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Seeded inputs of the graph's declared shapes (a dynamic dimension is 1)."""
    import onnx

    feeds = {}
    for i in graph.input:
        t = i.type.tensor_type
        shape = [d.dim_value if d.dim_value > 0 else 1 for d in t.shape.dim]
        if t.elem_type == onnx.TensorProto.FLOAT:
            feeds[i.name] = rng.standard_normal(shape).astype(np.float32)
        elif t.elem_type == onnx.TensorProto.UINT8:
            feeds[i.name] = rng.integers(0, 256, size=shape, dtype=np.uint8)
        elif t.elem_type == onnx.TensorProto.INT64:
            feeds[i.name] = rng.integers(0, 3, size=shape, dtype=np.int64)
        else:
            raise SystemExit(f"input {i.name}: element type {t.elem_type} is not handled")
    return feeds


def _session(model_bytes: bytes, opt: str):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.graph_optimization_level = {
        "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
        "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
        "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
        "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
    }[opt]
    return ort.InferenceSession(model_bytes, so, providers=["CPUExecutionProvider"])


def dump(bundle: Path, out: Path, opt: str, final_only: bool, seed: int, draws: int) -> None:
    import onnx

    arrays: dict[str, np.ndarray] = {}
    for g in GRAPHS:
        model = onnx.load(str(bundle / f"{g}.onnx"))
        names = [o.name for o in model.graph.output]
        if not final_only:
            inferred = onnx.shape_inference.infer_shapes(model)
            known = {v.name: v for v in list(inferred.graph.value_info) + list(inferred.graph.output)}
            names, untyped = [], []
            for node in model.graph.node:
                for o in node.output:
                    if o and node.op_type != "Constant":
                        (names if o in known else untyped).append(o)
            if untyped:
                print(f"{g}: {len(untyped)} node outputs have no inferred type and are not dumped: {untyped[:5]}", file=sys.stderr)
            del model.graph.output[:]
            model.graph.output.extend(known[n] for n in names)
        sess = _session(model.SerializeToString(), opt)
        rng = np.random.default_rng(seed)
        for d in range(draws):
            feeds = _inputs(model.graph, rng)
            arrays.update({f"{g}/{d}/{k}": v for k, v in feeds.items()})
            for n, v in zip(names, sess.run(names, feeds)):
                arrays[f"{g}/{d}/{n}"] = np.asarray(v)
    arrays["meta/final_only"] = np.array(final_only)
    np.savez(out, **arrays)
    print(f"wrote {out}: {len(arrays) - 1} tensors ({opt}, {'outputs only' if final_only else 'every node'})")


def isolate(bundle: Path, ref: Path, out: Path) -> None:
    """Every operator alone, on the inputs it saw in the reference dump: a difference between two
    such dumps is that operator's own, whatever happened upstream."""
    import onnx
    from onnx import helper

    r = np.load(ref)
    arrays: dict[str, np.ndarray] = {}
    ran, skipped = 0, []
    for g in GRAPHS:
        model = onnx.load(str(bundle / f"{g}.onnx"))
        inits = {i.name: i for i in model.graph.initializer}
        consts = {o: n for n in model.graph.node if n.op_type == "Constant" for o in n.output}
        for node in model.graph.node:
            if node.op_type == "Constant":
                continue
            key = lambda n: f"{g}/0/{n}"
            if not all(o in ("",) or key(o) in r.files for o in node.output):
                skipped.append(f"{g}: {node.op_type} {node.name} (an output not in {ref})")
                continue
            ins, feeds, init, pre = [], {}, [], []
            for i in node.input:
                if i == "" or i in {x.name for x in ins}:
                    continue
                if i in inits:
                    init.append(inits[i])
                elif i in consts:
                    pre.append(consts[i])
                else:
                    if key(i) not in r.files:
                        skipped.append(f"{g}: {node.op_type} {node.name} (input {i} not in {ref})")
                        break
                    v = r[key(i)]
                    ins.append(helper.make_tensor_value_info(i, helper.np_dtype_to_tensor_dtype(v.dtype), list(v.shape)))
                    feeds[i] = v
            else:
                outs = [helper.make_tensor_value_info(o, helper.np_dtype_to_tensor_dtype(r[key(o)].dtype), list(r[key(o)].shape)) for o in node.output if o]
                gr = helper.make_graph(pre + [node], "one", ins, outs, initializer=init)
                m = helper.make_model(gr, opset_imports=model.opset_import, ir_version=model.ir_version)
                sess = _session(m.SerializeToString(), "disable")
                ran += 1
                for o, v in zip([o.name for o in outs], sess.run(None, feeds)):
                    arrays[f"{g}/0/{o}"] = np.asarray(v)
    np.savez(out, **arrays)
    print(f"wrote {out}: {ran} operators run alone ({len(arrays)} output tensors) on the inputs of {ref}; {len(skipped)} skipped")
    for line in skipped:
        print(f"  skipped: {line}")


def time_bundles(a: Path, b: Path, rounds: int, iters: int, opt_a: str = "extended", opt_b: str = "extended") -> None:
    """Median time per run of each graph of two bundles, measured in alternating rounds in one
    process (a ratio, not an absolute figure, on a shared machine)."""
    import time

    import onnx

    res: dict[tuple[str, str], list[float]] = {}
    sessions = {}
    feeds = {}
    for tag, bundle, opt in (("a", a, opt_a), ("b", b, opt_b)):
        for g in GRAPHS:
            model = onnx.load(str(bundle / f"{g}.onnx"))
            sessions[tag, g] = _session(model.SerializeToString(), opt)
            feeds[tag, g] = _inputs(model.graph, np.random.default_rng(0))
    for _ in range(rounds):
        for key, sess in sessions.items():
            f = feeds[key]
            t0 = time.perf_counter()
            for _ in range(iters):
                sess.run(None, f)
            res.setdefault(key, []).append((time.perf_counter() - t0) / iters * 1e6)
    for g in GRAPHS:
        ma, mb = np.median(res["a", g]), np.median(res["b", g])
        print(f"{g}: {a} ({opt_a}) {ma:.1f} µs, {b} ({opt_b}) {mb:.1f} µs per run (median of {rounds} rounds of {iters}); ratio b/a {mb / ma:.3f}")


_INT = {2: np.int16, 4: np.int32, 8: np.int64}


def _ulps(x: np.ndarray, y: np.ndarray) -> int:
    """Largest distance in units in the last place between finite values (the bit patterns mapped
    to one monotone integer line, so -0 and +0 are 0 apart and a sign change counts the steps
    through zero)."""
    it = _INT[x.itemsize]
    bits = 8 * x.itemsize

    def line(v):
        i = v.view(it).astype(np.int64)
        return np.where(i < 0, -(i & ((1 << (bits - 1)) - 1)), i)

    ok = np.isfinite(x) & np.isfinite(y)
    return int(np.abs(line(x[ok]) - line(y[ok])).max()) if ok.any() else 0


def _same(x: np.ndarray, y: np.ndarray) -> bool:
    return x.tobytes() == y.tobytes() if x.dtype.kind == "f" else bool(np.array_equal(x, y))


def _own_differences(bundle: Path, a, b) -> list[str]:
    """Operators whose output differs although every input they read is the same in both dumps:
    the ones that give other bits on their own, not because something upstream did."""
    import onnx

    found = []
    for g in GRAPHS:
        graph = onnx.load(str(bundle / f"{g}.onnx")).graph
        fixed = {i.name for i in graph.initializer} | {i.name for i in graph.input}
        fixed |= {o for n in graph.node if n.op_type == "Constant" for o in n.output}
        draws = sorted({int(k.split("/")[1]) for k in a.files if k.startswith(g + "/")})
        for node in graph.node:
            for d in draws:
                key = lambda n: f"{g}/{d}/{n}"
                outs = [o for o in node.output if key(o) in a.files]
                ins_same = all(i == "" or i in fixed or (key(i) in a.files and _same(a[key(i)], b[key(i)])) for i in node.input)
                if outs and ins_same and not all(_same(a[key(o)], b[key(o)]) for o in outs):
                    found.append(f"{g}: {node.op_type} {node.name or outs[0]} (draw {d})")
                    break
    return found


def compare(a_path: Path, b_path: Path, bundle: Path | None, show_all: bool) -> int:
    a, b = np.load(a_path), np.load(b_path)
    if list(a.files) != list(b.files):
        print("the two dumps hold different tensors (another bundle, --opt or --final-only?)")
        return 2
    first = None
    differing = 0
    tensors = [k for k in a.files if not k.startswith("meta/")]
    for k in tensors:
        x, y = a[k], b[k]
        if _same(x, y):
            continue
        differing += 1
        if show_all:
            print(f"  differs: {k}")
        if first is None:
            first = k
            if x.dtype.kind == "f":
                n_diff = int((x.view(_INT[x.itemsize]) != y.view(_INT[x.itemsize])).sum())
                diff = np.abs(x.astype(np.float64) - y.astype(np.float64))
                print(f"first difference: {k}: {n_diff} of {x.size} values, max |Δ| {np.nanmax(diff):.3g}, "
                      f"max {_ulps(x, y)} ulp")
            else:
                print(f"first difference: {k}: {int((x != y).sum())} of {x.size} values (integers)")
    print(f"{differing} of {len(tensors)} tensors differ")
    if differing and bundle is not None:
        if "meta/final_only" in a.files and bool(a["meta/final_only"]):
            print("the dumps hold the graph outputs only (--final-only): no operator can be named; dump every node")
            return 1
        own = _own_differences(bundle, a, b)
        print(f"operators that differ on equal inputs: {len(own)}")
        for line in own:
            print(f"  {line}")
    return 1 if differing else 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("dump", help="run the bundle's graphs on seeded inputs and write every tensor")
    d.add_argument("--bundle", type=Path, required=True, help="policy bundle folder (encoder.onnx, expert.onnx)")
    d.add_argument("--out", type=Path, required=True, help="the .npz to write")
    d.add_argument("--opt", choices=OPT_LEVELS, default="extended", help="graph optimization level (default: extended, as the product's sessions)")
    d.add_argument("--final-only", action="store_true", help="dump the graph outputs only (optimizer free to fuse)")
    d.add_argument("--seed", type=int, default=0, help="seed of the inputs")
    d.add_argument("--draws", type=int, default=4, help="input draws per graph")
    i = sub.add_parser("isolate", help="run every operator alone on the inputs a `dump` recorded (its draw 0)")
    i.add_argument("--bundle", type=Path, required=True)
    i.add_argument("--ref", type=Path, required=True, help="a `dump` of every node (no --final-only)")
    i.add_argument("--out", type=Path, required=True)
    t = sub.add_parser("time", help="time two bundles' graphs in alternating rounds (ratio b/a)")
    t.add_argument("a", type=Path)
    t.add_argument("b", type=Path)
    t.add_argument("--rounds", type=int, default=21)
    t.add_argument("--iters", type=int, default=200)
    t.add_argument("--opt-a", choices=OPT_LEVELS, default="extended", help="graph optimization level of a")
    t.add_argument("--opt-b", choices=OPT_LEVELS, default="extended", help="graph optimization level of b")
    c = sub.add_parser("compare", help="name the first tensor two dumps disagree on (exit 1 if any)")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    c.add_argument("--all", action="store_true", help="name every tensor that differs")
    c.add_argument("--bundle", type=Path, help="the bundle both dumps ran: also list every operator that differs on equal inputs")
    args = p.parse_args(argv)
    if args.cmd == "dump":
        for g in GRAPHS:
            if not (args.bundle / f"{g}.onnx").is_file():
                print(f"error: {args.bundle / (g + '.onnx')} not found (is --bundle a policy bundle?)", file=sys.stderr)
                return 2
        dump(args.bundle, args.out, args.opt, args.final_only, args.seed, args.draws)
        return 0
    if args.cmd == "time":
        time_bundles(args.a, args.b, args.rounds, args.iters, args.opt_a, args.opt_b)
        return 0
    if args.cmd == "isolate":
        isolate(args.bundle, args.ref, args.out)
        return 0
    return compare(args.a, args.b, args.bundle, args.all)


if __name__ == "__main__":
    sys.exit(main())

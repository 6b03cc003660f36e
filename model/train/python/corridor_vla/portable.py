"""Bundle graphs that give the same bits on AVX-512 and AVX2 CPUs.

ONNX Runtime's CPU ``Softmax`` picks its kernel by the CPU it finds (AVX-512 or AVX2), and the
two sum the exponentials in another order: on the same input they differ by up to 4 ulp. In a
closed loop that is enough for a takeover recording, and so everything trained on it, to differ
between two machines. Every other operator of our graphs, run alone, gave the same bits on both
(an AMD EPYC with AVX-512 and QEMU's emulated Haswell; docs/reproducibility.md has the check,
``scripts/ort_divergence.py``), with the sessions' optimization level (``extended``: the NCHWc
layout of ``all`` makes convolutions CPU-dependent too).

``decompose_softmax`` writes each ``Softmax`` as ``Exp(x - ReduceMax(x)) / ReduceSum(...)``,
operators whose CPU kernels do not depend on the instruction set. The result agrees with the
fused operator to a few ulp and is what `corridor_vla.export` writes; existing bundles are
rewritten in place with

    python -m corridor_vla.portable model/bundles/takeover-r0 [BUNDLE ...]   # --check: only report
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import List

GRAPHS = ("encoder.onnx", "expert.onnx")
# Operators whose ONNX Runtime CPU kernel gives other bits on another instruction set.
CPU_DEPENDENT = ("Softmax",)


def _opset(model) -> int:
    return next((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), 0)


def _subgraphs(graph):
    """The graph and every graph nested in its nodes' attributes (If/Loop/Scan bodies)."""
    yield graph
    for n in graph.node:
        for a in n.attribute:
            for g in ([a.g] if a.HasField("g") else []) + list(a.graphs):
                yield from _subgraphs(g)


def decompose_softmax(model) -> int:
    """Replace every top-level ``Softmax`` node of ``model`` (an ``onnx.ModelProto``, changed in
    place) by its decomposition; returns how many were replaced. A ``Softmax`` inside a subgraph or
    a function is refused (ValueError): our exports hold none, and ``--check`` names it."""
    import onnx
    from onnx import helper

    graph = model.graph
    if not any(n.op_type == "Softmax" for n in graph.node):
        nested = [n for g in list(_subgraphs(graph))[1:] for n in g.node if n.op_type == "Softmax"]
        nested += [n for f in model.functions for n in f.node if n.op_type == "Softmax"]
        if nested:
            raise ValueError(f"{len(nested)} Softmax node(s) inside subgraphs or functions: not rewritten")
        return 0
    opset = _opset(model)
    if opset < 13:
        raise ValueError(f"opset {opset}: the decomposition is written for opset >= 13 (Softmax over one axis)")
    taken = {n.name for g in _subgraphs(graph) for n in g.node}
    taken |= {t for g in _subgraphs(graph) for n in g.node for t in list(n.input) + list(n.output)}
    taken |= {i.name for i in graph.initializer} | {i.name for i in graph.input}

    def fresh(base: str) -> str:
        name, i = base, 1
        while name in taken:
            i += 1
            name = f"{base}_{i}"
        taken.add(name)
        return name

    nodes = []
    replaced = 0
    for n in graph.node:
        if n.op_type != "Softmax":
            nodes.append(n)
            continue
        replaced += 1
        axis = next((a.i for a in n.attribute if a.name == "axis"), -1)
        x, y = n.input[0], n.output[0]
        p = fresh(f"{n.name or y}/portable")
        axes, mx, sh, ex, sm = (fresh(f"{p}/{k}") for k in ("axes", "max", "shifted", "exp", "sum"))
        nodes.append(helper.make_node("Constant", [], [axes], name=f"{p}/axes_const",
                                      value=helper.make_tensor(axes, onnx.TensorProto.INT64, [1], [axis])))
        if opset >= 18:
            nodes.append(helper.make_node("ReduceMax", [x, axes], [mx], name=f"{p}/max", keepdims=1))
        else:
            nodes.append(helper.make_node("ReduceMax", [x], [mx], name=f"{p}/max", axes=[axis], keepdims=1))
        nodes.append(helper.make_node("Sub", [x, mx], [sh], name=f"{p}/sub"))
        nodes.append(helper.make_node("Exp", [sh], [ex], name=f"{p}/exp"))
        nodes.append(helper.make_node("ReduceSum", [ex, axes], [sm], name=f"{p}/sum", keepdims=1))
        nodes.append(helper.make_node("Div", [ex, sm], [y], name=f"{p}/div"))
    del graph.node[:]
    graph.node.extend(nodes)
    return replaced


def cpu_dependent_ops(model) -> List[str]:
    """Names of the nodes whose operator is in ``CPU_DEPENDENT``, subgraphs and functions included."""
    nodes = [n for g in _subgraphs(model.graph) for n in g.node] + [n for f in model.functions for n in f.node]
    return [n.name or n.output[0] for n in nodes if n.op_type in CPU_DEPENDENT]


def make_portable(path: Path) -> int:
    """Rewrite one ONNX file in place; returns how many nodes were replaced (0: left untouched)."""
    import onnx

    model = onnx.load(str(path))
    n = decompose_softmax(model)
    if n:
        onnx.checker.check_model(model)
        onnx.save(model, str(path))
    return n


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("bundles", nargs="+", type=Path, help="policy bundle folders (encoder.onnx, expert.onnx)")
    p.add_argument("--check", action="store_true", help="change nothing; exit 1 if a graph holds a CPU-dependent operator")
    a = p.parse_args(argv)
    import onnx

    dependent = 0
    for b in a.bundles:
        for g in GRAPHS:
            f = b / g
            if not f.is_file():
                print(f"error: {f} not found (is {b} a policy bundle?)", file=sys.stderr)
                return 2
            if a.check:
                names = cpu_dependent_ops(onnx.load(str(f)))
                dependent += len(names)
                print(f"{f}: {'portable' if not names else f'{len(names)} CPU-dependent node(s): ' + ', '.join(names)}")
            else:
                n = make_portable(f)
                print(f"{f}: {n} Softmax decomposed" if n else f"{f}: already portable")
    return 1 if dependent else 0


if __name__ == "__main__":
    sys.exit(main())

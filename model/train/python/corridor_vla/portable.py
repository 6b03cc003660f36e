"""Bundle graphs that give the same bits on every x86-64 CPU ONNX Runtime runs on.

ONNX Runtime's CPU ``Softmax`` picks its kernel by the CPU it finds (AVX-512 or AVX2), and the
two sum the exponentials in another order: on the same input they differ by up to 2 ulp. In a
closed loop that is enough for a takeover recording, and so everything trained on it, to differ
between two machines. Every other operator our graphs use gave the same bits on both (docs/
reproducibility.md has the check, ``scripts/ort_divergence.py``).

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


def decompose_softmax(model) -> int:
    """Replace every ``Softmax`` node of ``model`` (an ``onnx.ModelProto``, changed in place) by
    its decomposition; returns how many were replaced."""
    import onnx
    from onnx import helper

    opset = _opset(model)
    if opset < 13:
        raise ValueError(f"opset {opset}: the decomposition is written for opset >= 13 (Softmax over one axis)")
    nodes = []
    replaced = 0
    for n in model.graph.node:
        if n.op_type != "Softmax":
            nodes.append(n)
            continue
        replaced += 1
        axis = next((a.i for a in n.attribute if a.name == "axis"), -1)
        x, y = n.input[0], n.output[0]
        p = f"{n.name or y}/portable"
        axes = f"{p}/axes"
        nodes.append(helper.make_node("Constant", [], [axes], name=f"{p}/axes_const",
                                      value=helper.make_tensor(axes, onnx.TensorProto.INT64, [1], [axis])))
        if opset >= 18:
            nodes.append(helper.make_node("ReduceMax", [x, axes], [f"{p}/max"], name=f"{p}/max", keepdims=1))
        else:
            nodes.append(helper.make_node("ReduceMax", [x], [f"{p}/max"], name=f"{p}/max", axes=[axis], keepdims=1))
        nodes.append(helper.make_node("Sub", [x, f"{p}/max"], [f"{p}/shifted"], name=f"{p}/sub"))
        nodes.append(helper.make_node("Exp", [f"{p}/shifted"], [f"{p}/exp"], name=f"{p}/exp"))
        nodes.append(helper.make_node("ReduceSum", [f"{p}/exp", axes], [f"{p}/sum"], name=f"{p}/sum", keepdims=1))
        nodes.append(helper.make_node("Div", [f"{p}/exp", f"{p}/sum"], [y], name=f"{p}/div"))
    del model.graph.node[:]
    model.graph.node.extend(nodes)
    return replaced


def cpu_dependent_ops(model) -> List[str]:
    """Names of the nodes whose operator is in ``CPU_DEPENDENT``."""
    return [n.name or n.output[0] for n in model.graph.node if n.op_type in CPU_DEPENDENT]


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

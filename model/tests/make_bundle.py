#!/usr/bin/env python3
"""Write a small CorridorVLA policy bundle (encoder.onnx, expert.onnx, manifest.toml) for tests
and benchmarks. Needs only numpy and onnx (the project's .venv), not the corridor_vla extension:
the Rust tests run it before `make test` builds the extension, so the few contract facts it needs
(the state-field widths) are written here and checked against the Rust lists by
model/train/tests/test_wire.py.

Kinds:
  linear  hand-computable graphs (the sampler test replicates them in closed form):
            encoder: context[1,D]   = state @ W + f32(task) * u
                     anchors[1,K,3] = reshape(state @ Wa, [1,K,3])
            expert:  v[1,T,D]       = a * z + b * s + context (broadcast over T)
          with W[i,j] = 0.1 * (((7i + 3j) mod 11) - 5) / 10, u[j] = ((j mod 5) - 2) / 10,
          Wa[i,j] = (((5i + 2j) mod 7) - 3) / 100.
  mlp     a benchmark-sized policy: encoder 2-layer MLP (S -> H -> C) plus a task embedding,
          expert 3-layer MLP on [flatten(z), context, s] (T*D + C + 1 -> H -> H -> T*D).
  nan     like linear, but the expert multiplies by NaN (a model that outputs garbage).
  vision  like linear, plus a camera input `image` (uint8 [1, V, H, W, 3], --views, --size) and a
          manifest [image] table: context += mean(image / 255) * w_img, w_img[j] = 0.2 * ((j mod 3) - 1),
          so the chunk depends on the frame.

Options let a test produce a wrong dtype or shape on purpose (--z-dtype, --graph-d).
"""
import argparse
import os

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17
IR_VERSION = 8
STATE_FIELDS = ["q", "gripper", "ee_pos", "object", "goal"]
N_JOINTS = 7
S_DIM = N_JOINTS + 1 + 3 + 3 + 3


def w_linear(s, d):
    i, j = np.meshgrid(np.arange(s), np.arange(d), indexing="ij")
    return (0.1 * (((7 * i + 3 * j) % 11) - 5) / 10.0).astype(np.float32)


def u_linear(d):
    return ((np.arange(d) % 5 - 2) / 10.0).astype(np.float32)


def wa_linear(s, k):
    i, j = np.meshgrid(np.arange(s), np.arange(3 * k), indexing="ij")
    return ((((5 * i + 2 * j) % 7) - 3) / 100.0).astype(np.float32)


def save(graph, path):
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="corridor-make-bundle")
    model.ir_version = IR_VERSION
    onnx.checker.check_model(model)
    onnx.save(model, path)


def const(name, arr):
    return numpy_helper.from_array(np.asarray(arr), name=name)


def encoder_linear(s_dim, c_dim, k, path, image=None):
    """The linear encoder; with ``image = (views, size)`` also the vision kind's camera input,
    whose mean brightness shifts the context."""
    c0 = "c0" if image else "context"
    nodes = [
        helper.make_node("MatMul", ["state", "W"], ["sw"]),
        helper.make_node("Cast", ["task"], ["task_f"], to=TensorProto.FLOAT),
        helper.make_node("Mul", ["task_f", "u"], ["tu"]),  # [1] * [C] -> [C]
        helper.make_node("Add", ["sw", "tu"], [c0]),
    ]
    inits = [const("W", w_linear(s_dim, c_dim)), const("u", u_linear(c_dim))]
    inputs = [helper.make_tensor_value_info("state", TensorProto.FLOAT, [1, s_dim]), helper.make_tensor_value_info("task", TensorProto.INT64, [1])]
    if image:
        views, size = image
        nodes += [
            helper.make_node("Cast", ["image"], ["img_f"], to=TensorProto.FLOAT),
            helper.make_node("ReduceMean", ["img_f"], ["img_m"], keepdims=0),
            helper.make_node("Mul", ["img_m", "inv255"], ["img_n"]),
            helper.make_node("Mul", ["img_n", "w_img"], ["ci"]),
            helper.make_node("Add", ["c0", "ci"], ["context"]),
        ]
        inits += [
            const("inv255", np.array(1.0 / 255.0, dtype=np.float32)),
            const("w_img", (0.2 * ((np.arange(c_dim) % 3) - 1)).astype(np.float32)),
        ]
        inputs.append(helper.make_tensor_value_info("image", TensorProto.UINT8, [1, views, size, size, 3]))
    nodes += [
        helper.make_node("MatMul", ["state", "Wa"], ["sa"]),
        helper.make_node("Reshape", ["sa", "anchor_shape"], ["anchors"]),
    ]
    inits += [const("Wa", wa_linear(s_dim, k)), const("anchor_shape", np.array([1, k, 3], dtype=np.int64))]
    graph = helper.make_graph(
        nodes,
        "encoder",
        inputs,
        [helper.make_tensor_value_info("context", TensorProto.FLOAT, [1, c_dim]), helper.make_tensor_value_info("anchors", TensorProto.FLOAT, [1, k, 3])],
        inits,
    )
    save(graph, path)


def cameras_hash(names):
    """corridor::msg::cameras_hash: FNV-1a 64 over each name's UTF-8 bytes and one 0 byte."""
    h = 0xCBF29CE484222325
    for n in names:
        for b in n.encode() + b"\0":
            h = ((h ^ b) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


VISION_CAMERAS = ["front", "side"]


def expert_linear(t, d, a, b, path, z_dtype, nan=False):
    z_type = TensorProto.DOUBLE if z_dtype == "double" else TensorProto.FLOAT
    nodes = []
    z_in = "z"
    if z_type == TensorProto.DOUBLE:
        nodes.append(helper.make_node("Cast", ["z"], ["zf"], to=TensorProto.FLOAT))
        z_in = "zf"
    nodes += [
        helper.make_node("Mul", [z_in, "a"], ["az"]),
        helper.make_node("Mul", ["s", "b"], ["bs"]),  # [1]
        helper.make_node("Reshape", ["context", "ctx_shape"], ["ctx3"]),  # [1,1,D]
        helper.make_node("Add", ["az", "bs"], ["azbs"]),
        helper.make_node("Add", ["azbs", "ctx3"], ["v0" if nan else "v"]),
    ]
    inits = [
        const("a", np.array([a], dtype=np.float32)),
        const("b", np.array([b], dtype=np.float32)),
        const("ctx_shape", np.array([1, 1, d], dtype=np.int64)),
    ]
    if nan:
        nodes.append(helper.make_node("Mul", ["v0", "nan"], ["v"]))
        inits.append(const("nan", np.array([np.nan], dtype=np.float32)))
    graph = helper.make_graph(
        nodes,
        "expert",
        [
            helper.make_tensor_value_info("context", TensorProto.FLOAT, [1, d]),
            helper.make_tensor_value_info("z", z_type, [1, t, d]),
            helper.make_tensor_value_info("s", TensorProto.FLOAT, [1]),
        ],
        [helper.make_tensor_value_info("v", TensorProto.FLOAT, [1, t, d])],
        inits,
    )
    save(graph, path)


def encoder_mlp(s_dim, c_dim, k, hidden, path, rng):
    w1 = (rng.standard_normal((s_dim, hidden)) / np.sqrt(s_dim)).astype(np.float32)
    w2 = (rng.standard_normal((hidden, c_dim)) / np.sqrt(hidden)).astype(np.float32)
    wa = (rng.standard_normal((hidden, 3 * k)) * 0.1 / np.sqrt(hidden)).astype(np.float32)
    emb = (rng.standard_normal((3, c_dim)) * 0.1).astype(np.float32)
    nodes = [
        helper.make_node("MatMul", ["state", "W1"], ["h0"]),
        helper.make_node("Tanh", ["h0"], ["h"]),
        helper.make_node("MatMul", ["h", "W2"], ["c0"]),
        helper.make_node("Gather", ["emb", "task"], ["e"], axis=0),  # [1, C]
        helper.make_node("Add", ["c0", "e"], ["context"]),
        helper.make_node("MatMul", ["h", "Wa"], ["a0"]),
        helper.make_node("Reshape", ["a0", "anchor_shape"], ["anchors"]),
    ]
    inits = [const("W1", w1), const("W2", w2), const("Wa", wa), const("emb", emb), const("anchor_shape", np.array([1, k, 3], dtype=np.int64))]
    graph = helper.make_graph(
        nodes,
        "encoder",
        [helper.make_tensor_value_info("state", TensorProto.FLOAT, [1, s_dim]), helper.make_tensor_value_info("task", TensorProto.INT64, [1])],
        [helper.make_tensor_value_info("context", TensorProto.FLOAT, [1, c_dim]), helper.make_tensor_value_info("anchors", TensorProto.FLOAT, [1, k, 3])],
        inits,
    )
    save(graph, path)


def expert_mlp(t, d, c_dim, hidden, path, rng):
    n_in = t * d + c_dim + 1
    w1 = (rng.standard_normal((n_in, hidden)) / np.sqrt(n_in)).astype(np.float32)
    w2 = (rng.standard_normal((hidden, hidden)) / np.sqrt(hidden)).astype(np.float32)
    # Small output weights plus a skip term keep the velocity field close to z (the flow
    # integrates to modest actions, so the chunks pass validation).
    w3 = (rng.standard_normal((hidden, t * d)) * 0.05 / np.sqrt(hidden)).astype(np.float32)
    nodes = [
        helper.make_node("Reshape", ["z", "flat_shape"], ["zf"]),
        helper.make_node("Reshape", ["s", "s_shape"], ["s2"]),
        helper.make_node("Concat", ["zf", "context", "s2"], ["x"], axis=1),
        helper.make_node("MatMul", ["x", "W1"], ["h1p"]),
        helper.make_node("Relu", ["h1p"], ["h1"]),
        helper.make_node("MatMul", ["h1", "W2"], ["h2p"]),
        helper.make_node("Relu", ["h2p"], ["h2"]),
        helper.make_node("MatMul", ["h2", "W3"], ["o"]),
        helper.make_node("Mul", ["zf", "skip"], ["zs"]),
        helper.make_node("Add", ["o", "zs"], ["vf"]),
        helper.make_node("Reshape", ["vf", "out_shape"], ["v"]),
    ]
    inits = [
        const("W1", w1),
        const("W2", w2),
        const("W3", w3),
        const("skip", np.array([0.9], dtype=np.float32)),
        const("flat_shape", np.array([1, t * d], dtype=np.int64)),
        const("s_shape", np.array([1, 1], dtype=np.int64)),
        const("out_shape", np.array([1, t, d], dtype=np.int64)),
    ]
    graph = helper.make_graph(
        nodes,
        "expert",
        [
            helper.make_tensor_value_info("context", TensorProto.FLOAT, [1, c_dim]),
            helper.make_tensor_value_info("z", TensorProto.FLOAT, [1, t, d]),
            helper.make_tensor_value_info("s", TensorProto.FLOAT, [1]),
        ],
        [helper.make_tensor_value_info("v", TensorProto.FLOAT, [1, t, d])],
        inits,
    )
    save(graph, path)


def fmt_list(xs):
    return "[" + ", ".join(repr(float(x)) for x in xs) + "]"


FIELD_WIDTH = {"q": N_JOINTS, "qd": N_JOINTS, "ee_pos": 3, "ee_quat": 4, "gripper": 1, "object": 3, "goal": 3}


def write_manifest(path, name, t, d, k, steps, fields):
    s_dim = sum(FIELD_WIDTH[f] for f in fields)
    state_mean = [0.05 * i for i in range(s_dim)]
    state_std = [1.0 + 0.5 * (i % 3) for i in range(s_dim)]
    # Columns: dpos(3) drot(3) gripper dp(3) [extra columns]
    action_mean = [0.001, -0.001, 0.0005, 0.0, 0.0, 0.0, 0.5, 0.001, -0.001, 0.0005] + [0.0] * (d - 10)
    action_std = [0.004, 0.004, 0.004, 0.02, 0.02, 0.02, 0.5, 0.004, 0.004, 0.004] + [1.0] * (d - 10)
    with open(path, "w") as f:
        f.write(
            f"""# CorridorVLA policy bundle (written by model/tests/make_bundle.py)
format = "corridor-policy-bundle/v1"
name = "{name}"
version = "0.1.0"

[chunk]
t = {t}
d = {d}
k = {k}
step_period_ms = 50.0
layout = "corridor-v1"

[flow]
steps = {steps}

[state]
fields = {fields!r}
n_joints = {N_JOINTS}
mean = {fmt_list(state_mean)}
std = {fmt_list(state_std)}

[action]
mean = {fmt_list(action_mean[:d])}
std = {fmt_list(action_std[:d])}

[anchors]
mean = [0.001, -0.001, 0.0005]
std = [0.004, 0.004, 0.004]

[corridor]
selection = "rdp"
rdp_epsilon = 0.001
space = "increment"
sigma = 1.0
k = {k}

[tensors]
state = "state"
task = "task"
context = "context"
anchors = "anchors"
z = "z"
s = "s"
v = "v"
""".replace("'", '"')
        )


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True)
    p.add_argument("--kind", choices=["linear", "mlp", "nan", "vision"], default="linear")
    p.add_argument("--views", type=int, default=2, help="camera views of the vision kind (front, side)")
    p.add_argument("--size", type=int, default=8, help="width = height of a view of the vision kind")
    p.add_argument("--t", type=int, default=50)
    p.add_argument("--d", type=int, default=10)
    p.add_argument("--k", type=int, default=3)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--a", type=float, default=0.5)
    p.add_argument("--b", type=float, default=0.25)
    p.add_argument("--graph-d", type=int, default=None, help="D used in the graphs (default: --d); differ on purpose for mismatch tests")
    p.add_argument("--z-dtype", choices=["float", "double"], default="float")
    p.add_argument("--context", type=int, default=256, help="context width C of the mlp kind")
    p.add_argument("--hidden", type=int, default=512, help="hidden width of the mlp kind")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--manifest-fields", default=",".join(STATE_FIELDS), help="state fields written to the manifest (graphs always take the default 17 values)")
    args = p.parse_args()
    os.makedirs(args.out, exist_ok=True)
    gd = args.graph_d if args.graph_d is not None else args.d
    enc = os.path.join(args.out, "encoder.onnx")
    exp = os.path.join(args.out, "expert.onnx")
    if args.kind == "vision":
        encoder_linear(S_DIM, gd, args.k, enc, image=(args.views, args.size))
        expert_linear(args.t, gd, args.a, args.b, exp, args.z_dtype)
    elif args.kind in ("linear", "nan"):
        encoder_linear(S_DIM, gd, args.k, enc)
        expert_linear(args.t, gd, args.a, args.b, exp, args.z_dtype, nan=args.kind == "nan")
    else:
        rng = np.random.default_rng(args.seed)
        encoder_mlp(S_DIM, args.context, args.k, args.hidden, enc, rng)
        expert_mlp(args.t, gd, args.context, args.hidden, exp, rng)
    manifest = os.path.join(args.out, "manifest.toml")
    write_manifest(manifest, f"test-{args.kind}", args.t, args.d, args.k, args.steps, args.manifest_fields.split(","))
    if args.kind == "vision":
        cams = VISION_CAMERAS[: args.views]
        with open(manifest, "a") as f:
            f.write(
                f"""
[image]
input = "image"
cameras = {cams!r}
width = {args.size}
height = {args.size}
cameras_hash = {cameras_hash(cams)}
max_age_ms = 100.0
""".replace("'", '"')
            )


if __name__ == "__main__":
    main()

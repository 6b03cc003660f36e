"""Bundles that record the same bits on another CPU (corridor_vla.portable, docs/reproducibility.md).

- The decomposition agrees with ONNX Runtime's own ``Softmax`` to a few ulp on seeded inputs, on
  any axis, and is idempotent.
- Names do not collide; a Softmax inside a subgraph is named by ``--check`` and refused.
- The committed takeover policies are portable (``python -m corridor_vla.portable --check``).
- The cross-CPU check itself: a takeover episode recorded by ``sim-bridge`` natively (AVX-512
  here, where the machine has it) and under ``qemu-x86_64 -cpu Haswell`` (an AVX2 CPU, no
  AVX-512) gives the same bytes with the portable takeover policy, and other bytes with the same
  policy's Softmax fused back: the emulated CPU does take another kernel, so the equality can fail.
  Needs ``qemu-x86_64`` (Debian's qemu-user, which ``.ci/run`` installs); without it the test
  skips, and fails under ``CORRIDOR_STRICT=1``. On a host without AVX-512 the two tests skip:
  QEMU emulates no AVX-512, so there is no second CPU to compare with.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
from onnx import helper  # noqa: E402

from corridor_vla import portable  # noqa: E402

REPO = Path(__file__).resolve().parents[3]
STRICT = bool(os.environ.get("CORRIDOR_STRICT"))
# The takeover policies `make train` records with. The shipped `default` and `vision` bundles were
# exported before the rewrite (docs/reproducibility.md: their inference is CPU-dependent).
BUNDLES = ["takeover-r0", "takeover-r1"]
# make train's recording flags (Makefile, RECORD).
RECORD = ["record", "--noise-pos", "0", "--noise-rot", "0", "--noise-drift", "0.0003", "--settle-s", "1.0"]


def _missing(reason: str) -> None:
    if STRICT:
        pytest.fail(reason)
    pytest.skip(reason)


def _softmax_model(shape, axis: int, opset: int = 17):
    x = helper.make_tensor_value_info("x", onnx.TensorProto.FLOAT, list(shape))
    y = helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, list(shape))
    g = helper.make_graph([helper.make_node("Softmax", ["x"], ["y"], name="sm", axis=axis)], "sm", [x], [y])
    return helper.make_model(g, opset_imports=[helper.make_opsetid("", opset)], ir_version=8)


def _run(model, x):
    try:
        import onnxruntime as ort
    except ImportError:
        _missing("the onnxruntime Python package is not installed (scripts/requirements-train.txt)")
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    return ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"]).run(None, {"x": x})[0]


@pytest.mark.parametrize("axis,opset", [(-1, 17), (1, 17), (0, 13), (-1, 18)])
def test_decomposition_matches_the_fused_operator(axis, opset):
    """Opset 18 takes ReduceMax's axes as an input, earlier ones as an attribute: both forms."""
    rng = np.random.default_rng(11 + axis + opset)
    shape = (3, 50, 7)
    fused = _softmax_model(shape, axis, opset)
    split = _softmax_model(shape, axis, opset)
    assert portable.decompose_softmax(split) == 1
    assert portable.cpu_dependent_ops(split) == []
    onnx.checker.check_model(split)
    for scale in (1.0, 30.0):  # large logits: the max shift is what keeps Exp finite
        x = (rng.standard_normal(shape) * scale).astype(np.float32)
        a, b = _run(fused, x), _run(split, x)
        assert np.isfinite(b).all()
        ulp = np.abs(a.view(np.int32).astype(np.int64) - b.view(np.int32).astype(np.int64))
        assert ulp.max() <= 8, f"axis {axis}, scale {scale}: {ulp.max()} ulp"
        np.testing.assert_allclose(b.sum(axis=axis), 1.0, rtol=0, atol=1e-5)
    assert portable.decompose_softmax(split) == 0  # idempotent


def test_names_do_not_collide_and_nested_softmax_is_named():
    """Two Softmax nodes of one name get tensors of their own; a Softmax in an If branch is not
    rewritten but refused, and --check's listing names it."""
    shape = [2, 5]
    x = helper.make_tensor_value_info("x", onnx.TensorProto.FLOAT, shape)
    y = helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, shape)
    nodes = [helper.make_node("Softmax", ["x"], ["a"], name="sm", axis=-1),
             helper.make_node("Softmax", ["a"], ["y"], name="sm", axis=-1)]
    m = helper.make_model(helper.make_graph(nodes, "two", [x], [y]), opset_imports=[helper.make_opsetid("", 17)], ir_version=8)
    assert portable.decompose_softmax(m) == 2
    onnx.checker.check_model(m, full_check=True)
    v = np.random.default_rng(3).standard_normal(shape).astype(np.float32)
    e = np.exp(v - v.max(-1, keepdims=True))
    e = e / e.sum(-1, keepdims=True)
    e = np.exp(e - e.max(-1, keepdims=True))
    np.testing.assert_allclose(_run(m, v), e / e.sum(-1, keepdims=True), rtol=1e-6)

    branch = helper.make_graph([helper.make_node("Softmax", ["x"], ["b"], name="inner", axis=-1)], "then", [],
                               [helper.make_tensor_value_info("b", onnx.TensorProto.FLOAT, shape)])
    cond = helper.make_tensor_value_info("c", onnx.TensorProto.BOOL, [])
    iff = helper.make_node("If", ["c"], ["y"], name="if", then_branch=branch, else_branch=branch)
    nested = helper.make_model(helper.make_graph([iff], "nested", [cond, x], [y]), opset_imports=[helper.make_opsetid("", 17)], ir_version=8)
    assert portable.cpu_dependent_ops(nested) == ["inner", "inner"]
    with pytest.raises(ValueError, match="inside subgraphs"):
        portable.decompose_softmax(nested)


def test_every_committed_bundle_is_portable():
    r = subprocess.run([str(Path(os.sys.executable)), "-m", "corridor_vla.portable", "--check",
                        *[str(REPO / "model/bundles" / b) for b in BUNDLES]], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def _fuse_softmax(model) -> int:
    """The inverse of ``decompose_softmax`` (a test's negative control): its six nodes back into one."""
    nodes, out, i, fused = list(model.graph.node), [], 0, 0
    while i < len(nodes):
        n = nodes[i]
        if n.name.endswith("/portable/axes_const"):
            group = nodes[i:i + 6]
            assert [g.op_type for g in group] == ["Constant", "ReduceMax", "Sub", "Exp", "ReduceSum", "Div"]
            axis = onnx.numpy_helper.to_array(group[0].attribute[0].t).item()
            out.append(helper.make_node("Softmax", [group[2].input[0]], [group[5].output[0]], name=n.name[:-len("/portable/axes_const")], axis=axis))
            i += 6
            fused += 1
            continue
        out.append(n)
        i += 1
    del model.graph.node[:]
    model.graph.node.extend(out)
    return fused


def _sim_bridge() -> Path:
    roots = [Path(os.environ["CARGO_TARGET_DIR"])] if os.environ.get("CARGO_TARGET_DIR") else []
    roots.append(REPO / "target")
    for root in roots:
        for prof in ("release", "debug"):
            if (root / prof / "sim-bridge").exists():
                return root / prof / "sim-bridge"
    _missing("sim-bridge not built (cargo build --release -p corridor-record --bin sim-bridge)")
    raise AssertionError("unreachable")


def _record(cmd_prefix, bundle: Path, out: Path) -> str:
    env = dict(os.environ)
    native = REPO / ".native"
    env["LD_LIBRARY_PATH"] = f"{native / 'mujoco/lib'}:{native / 'onnxruntime/lib'}:" + env.get("LD_LIBRARY_PATH", "")
    lib = next((native / "onnxruntime/lib").glob("libonnxruntime.so.1.*"), None)
    if lib is None:
        _missing(f"no ONNX Runtime library under {native / 'onnxruntime/lib'} (make setup)")
    env.setdefault("ORT_DYLIB_PATH", str(lib))
    cmd = [*cmd_prefix, str(_sim_bridge()), *RECORD, "-n", "0", "--tasks", "push", "--seed", "0",
           "--takeover-bundle", str(bundle), "--takeover-episodes", "1", "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, f"{' '.join(cmd)}\n{r.stderr[-2000:]}"
    return hashlib.sha256((out / "data.parquet").read_bytes()).hexdigest()


def _qemu() -> list:
    """The emulated CPU, checked: AVX2 and FMA, no AVX-512 (a qemu older than 7.2 drops AVX2 with
    a warning only). Skips on a host without AVX-512, where native and emulated take the same
    kernels and the comparison would test nothing."""
    if "avx512f" not in Path("/proc/cpuinfo").read_text():
        pytest.skip("this CPU has no AVX-512: natively and under the emulated Haswell the same kernels run, so there is no other CPU to compare with")
    qemu = shutil.which("qemu-x86_64")
    if qemu is None:
        _missing("qemu-x86_64 not found (apt install qemu-user): the cross-CPU recording check needs it")
    # Haswell: AVX2 and FMA, no AVX-512. (Without FMA, e.g. SandyBridge, MatMul itself gives other
    # bits: the portable graphs hold on x86-64-v3 CPUs, with or without AVX-512.)
    cmd = [qemu, "-cpu", "Haswell"]
    probe = ("import numpy; f = numpy._core._multiarray_umath.__cpu_features__; "
             "print(f['AVX2'], f['FMA3'], f['AVX512F'])")
    r = subprocess.run([*cmd, os.sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.split() == ["True", "True", "False"], \
        f"the emulated CPU is not AVX2 + FMA without AVX-512: {r.stdout!r} {r.stderr[-500:]!r}"
    return cmd


def test_a_takeover_recording_is_the_same_on_an_avx2_cpu(tmp_path):
    emulated = _qemu()
    src = REPO / "model/bundles/takeover-r0"
    native, other = _record([], src, tmp_path / "native"), _record(emulated, src, tmp_path / "emulated")
    assert native == other, "the portable takeover policy recorded other bytes on the emulated AVX2 CPU"


def test_with_softmax_fused_back_the_recordings_differ(tmp_path):
    """The negative control: the emulated CPU does take another kernel, so the test above can fail."""
    emulated = _qemu()
    fused = tmp_path / "fused"
    shutil.copytree(REPO / "model/bundles/takeover-r0", fused)
    model = onnx.load(str(fused / "expert.onnx"))
    assert _fuse_softmax(model) == 3
    onnx.save(model, str(fused / "expert.onnx"))
    native, other = _record([], fused, tmp_path / "native"), _record(emulated, fused, tmp_path / "emulated")
    assert native != other, "with Softmax fused back the recordings agree: the emulated CPU took the same kernel"


def test_the_divergence_script_finds_a_changed_operator(tmp_path):
    """scripts/ort_divergence.py, natively: two dumps of one bundle agree; a copy whose first
    expert Softmax is fused back is named as the first difference; `isolate` runs every operator."""
    script = REPO / "scripts/ort_divergence.py"
    py = str(Path(os.sys.executable))

    def run(*args):
        return subprocess.run([py, str(script), *map(str, args)], capture_output=True, text=True, timeout=300)

    src = REPO / "model/bundles/takeover-r0"
    other = tmp_path / "fused"
    shutil.copytree(src, other)
    model = onnx.load(str(other / "expert.onnx"))
    assert _fuse_softmax(model) == 3
    onnx.save(model, str(other / "expert.onnx"))
    for name, b in (("a", src), ("b", src)):
        assert run("dump", "--bundle", b, "--opt", "disable", "--draws", "1", "--out", tmp_path / f"{name}.npz").returncode == 0
    same = run("compare", tmp_path / "a.npz", tmp_path / "b.npz")
    assert same.returncode == 0 and same.stdout.splitlines()[-1].startswith("0 of "), same.stdout + same.stderr
    # Fused and portable graphs hold different tensors (the decomposition's intermediates): compare
    # the graph outputs only, which both have.
    for name, b in (("pa", src), ("fa", other)):
        assert run("dump", "--bundle", b, "--final-only", "--draws", "2", "--out", tmp_path / f"{name}.npz").returncode == 0
    diff = run("compare", tmp_path / "pa.npz", tmp_path / "fa.npz")
    assert diff.returncode == 1 and "first difference: expert/0/v" in diff.stdout, diff.stdout + diff.stderr
    iso = run("isolate", "--bundle", src, "--ref", tmp_path / "a.npz", "--out", tmp_path / "iso.npz")
    nodes = sum(n.op_type != "Constant" for g in portable.GRAPHS for n in onnx.load(str(src / g)).graph.node)
    assert iso.returncode == 0 and f": {nodes} operators run alone" in iso.stdout and "; 0 skipped" in iso.stdout, iso.stdout + iso.stderr

"""The .pyi stubs describe the compiled functions: same parameters, order and defaults."""

import ast
import inspect
from pathlib import Path

import corridor_vla
from corridor_vla import _corridor

STUB = Path(corridor_vla.__file__).with_name("_corridor.pyi")


def stub_functions():
    tree = ast.parse(STUB.read_text())
    return {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}


def test_stub_signatures_match_runtime():
    stubs = stub_functions()
    runtime = {n for n in dir(_corridor) if callable(getattr(_corridor, n)) and not n.startswith("_")}
    assert set(stubs) == runtime
    for name, node in stubs.items():
        sig = inspect.signature(getattr(_corridor, name))
        args = node.args.args
        defaults = [None] * (len(args) - len(node.args.defaults)) + node.args.defaults
        assert [a.arg for a in args] == list(sig.parameters), name
        for a, d in zip(args, defaults):
            want = sig.parameters[a.arg].default
            if d is None:
                assert want is inspect.Parameter.empty, (name, a.arg)
            else:
                assert ast.literal_eval(d) == want, (name, a.arg)


def test_package_marks_itself_typed():
    assert STUB.with_name("py.typed").exists()

"""Values with one definition and several readers: the task names, the RDP epsilon default, the
action columns and the Wilson interval. Each reader here is checked against the one definition
(the Rust exports of ``corridor_vla._corridor``, which the SDK's contract file also holds, or
``corridor_vla.stats``)."""

from __future__ import annotations

import importlib.util
import inspect
import statistics
import sys
from pathlib import Path

import corridor_sdk
from corridor_sdk import anchors as sdk_anchors
from corridor_sdk import wire as sdk_wire

from corridor_vla import _corridor, reference, stats, study, torch_ops, wire
from corridor_vla import train as tr
from corridor_vla.data import load_dataset

REPO = Path(__file__).resolve().parents[3]
LEROBOT = REPO / "model" / "train" / "lerobot"
sys.path.insert(0, str(LEROBOT))


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"defined_once_{name}", REPO / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _default(f, name: str):
    return inspect.signature(f).parameters[name].default


def test_task_names_are_the_rust_exports():
    names = tuple(_corridor.TASK_NAMES)
    assert names == ("reach", "push", "pick_place")  # corridor::msg task ids 0, 1, 2
    assert wire.TASK_NAMES == names and tuple(study.TASKS) == names
    assert tuple(_script("heldout_eval").TASKS) == names
    assert sdk_wire.TASK_NAMES == names
    from corridor_lerobot import evaluate, export

    assert tuple(export.TASK_NAMES) == names
    assert evaluate.TASK_IDS == {n: i for i, n in enumerate(names)}


def test_the_rdp_epsilon_default_is_the_rust_one():
    eps = _corridor.DEFAULT_RDP_EPSILON
    assert eps == 1e-3 and wire.DEFAULT_RDP_EPSILON == eps and corridor_sdk.DEFAULT_EPSILON == eps
    assert tr.DEFAULTS["data"]["epsilon"] == eps
    assert tr.load_config(REPO / "model" / "train" / "configs" / "default.toml")["data"]["epsilon"] == eps
    assert _default(load_dataset, "epsilon") == eps and _default(torch_ops.select_anchors, "epsilon") == eps
    # The numpy selection is the SDK's (no extension there); the reference re-exports it.
    assert reference.select_anchors is sdk_anchors.select_anchors
    assert _default(sdk_anchors.select_anchors, "epsilon") == eps
    assert _default(sdk_anchors.select_anchors_one, "epsilon") == eps
    assert sdk_wire.CONTRACT["DEFAULT_RDP_EPSILON"] == eps


def test_the_lerobot_server_and_the_transport_bench_take_the_columns_from_the_contract():
    cols = _corridor.LAYOUT
    assert (wire.DPOS, wire.DROT, wire.GRIPPER, wire.DP, wire.D_MIN) == (slice(*cols["DPOS"]), slice(*cols["DROT"]), cols["GRIPPER"],
                                                                          slice(*cols["DP"]), cols["D_MIN"])
    tb = _script("transport_bench")
    acts, plan, anchors = tb.fixed_chunk()
    assert acts.shape == (tb.T, wire.DP.start) and (acts[:, wire.GRIPPER] == wire.GRIPPER_RANGE[0]).all()
    c = tb.chunk_dict(1, 0)
    assert c["actions"].shape == (tb.T, wire.D_MIN) and (c["actions"][:, wire.DP] == plan).all()


def test_one_wilson_interval_with_the_exact_normal_quantile():
    # Phi^-1(0.975) = 1.95996398454005423...; Z95 is within an ulp of it, as the stdlib's inverse CDF.
    assert abs(stats.Z95 - 1.95996398454005423) < 1e-15
    assert abs(stats.Z95 - statistics.NormalDist().inv_cdf(0.975)) < 1e-15
    assert study.wilson is stats.wilson
    from corridor_lerobot import evaluate

    assert evaluate.wilson(37, 100) == stats.wilson(37, 100)
    assert _script("heldout_eval").wilson(37, 100) == stats.wilson(37, 100)
    assert stats.wilson(0, 50)[0] == 0.0 and stats.wilson(50, 50)[1] == 1.0


def test_the_extension_rule_covers_every_contract_source():
    """make ext rebuilds the extension when any file it is compiled from changes."""
    import subprocess

    # -n -p: print make's database (the rule with its wildcards expanded) and run nothing.
    r = subprocess.run(["make", "-np", "--no-print-directory", "-C", str(REPO), "help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    rules = [line for line in r.stdout.splitlines() if line.startswith(".venv/.stamp-corridor-vla:")]
    assert rules, f"no rule for the extension's stamp in make's database ({len(r.stdout)} characters; stderr {r.stderr[-500:]!r})"
    rule = rules[0]
    deps = set(rule.split(":", 1)[1].split())
    sources = {str(p.relative_to(REPO)) for d in ("corridor/src", "model/train/src") for p in (REPO / d).rglob("*.rs")}
    assert sources and sources <= deps, sorted(sources - deps)

"""corridor_vla.sdk: the Python policy SDK.

Unit tests: what a policy returns is checked (ValueError naming the field), the plan and the
anchors it leaves out are derived (the anchors are exactly ``select_anchors`` on the planned Δp),
the chunk is written in place, the trigger answers as the Rust one.

Against the real executor (``corridor-executor``, MuJoCo, lockstep simulated time): a scripted
reach served by the SDK runs 3 episodes with every chunk accepted and no rejection; no executor is
a clear error within the timeout; a second chunk publisher is refused clearly. The binary is
looked up in ``$CORRIDOR_EXECUTOR``, ``$CARGO_TARGET_DIR/{release,debug}``, ``target/{release,debug}``;
missing, these tests skip, and fail under ``CORRIDOR_STRICT=1`` (``make test`` builds it first).
"""

from __future__ import annotations

import ctypes
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from corridor_vla import select_anchors, wire
from corridor_vla import sdk
from corridor_vla.wire import OBS_FLAG_EPISODE_START, OBS_FLAG_REQUEST_CHUNK

REPO = Path(__file__).resolve().parents[3]
STRICT = bool(os.environ.get("CORRIDOR_STRICT"))


def _missing(reason: str) -> None:
    if STRICT:
        pytest.fail(reason)
    pytest.skip(reason)


def _bin(name: str, build: str = "cargo build --release -p corridor-cli -p corridor-executor-app --bin corridor --bin corridor-executor") -> Path:
    """A built project binary: $CARGO_TARGET_DIR/{release,debug}, then target/{release,debug}."""
    roots = [Path(os.environ["CARGO_TARGET_DIR"])] if os.environ.get("CARGO_TARGET_DIR") else []
    roots.append(REPO / "target")
    for root in roots:
        for prof in ("release", "debug"):
            p = root / prof / name
            if p.exists():
                return p
    _missing(f"{name} not built ({build})")
    raise AssertionError("unreachable")


def _executor() -> Path:
    env = os.environ.get("CORRIDOR_EXECUTOR")
    if env:
        if not Path(env).exists():
            _missing(f"CORRIDOR_EXECUTOR={env} does not exist")
        return Path(env)
    return _bin("corridor-executor", "cargo build --release -p corridor-executor-app --bin corridor-executor")


def _iceoryx2() -> None:
    try:
        import iceoryx2  # noqa: F401
    except ImportError:
        _missing("the iceoryx2 Python package is not installed (scripts/requirements-train.txt)")


def _prefix(tag: str) -> str:
    return f"sdk-test-{tag}-{os.getpid()}-{time.monotonic_ns() % 10**9}"


def _steps(t: int, step=(0.002, -0.001, 0.0005)) -> np.ndarray:
    a = np.zeros((t, 7))
    a[:, 0:3] = step
    a[:, 6] = -1.0
    return a


# ---------------------------------------------------------------------------------------------
# Validation
@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: np.zeros((10, 6)), r"actions must have shape \(T, 7\).*got \(10, 6\)"),
        (lambda: np.zeros(7), r"actions must have shape \(T, 7\)"),
        (lambda: np.zeros((0, 7)), r"T = 0"),
        (lambda: _steps(wire.T_MAX + 1), rf"T = {wire.T_MAX + 1} steps, too many: at most T_MAX = {wire.T_MAX}"),
        (lambda: (lambda a: (a.__setitem__((2, 1), np.nan), a)[1])(_steps(10)), r"actions\[2, 1\] \(dpos y\) is not finite"),
        (lambda: (lambda a: (a.__setitem__((4, 3), np.inf), a)[1])(_steps(10)), r"actions\[4, 3\] \(drot x\) is not finite"),
        (lambda: (lambda a: (a.__setitem__((0, 0), 1e39), a)[1])(_steps(10)), r"actions\[0, 0\] \(dpos x\) is not finite"),
        (lambda: (lambda a: (a.__setitem__((5, 6), 1.5), a)[1])(_steps(10)), r"actions\[5, 6\] \(gripper\) = 1.5 is outside \[-1, 1\]"),
        (lambda: _steps(10, (0.06, 0.0, 0.0)), r"actions\[0, 0:3\] \(dpos\) has norm 0.06 m, more than 0.05 m"),
        (lambda: (lambda a: (a.__setitem__((3, slice(3, 6)), 0.6), a)[1])(_steps(10)), r"actions\[3, 3:6\] \(drot\) has norm"),
        (lambda: np.array([["a"] * 7]), r"actions must be a numeric array"),
        (lambda: (_steps(10), np.zeros((9, 3))), r"planned_dp must have shape \(T, 3\) = \(10, 3\).*got \(9, 3\)"),
        (lambda: (_steps(10), np.full((10, 3), np.nan)), r"planned_dp\[0, 0\] is not finite"),
        (lambda: (_steps(10), np.full((10, 3), 0.04)), r"planned_dp\[0\] has norm"),
        (lambda: sdk.Chunk(_steps(4), anchors=np.zeros((5, 3))), r"anchors has K = 5; K must be in 1..=min\(K_MAX = 8, T = 4\)"),
        (lambda: sdk.Chunk(_steps(4), anchors=np.zeros((2, 2))), r"anchors must have shape \(K, 3\)"),
        (lambda: sdk.Chunk(_steps(4), anchors=[[0, 0, np.nan]]), r"anchors\[0, 2\] is not finite"),
        (lambda: (_steps(4), None, None, None), r"tuple of 4 items"),
        (lambda: None, r"actions is None"),
    ],
)
def test_a_bad_chunk_is_a_value_error_naming_the_field(make, match):
    with pytest.raises(ValueError, match=match):
        sdk.prepare_chunk(make())


def test_k_out_of_range_and_bad_trigger_settings_are_errors():
    with pytest.raises(ValueError, match=r"k = 9 anchors not in 1..=8"):
        sdk.prepare_chunk(_steps(20), k=9)
    with pytest.raises(ValueError, match="mode must be 'lockstep' or 'async'"):
        sdk.Trigger("sometimes")
    with pytest.raises(ValueError, match=r"threshold = 1.5 not in \[0, 1\]"):
        sdk.Trigger("async", 1.5)


# ---------------------------------------------------------------------------------------------
# Derived plan and anchors
def _curvy(rng, t):
    v = np.cumsum(rng.normal(size=(t, 3)), axis=0) * 4e-4
    return v + rng.normal(size=(t, 3)) * 2e-4


@pytest.mark.parametrize("t, k", [(50, 3), (20, 3), (8, 5), (2, 3), (1, 3)])
def test_derived_anchors_are_select_anchors_on_the_planned_dp(rng, t, k):
    for _ in range(5):
        plan = _curvy(rng, t)
        acts = np.zeros((t, 7))
        acts[:, 0:3] = plan + rng.normal(size=(t, 3)) * 1e-4  # commanded differs: the plan is what counts
        pc = sdk.prepare_chunk((acts, plan), k=k)
        assert not pc.planned_derived and pc.anchors_derived
        sent = plan.astype(np.float32)  # the values on the wire, as the executor's monitor reads them
        idx, _ = select_anchors(sent.astype(np.float64)[None], min(k, t), "rdp", 1e-3)
        assert np.array_equal(pc.anchor_indices, idx[0])
        assert np.array_equal(pc.anchors, sent[idx[0]])
        assert pc.k == min(k, t) and pc.anchor_indices[-1] == t - 1
        assert np.array_equal(pc.planned_dp, sent)


def test_without_a_plan_the_commanded_dpos_is_the_plan(rng):
    acts = np.zeros((30, 7))
    acts[:, 0:3] = _curvy(rng, 30)
    acts[:, 3:6] = 0.01
    acts[:, 6] = np.linspace(-1, 1, 30)
    pc = sdk.prepare_chunk(acts)
    assert pc.planned_derived and pc.anchors_derived
    assert np.array_equal(pc.planned_dp, acts[:, 0:3].astype(np.float32))
    idx, _ = select_anchors(acts[:, 0:3].astype(np.float32).astype(np.float64)[None], 3, "rdp", 1e-3)
    assert np.array_equal(pc.anchors, acts[idx[0], 0:3].astype(np.float32))


def test_the_policys_own_plan_and_anchors_are_kept():
    acts = _steps(10)
    plan = np.tile([0.002, -0.001, 0.0], (10, 1))
    anchors = [[0.002, -0.001, 0.0], [0.001, 0.0, 0.0]]
    pc = sdk.prepare_chunk(sdk.Chunk(acts, plan, anchors))
    assert not pc.planned_derived and not pc.anchors_derived and pc.anchor_indices is None
    assert np.array_equal(pc.anchors, np.asarray(anchors, np.float32))


# ---------------------------------------------------------------------------------------------
# The chunk in the sample
def test_write_chunk_writes_in_place_with_the_stamps():
    buf = (ctypes.c_uint8 * ctypes.sizeof(wire.ActionChunk))()
    ctypes.memset(buf, 0xAB, len(buf))  # an old sample's bytes
    c = wire.ActionChunk.from_buffer(buf)  # a chunk over that memory, like the loaned payload
    acts = _steps(12)
    pc = sdk.prepare_chunk(acts)
    before = time.monotonic_ns()
    sdk.write_chunk(c, pc, seq=7, session=0x1234, obs_seq=41, obs_time_ns=2_050_000_000, obs_digest=0xD16E57)
    after = time.monotonic_ns()
    m = wire.ActionChunk.from_buffer_copy(bytes(buf))  # read back the bytes, not the object
    assert (m.seq, m.session, m.obs_seq, m.obs_time_ns, m.obs_digest) == (7, 0x1234, 41, 2_050_000_000, 0xD16E57)
    assert (m.t, m.d, m.k, m.flags, m.step_period_ns) == (12, 10, pc.k, 0, 50_000_000)
    assert before <= m.send_time_ns <= after
    a = np.ctypeslib.as_array(m.actions)
    assert np.array_equal(a[:12, 0:7], acts.astype(np.float32))
    assert np.array_equal(a[:12, wire.DP], acts[:, 0:3].astype(np.float32))
    assert not a[12:].any() and not a[:, 10:].any()  # the old bytes are gone
    assert np.array_equal(np.ctypeslib.as_array(m.anchors)[: pc.k], pc.anchors)
    assert not np.ctypeslib.as_array(m.anchors)[pc.k :].any()


def test_trigger_lockstep_answers_requests_and_episode_starts_async_the_threshold():
    ls = sdk.Trigger("lockstep")
    assert ls.decide(1, 0) is None  # nothing asked: no chunk, not even a first one
    assert ls.decide(1, OBS_FLAG_EPISODE_START) == "episode_start"
    assert ls.decide(2, OBS_FLAG_REQUEST_CHUNK) == "requested"
    ls.sent(2, 20)
    assert ls.decide(100, 0) is None
    tr = sdk.Trigger("async", 0.5)
    assert tr.decide(1, 0) == "no_chunk"
    tr.sent(1, 50)
    assert all(tr.decide(s, 0) is None for s in range(1, 26))
    assert tr.decide(26, 0) == "threshold"  # 25 of 50 steps left
    assert tr.decide(0, 0) == "sequence_reset"
    assert sdk.Trigger("async", 0.0).decide(5, 0) == "no_chunk"


def test_observation_view_reads_the_fields():
    o = wire.Observation()
    o.seq, o.time_ns, o.task_id, o.n_joints, o.flags = 9, 450_000_000, 0, 7, OBS_FLAG_REQUEST_CHUNK
    o.q[:7] = list(range(7))
    o.goal[:] = [0.5, 0.1, 0.2]
    o.gripper = -1.0
    v = sdk.ObservationView(o)
    assert v.seq == 9 and v.task == "reach" and v.requested and not v.episode_start
    assert v.q.shape == (7,) and np.array_equal(v.q, np.arange(7.0))
    assert np.array_equal(v.goal, [0.5, 0.1, 0.2]) and v.gripper == -1.0
    with pytest.raises(ValueError):
        v.goal[0] = 1.0  # read-only
    assert sdk.observation_problem(o) is None
    o.goal[1] = float("nan")
    assert sdk.observation_problem(o) == "non-finite goal"


# ---------------------------------------------------------------------------------------------
# Against the real executor
def test_no_executor_is_a_clear_error_not_a_hang():
    _iceoryx2()
    t0 = time.monotonic()
    with pytest.raises(sdk.ExecutorNotFoundError, match=r"no executor: .*/observation not found within 0.5 s.*--prefix"):
        sdk.serve(sdk.HoldPolicy(), prefix=_prefix("none"), connect_timeout_s=0.5)
    assert time.monotonic() - t0 < 5


def _start_executor(prefix: str, tmp: Path, *extra: str):
    exe = _executor()
    summary = tmp / f"{prefix}.json"
    proc = subprocess.Popen(
        [str(exe), "--prefix", prefix, "--output", "jsonl", "--summary-json", str(summary), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    return proc, summary


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()



def reach_rows(obs) -> np.ndarray:
    """20 rows of [dpos, drot, gripper] that close 30 % of the distance to the goal each step,
    at most 7.5 mm a step (ramped up over 4 steps from rest), gripper open: a scripted reach."""
    p = obs.ee_cmd_pos.copy()
    resting = np.all(np.abs(obs.qd) < 1e-3)
    out = np.zeros((20, 7))
    out[:, 6] = -1.0
    for i in range(20):
        d = 0.3 * (obs.goal - p)
        lim = 0.0075 * (min(1.0, (i + 1) / 4) if resting else 1.0)
        n = np.linalg.norm(d)
        if n > lim:
            d *= lim / n
        out[i, 0:3] = d
        p += d
    return out

class ScriptedReach(sdk.Policy):
    """Toward obs.goal from the commanded EE position: 30 % of the remaining distance per step,
    at most 7.5 mm (0.15 m/s), ramped up over 4 steps from rest; no plan, no anchors (the SDK
    derives both). Counts episode starts."""

    def __init__(self, own_plan: bool = False):
        self.own_plan = own_plan  # return Chunk(actions, planned_dp, anchors) instead
        self.resets = 0
        self.calls = 0

    def reset(self):
        self.resets += 1

    def act(self, obs):
        self.calls += 1
        assert obs.task == "reach" and obs.q.shape == (obs.n_joints,)
        out = reach_rows(obs)
        if self.own_plan:  # the plan is the command; anchors at the first, middle and last step
            return sdk.Chunk(out, planned_dp=out[:, 0:3], anchors=out[[0, 9, 19], 0:3])
        return out


@pytest.mark.parametrize("own_plan", [False, True], ids=["derived-plan-and-anchors", "policy-plan-and-anchors"])
def test_a_python_policy_drives_the_real_executor_in_lockstep(tmp_path, own_plan):
    _iceoryx2()
    prefix = _prefix("reach")
    proc, summary_path = _start_executor(prefix, tmp_path, "--plant", "mujoco", "--task", "reach", "--episodes", "3", "--clock",
                                         "sim", "--reset-latch-each-episode")
    try:
        pol = ScriptedReach(own_plan)
        s = sdk.serve(pol, prefix=prefix, mode="lockstep", connect_timeout_s=30, idle_timeout_s=20, duration_s=240)
        rc = proc.wait(timeout=60)
        out, err = proc.communicate(timeout=10)
    finally:
        _stop(proc)
    assert rc == 0, err[-3000:]
    rep = json.loads(summary_path.read_text())
    faults = rep["faults"]
    # Every episode ran to its end; every chunk was taken; nothing was rejected or went wrong.
    assert len(rep["episodes"]) == 3, rep["episodes"]
    assert rep["chunks_accepted"] == s.chunks_sent > 0, (rep["chunks_accepted"], s.to_dict())
    assert faults == {}, faults
    assert s.stop_reason.startswith("the executor left"), s.stop_reason
    assert s.chunks_unheard == 0 and s.bad_observations == 0
    assert s.first_seq == 1 and s.last_seq == s.chunks_sent and int(s.session, 16) != 0
    if own_plan:
        assert s.anchors_from_policy == s.chunks_sent and s.anchors_derived == s.planned_from_dpos == 0
        assert s.anchors == "given by the policy"
    else:
        assert s.anchors_derived == s.chunks_sent == s.planned_from_dpos and "follow your own plan" in s.anchors
    assert pol.calls == s.chunks_sent and pol.resets >= 2  # episode 0's start may precede our subscriber
    rate = rep["success_rate"]
    print(f"\nSDK scripted reach ({'own' if own_plan else 'derived'} plan/anchors): success {rate:.2f} over {len(rep['episodes'])} episodes, {rep['chunks_accepted']} chunks accepted, "
          f"act p50 {s.act_ms_p50} ms")
    assert rate == 1.0, rep["episodes"]


def test_a_second_chunk_publisher_is_refused_clearly(tmp_path):
    _iceoryx2()
    prefix = _prefix("second")
    proc, _ = _start_executor(prefix, tmp_path, "--plant", "mock", "--task", "reach", "--episodes", "3", "--clock", "wall")
    holder = None
    try:
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(sdk.__file__).parents[1]), os.environ.get("PYTHONPATH", "")])}
        holder = subprocess.Popen([sys.executable, "-m", "corridor_vla.sdk", "--example", "hold", "--mode", "async", "--prefix", prefix,
                                   "--connect-timeout-s", "30", "--seconds", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True, env=env)
        deadline = time.monotonic() + 30
        seen = ""
        while "policy session" not in seen:  # the holder has its publisher
            assert holder.poll() is None, holder.communicate()[1][-2000:]
            assert time.monotonic() < deadline, seen
            seen += holder.stderr.readline()
        with pytest.raises(sdk.ChunkPublisherTakenError, match=rf"another policy is already publishing chunks on {prefix}/chunk.*attached: .*pid {holder.pid} \(python"):
            sdk.serve(sdk.HoldPolicy(), prefix=prefix, mode="async", connect_timeout_s=10)
        assert holder.poll() is None  # the first one is unaffected
    finally:
        if holder is not None:
            _stop(holder)
        _stop(proc)


# ---------------------------------------------------------------------------------------------
# Contract checks and the CLI
def test_a_mirror_that_disagrees_with_the_exports_is_refused_at_start(monkeypatch):
    info = dict(sdk._corridor.MESSAGES["ActionChunk"], type_name="corridor::ActionChunk/v1")

    class Fake:
        MESSAGES = {**sdk._corridor.MESSAGES, "ActionChunk": info}

    monkeypatch.setattr(sdk, "_corridor", Fake)
    with pytest.raises(sdk.ContractError, match=r"ActionChunk: the mirror is corridor::ActionChunk/v4 \(4272 bytes\), the Rust "
                                                r"extension exports corridor::ActionChunk/v1"):
        sdk.serve(sdk.HoldPolicy(), prefix=_prefix("contract"), connect_timeout_s=0.2)


def test_a_service_of_another_type_is_a_contract_error(tmp_path, monkeypatch):
    _iceoryx2()
    prefix = _prefix("type")
    proc, _ = _start_executor(prefix, tmp_path, "--plant", "mock", "--task", "reach", "--episodes", "1", "--clock", "wall")
    try:
        fields = [(n, t) for n, t in wire.Observation._fields_] + [("extra", ctypes.c_uint64)]
        Longer = type("Observation", (ctypes.Structure,), {"_fields_": fields, "type_name": staticmethod(lambda: wire.Observation.type_name())})
        monkeypatch.setattr(sdk, "Observation", Longer)
        monkeypatch.setattr(sdk, "check_contract", lambda: None)  # past the start check: the service's own
        with pytest.raises(sdk.ContractError, match=rf"{prefix}/observation exists with another message type than "
                                                    rf"corridor::Observation/v3 \({ctypes.sizeof(Longer)} bytes\)"):
            sdk.serve(sdk.HoldPolicy(), prefix=prefix, connect_timeout_s=20)
    finally:
        _stop(proc)


def test_cli_without_executor_exits_3_with_one_line():
    _iceoryx2()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(sdk.__file__).parents[1]), os.environ.get("PYTHONPATH", "")])}
    r = subprocess.run([sys.executable, "-m", "corridor_vla.sdk", "--example", "line", "--prefix", _prefix("cli"), "--connect-timeout-s",
                        "0.3"], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 3, r.stderr
    assert "corridor_vla.sdk: error: no executor:" in r.stderr and "Traceback" not in r.stderr, r.stderr

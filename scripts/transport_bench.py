#!/usr/bin/env python3
"""Side-by-side transport bench (docs/sdk.md, "Transports side by side"): the same payload, the same machine, two processes.

    .venv/bin/python scripts/transport_bench.py [--iters 2000] [--warmup 200] [--gap-us 1000] \\
        [--json runs/transport_bench.json] [--md runs/transport_bench.md] [--only sdk,zenoh,lerobot,ws] \\
        [--sdk-idle wake|spin]

Payload: the real messages, ``ActionChunk`` (T = 50 steps, D = 10 float32 columns, K = 3 anchors)
and ``Observation`` (``corridor_vla.wire``, the mirrors of ``corridor::msg``). Two figures per
transport, one message in flight, ``--gap-us`` between samples (the receivers are idle when a
message comes, as between a robot's chunks), every time stamp ``time.monotonic_ns()`` /
``CLOCK_MONOTONIC``, which all processes of the machine share:

* **hand-off** (one way, policy -> executor): the policy process stamps the chunk, writes it and
  sends it; latency = the executor process's clock once it holds the chunk - the stamp. One
  chunk in flight: the next goes after the executor end acknowledged this one (untimed), so no
  chunk waits in a queue behind another or is dropped from one.
* **round trip**: the executor process stamps and sends an observation; the policy process
  answers at once with a fixed chunk (no inference); latency = the executor's clock once it holds
  the answer - the observation's stamp.

Transports:

(a) ``sdk``: the Python SDK over iceoryx2 (``corridor_vla.sdk``). Hand-off: the policy process
    (``sdk.Connection``) stamps before the loan, writes the chunk in place into the loaned sample
    (``sdk.write_chunk``) and sends it; the executor end (``corridor_vla.loopback.ExecutorEnd``,
    as corridor-ipc sizes the services) polls, yielding between tries, and copies it out. Round
    trip: the policy process runs the SDK's own serve loop (``sdk.serve``, lockstep, the policy
    returning a fixed ``Chunk`` with its plan and anchors, so the SDK's checks of every chunk
    are in the figure). ``--sdk-idle wake`` (default): the executor end notifies
    ``{prefix}/wake`` after each observation, as corridor-ipc's observation publisher does, and
    the serve loop blocks on it (``corridor_sdk.wake``); ``spin``: no wake-up service, the loop
    polls without sleeping (``poll_s = 0``, yielding), the figure before the wake-up existed. The
    row also has the serve loop's CPU while it waits for an observation (``idle_cpu_pct``: its
    process CPU time over 2 s before the first observation, in % of one core).
(b) ``zenoh``: ``corridor bridge bench`` (Rust: the policy's iceoryx2 -> policy bridge -> Zenoh TCP
    loopback -> robot bridge -> the executor's iceoryx2, bridges polling every 100 us), run as
    it is and its ``--json`` read back.
(c) ``lerobot``: LeRobot's own async-inference transport (its gRPC services and message types,
    pickled chunks), measured by ``.venv-lerobot/bin/python -m corridor_lerobot.bench_grpc``
    (model/train/lerobot). When that interpreter or module is missing the row says "not
    measured" and why; it is never estimated.
(d) ``ws``: a websocket + msgpack round trip like openpi's ``websocket_policy_server``: a
    ``websockets`` asyncio server (the policy), a synchronous ``websockets`` client (the
    executor), ``compression=None, max_size=None``, messages as dicts of numpy arrays packed the
    way openpi's ``msgpack_numpy`` packs them (``{b"__ndarray__": True, b"data", b"dtype",
    b"shape"}``); the server sends its metadata first, as openpi's does. Hand-off: the server
    pushes chunks, stamped before packing; the client unpacks, then stamps.

Output: a markdown table (p50/p90/p99 per figure and transport, and each transport's p50 over
(a)'s), the goals (a) >= 100x faster than (c) at p50, (a)'s round trip p50 <= 50 us and
p99 <= 200 us, (a)'s serve loop <= 2 % of a core while waiting, (b) <= 200 us p50, and the 1-minute load
average before and after each transport; the same as JSON with ``--json``.
"""

from __future__ import annotations

import argparse
import asyncio
import ctypes
import json
import os
import platform
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np

REPO = Path(__file__).resolve().parents[1]
T, K = 50, 3  # steps and anchors of the payload; its width D is the contract's D_MIN (wire())
PCTS = (50, 90, 99)


def load1() -> float:
    return round(os.getloadavg()[0], 2)


def quantiles(ns: List[int]) -> Dict[str, Any]:
    """p50/p90/p99/max in µs of the samples (the order statistic, no interpolation) and n."""
    if not ns:
        return {"n": 0}
    a = np.asarray(ns, dtype=np.float64) / 1e3
    out = {f"p{p}": round(float(np.percentile(a, p, method="inverted_cdf")), 2) for p in PCTS}
    out.update(max=round(float(a.max()), 2), n=len(ns))
    return out


def _py_env() -> Dict[str, str]:
    env = dict(os.environ)
    pkgs = [str(REPO / "model" / "train" / "python"), str(REPO / "sdk")]
    env["PYTHONPATH"] = os.pathsep.join(pkgs + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    return env


def _cpu_s(pid: int) -> float:
    """User + system CPU time (s) of process ``pid`` so far (/proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _child(role: str, a: argparse.Namespace, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--role", role, "--iters", str(a.iters), "--warmup", str(a.warmup),
           "--gap-us", str(a.gap_us), *extra]
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_py_env())


def _finish(p: subprocess.Popen, what: str, timeout: float = 20.0) -> None:
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate()
        raise RuntimeError(f"{what}: the child did not end within {timeout:g} s; stderr: {err[-1500:]}")
    if p.returncode != 0:
        raise RuntimeError(f"{what}: the child exited {p.returncode}: {err.strip()[-1500:]}")


def wire():
    """``corridor_vla.wire`` (the contract's column layout and mirrors), imported on first use:
    the parent puts the package on its path only after parsing its arguments."""
    from corridor_vla import wire as w

    return w


def fixed_chunk():
    """The chunk every policy here sends: T = 50 rows of a 2 mm/step straight line, the plan
    equal to the command, K = 3 anchors (first, middle, last step), gripper open."""
    w = wire()
    acts = np.zeros((T, w.DP.start), dtype=np.float32)  # the actions [dpos, drot, gripper], without the plan
    acts[:, w.DPOS.start] = 0.002
    acts[:, w.GRIPPER] = w.GRIPPER_RANGE[0]
    return acts, acts[:, w.DPOS].copy(), acts[[0, T // 2, T - 1], w.DPOS].copy()


def observation(seq: int, flags: int):
    from corridor_vla import wire

    o = wire.Observation()
    o.seq, o.episode, o.task_id, o.n_joints, o.flags = seq, 1, 0, 7, flags
    o.q[:7] = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8]
    o.ee_pos[:] = [0.4, 0.0, 0.4]
    o.ee_cmd_pos[:] = [0.4, 0.0, 0.4]
    o.ee_quat[0] = o.ee_cmd_quat[0] = 1.0
    o.goal[:] = [0.5, 0.1, 0.3]
    o.object[:] = [0.5, -0.1, 0.02]
    o.gripper = -1.0
    o.time_ns = time.monotonic_ns()
    return o


def _spin_until(deadline_s: float, f):
    """Poll f() until it returns not-None, yielding the CPU between tries (as the Rust bench's
    receivers do); None past the deadline."""
    while True:
        v = f()
        if v is not None:
            return v
        if time.monotonic() > deadline_s:
            return None
        os.sched_yield()


# ---------------------------------------------------------------------------------------------
# (a) the SDK over iceoryx2
def _sdk_handoff_policy(a) -> int:
    """Child: the policy process of the hand-off. One chunk in flight: W + N chunks written in
    place, each sent after the executor end acknowledged the previous one (an observation with
    its seq, untimed), so no chunk waits in a queue or is overwritten there."""
    from corridor_vla import sdk

    conn = sdk.Connection(a.prefix, connect_timeout_s=30)
    acts, plan, anchors = fixed_chunk()
    pc = sdk.prepare_chunk(sdk.Chunk(acts, plan, anchors))
    # The executor end subscribed before starting us; wait until iceoryx2 shows the subscriber.
    deadline = time.monotonic() + 30
    while conn.chunk_srv.dynamic_config.number_of_subscribers == 0:
        if time.monotonic() > deadline:
            print("no chunk subscriber", file=sys.stderr)
            return 1
        time.sleep(0.01)
    gap = a.gap_us * 1e-6
    lost = 0
    for i in range(a.warmup + a.iters):
        time.sleep(gap)
        t0 = time.monotonic_ns()

        def fill(c, i=i, t0=t0):
            sdk.write_chunk(c, pc, seq=i + 1, session=0xBE0C4B, obs_seq=0, obs_time_ns=0, obs_digest=0)
            c.send_time_ns = t0  # from before the loan: the in-place write is in the figure

        conn.send(fill)

        def acked(want=i + 1):
            o = conn.receive()
            return True if o is not None and o.seq == want else None

        if _spin_until(time.monotonic() + 2.0, acked) is None:
            lost += 1
    conn.close()
    print(json.dumps({"unacknowledged": lost}))
    return 0


def _sdk_serve_policy(a) -> int:
    """Child: the policy process of the round trip, the SDK's serve loop with a fixed chunk."""
    from corridor_vla import sdk

    acts, plan, anchors = fixed_chunk()
    ch = sdk.Chunk(acts, plan, anchors)
    s = sdk.serve(sdk.FunctionPolicy(lambda obs: ch), prefix=a.prefix, mode="lockstep", connect_timeout_s=30, idle_timeout_s=30,
                  poll_s=0.0)
    print(json.dumps(s.to_dict()))
    return 0


def bench_sdk(a) -> Dict[str, Any]:
    from corridor_vla.loopback import ExecutorEnd

    total = a.warmup + a.iters
    wake = a.sdk_idle == "wake"
    row: Dict[str, Any] = {"transport": "sdk-iceoryx2", "label": "(a) Python SDK over iceoryx2" + (", woken by events" if wake else ", polling"),
                           "sdk_idle": a.sdk_idle, "load_before": load1()}

    # hand-off
    prefix = f"tbench-sdk-{os.getpid()}-h"
    end = ExecutorEnd(prefix, create=True)
    p = _child("sdk-handoff-policy", a, "--prefix", prefix)
    lat: List[int] = []
    seen = 0
    try:
        def next_chunk():
            c = end.receive()
            if c is not None:
                return c
            return False if p.poll() is not None else None  # False: the policy is done, nothing more comes

        while seen < total:
            c = _spin_until(time.monotonic() + 60.0, next_chunk)
            if not c:
                break
            now = time.monotonic_ns()
            seen += 1
            if c.seq > a.warmup:
                lat.append(now - int(c.send_time_ns))
            ack = observation(int(c.seq), 0)
            end.publish(ack)
        _finish(p, "sdk hand-off policy")
    finally:
        end.close()
    row["handoff_us"] = quantiles(lat)
    row["handoff_lost"] = total - seen

    # round trip
    rtt, lost, row["idle_cpu_pct"] = _roundtrip(a, "sdk-serve-policy", wake, "r")
    row["roundtrip_us"] = quantiles(rtt)
    row["roundtrip_lost"] = lost
    row["load_after"] = load1()
    row["notes"] = ("hand-off: stamp before the loan, chunk written in place (sdk.write_chunk), sent, copied out by the executor end; "
                    "round trip through sdk.serve (lockstep) including its chunk checks (prepare_chunk), "
                    + ("blocked on {prefix}/wake between observations" if wake else "polling without sleeping (poll_s = 0)")
                    + f"; serve loop CPU while waiting {row['idle_cpu_pct']} % of a core")
    return row


def _roundtrip(a, role: str, wake: bool, tag: str):
    """The round trip against the policy child ``role``: observations published (and, with
    ``wake``, ``{prefix}/wake`` notified, as corridor-ipc does) by an executor end, each answered
    before the next. Returns the round trips (ns, after warm-up), the observations left
    unanswered, and the child's CPU while it waited for the first observation (% of a core)."""
    from corridor_vla.loopback import ExecutorEnd
    from corridor_vla.wire import OBS_FLAG_EPISODE_START, OBS_FLAG_REQUEST_CHUNK

    total = a.warmup + a.iters
    prefix = f"tbench-{tag}-{os.getpid()}-r"
    end = ExecutorEnd(prefix, create=True)
    notifier = None
    if wake:
        sys.path.insert(0, str(REPO / "sdk"))
        from corridor_sdk.wake import WakeNotifier

        notifier = WakeNotifier(prefix, node=end.node)  # before the policy connects, as an executor's
    p = _child(role, a, "--prefix", prefix)
    rtt: List[int] = []
    lost = 0
    try:
        def alive() -> None:
            if p.poll() is not None:
                raise RuntimeError(f"the policy ({role}) exited {p.returncode}: {p.communicate()[1][-1500:]}")

        end.wait_policy(60, alive)
        # Connected, nothing published yet: the policy waits.
        time.sleep(0.5)
        c0, t0 = _cpu_s(p.pid), time.monotonic()
        time.sleep(2.0)
        idle_cpu = round(100 * (_cpu_s(p.pid) - c0) / (time.monotonic() - t0), 2)
        gap = a.gap_us * 1e-6
        for i in range(total):
            time.sleep(gap)
            o = observation(i + 1, OBS_FLAG_REQUEST_CHUNK | (OBS_FLAG_EPISODE_START if i == 0 else 0))
            o.time_ns = time.monotonic_ns()
            end.publish(o)
            if notifier is not None:
                notifier.notify()
            want = i + 1

            def got():
                c = end.receive()
                if c is not None and c.obs_seq == want:
                    return time.monotonic_ns()
                return None

            t1 = _spin_until(time.monotonic() + 2.0, got)
            if t1 is None:
                alive()
                lost += 1
            elif i >= a.warmup:
                rtt.append(t1 - int(o.time_ns))
    finally:
        if notifier is not None:
            notifier.close()
        end.close()  # the policy sees its executor leave and returns
    _finish(p, f"policy ({role})")
    return rtt, lost, idle_cpu


def _floor_policy(a) -> int:
    """Child: the transport alone. Blocked on ``{prefix}/wake``; woken, it copies the newest
    observation out and answers with a chunk written once in advance (only its seq and the
    observation's seq and time set): no chunk checks, no digest, no serve loop."""
    from corridor_vla import sdk, wire

    sys.path.insert(0, str(REPO / "sdk"))
    from corridor_sdk.wake import ObservationWaiter

    conn = sdk.Connection(a.prefix, connect_timeout_s=30)
    waiter = ObservationWaiter(a.prefix, node=conn.node)
    acts, plan, anchors = fixed_chunk()
    proto = wire.ActionChunk()
    sdk.write_chunk(proto, sdk.prepare_chunk(sdk.Chunk(acts, plan, anchors)), seq=1, session=0xF100, obs_seq=0, obs_time_ns=0, obs_digest=0)
    size = ctypes.sizeof(proto)
    seq, last = 0, time.monotonic()
    while time.monotonic() - last < 30 and conn.executor_present():
        o = None
        while True:
            x = conn.receive()
            if x is None:
                break
            o = x
        if o is None:
            waiter.wait(0.05)
            continue
        last = time.monotonic()
        seq += 1

        def fill(c, o=o, seq=seq):
            ctypes.memmove(ctypes.addressof(c), ctypes.addressof(proto), size)
            c.seq, c.obs_seq, c.obs_time_ns = seq, o.seq, o.time_ns

        conn.send(fill)
    waiter.close()
    conn.close()
    print(json.dumps({"answered": seq}))
    return 0


def bench_floor(a) -> Dict[str, Any]:
    """(a0): the round trip of (a) without the SDK: the transport's floor from Python."""
    row: Dict[str, Any] = {"transport": "iceoryx2-floor", "label": "(a0) iceoryx2 from Python, woken by events, no SDK checks", "load_before": load1()}
    rtt, row["roundtrip_lost"], row["idle_cpu_pct"] = _roundtrip(a, "floor-policy", True, "floor")
    row["roundtrip_us"] = quantiles(rtt)
    row["load_after"] = load1()
    row["notes"] = ("round trip only: the policy process blocked on {prefix}/wake, the newest observation copied out, a chunk written "
                    f"in advance copied into the loan (no prepare_chunk, no digest); CPU while waiting {row['idle_cpu_pct']} % of a core")
    return row


# ---------------------------------------------------------------------------------------------
# (b) the Zenoh bridge
def bench_zenoh(a) -> Dict[str, Any]:
    row: Dict[str, Any] = {"transport": "zenoh-bridge", "label": "(b) corridor bridge over Zenoh (loopback)", "load_before": load1()}
    exe = Path(a.corridor_bin) if a.corridor_bin else REPO / "target" / "release" / "corridor"
    if not exe.exists():
        row["not_measured"] = f"{exe} not built (cargo build --release -p corridor-cli -p corridor-bridge --bin corridor --bin corridor-bridge)"
        return row
    with tempfile.TemporaryDirectory() as td:
        out = Path(td) / "bridge.json"
        cmd = [str(exe), "bridge", "bench", "--iters", str(a.iters), "--warmup", str(a.warmup), "--gap-us", str(a.gap_us), "--json", str(out)]
        row["command"] = " ".join(["./target/release/corridor"] + cmd[1:-2] + ["--json", "OUT.json"])
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        if r.returncode != 0 or not out.exists():
            row["not_measured"] = f"corridor bridge bench exited {r.returncode}: {(r.stderr or r.stdout).strip()[-500:]}"
            return row
        j = json.loads(out.read_text())
    row["handoff_us"] = {k: j["handoff_us"][k] for k in ("p50", "p90", "p99", "max", "n")}
    row["roundtrip_us"] = {k: j["round_trip_us"][k] for k in ("p50", "p90", "p99", "max", "n")}
    row["handoff_lost"] = row["roundtrip_lost"] = None
    row["lost"] = j["lost"]
    row["load_after"] = load1()
    row["notes"] = f"Rust bench playing both ends; bridges poll every {j['poll_us']} µs; HDR histogram quantiles (2 significant digits)"
    return row


# ---------------------------------------------------------------------------------------------
# (c) LeRobot's gRPC transport (another module measures it, in LeRobot's own venv)
def bench_lerobot(a) -> Dict[str, Any]:
    row: Dict[str, Any] = {"transport": "lerobot-grpc", "label": "(c) LeRobot async inference (gRPC + pickle)", "load_before": load1()}
    py = REPO / ".venv-lerobot" / "bin" / "python"
    if not py.exists():
        row["not_measured"] = f"{py.relative_to(REPO)} does not exist (bash scripts/setup_lerobot.sh)"
        return row
    env = dict(os.environ)
    lr = str(REPO / "model" / "train" / "lerobot")
    env["PYTHONPATH"] = os.pathsep.join([lr] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    r = subprocess.run([str(py), "-c", "import corridor_lerobot.bench_grpc"], capture_output=True, text=True, env=env, timeout=300)
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ["?"])[-1]
        row["not_measured"] = f"corridor_lerobot.bench_grpc does not import in .venv-lerobot ({last[:300]})"
        return row
    with tempfile.TemporaryDirectory() as td:
        out = Path(td) / "grpc.json"
        cmd = [str(py), "-m", "corridor_lerobot.bench_grpc", "--iters", str(a.iters), "--warmup", str(a.warmup), "--json", str(out)]
        row["command"] = f".venv-lerobot/bin/python -m corridor_lerobot.bench_grpc --iters {a.iters} --warmup {a.warmup} --json OUT.json"
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
        except subprocess.TimeoutExpired:
            row["not_measured"] = "corridor_lerobot.bench_grpc did not finish within 900 s"
            return row
        if r.returncode != 0 or not out.exists():
            row["not_measured"] = f"corridor_lerobot.bench_grpc exited {r.returncode}: {(r.stderr or r.stdout).strip()[-500:]}"
            return row
        j = json.loads(out.read_text())
    problems = [k for k in ("handoff_us", "roundtrip_us") if not all(isinstance(j.get(k, {}).get(p), (int, float)) for p in ("p50", "p90", "p99"))]
    if j.get("transport") != "lerobot-grpc" or problems:
        row["not_measured"] = f"corridor_lerobot.bench_grpc wrote an unexpected result (transport {j.get('transport')!r}, missing {problems})"
        return row
    row["handoff_us"] = {p: j["handoff_us"][p] for p in ("p50", "p90", "p99")}
    row["roundtrip_us"] = {p: j["roundtrip_us"][p] for p in ("p50", "p90", "p99")}
    row["iters"] = j.get("iters")
    row["reported_load"] = j.get("load")
    row["load_after"] = load1()
    row["notes"] = "measured by corridor_lerobot.bench_grpc (LeRobot's services and messages, pickled chunks)"
    return row


# ---------------------------------------------------------------------------------------------
# (d) websocket + msgpack, like openpi
def _pack_array(obj):
    # openpi_client.msgpack_numpy.pack_array, in substance
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype.kind in ("V", "O", "c"):
        raise ValueError(f"unsupported dtype: {obj.dtype}")
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": obj.tobytes(), b"dtype": obj.dtype.str, b"shape": obj.shape}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    return obj


def _unpack_array(obj):
    if b"__ndarray__" in obj:
        return np.ndarray(buffer=obj[b"data"], dtype=np.dtype(obj[b"dtype"]), shape=obj[b"shape"])
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


def _packb(x) -> bytes:
    import msgpack

    return msgpack.packb(x, default=_pack_array)


def _unpackb(b: bytes):
    import msgpack

    return msgpack.unpackb(b, object_hook=_unpack_array)


def _as_dict(msg) -> Dict[str, Any]:
    """A ctypes message as openpi would send it: its fields, arrays as numpy arrays."""
    import ctypes

    out: Dict[str, Any] = {}
    for name, _ in msg._fields_:
        v = getattr(msg, name)
        out[name] = np.ctypeslib.as_array(v).copy() if isinstance(v, ctypes.Array) else v
    return out


def chunk_dict(seq: int, obs_seq: int) -> Dict[str, Any]:
    acts, plan, anchors = fixed_chunk()
    w = wire()
    a10 = np.zeros((T, w.D_MIN), dtype=np.float32)
    a10[:, :acts.shape[1]] = acts
    a10[:, w.DP] = plan
    return {"seq": seq, "session": 0xBE0C4B, "obs_seq": obs_seq, "obs_time_ns": 0, "send_time_ns": 0, "step_period_ns": 50_000_000,
            "t": T, "d": w.D_MIN, "k": K, "actions": a10, "anchors": anchors}


def _ws_server(a) -> int:
    """Child: the policy as an openpi-style websocket server; prints its port, serves one client."""
    from websockets.asyncio.server import serve

    done: Optional[asyncio.Event] = None  # created inside the loop

    async def handler(ws):
        await ws.send(_packb({"policy": "fixed-chunk", "t": T, "d": wire().D_MIN, "k": K}))  # openpi sends metadata first
        async for raw in ws:
            msg = _unpackb(raw)
            if msg.get("cmd") == "handoff":  # push n chunks, one in flight: each after the client's ack
                gap = float(msg["gap_us"]) * 1e-6
                for i in range(int(msg["n"])):
                    await asyncio.sleep(gap)
                    c = chunk_dict(i + 1, 0)
                    c["send_time_ns"] = time.monotonic_ns()  # before packing: serialization is in the figure
                    await ws.send(_packb(c))
                    ack = _unpackb(await ws.recv())
                    assert ack.get("ack") == i + 1, ack
                continue
            if msg.get("cmd") == "quit":
                done.set()
                return
            c = chunk_dict(int(msg["seq"]), int(msg["seq"]))
            c["obs_time_ns"] = int(msg["time_ns"])
            c["send_time_ns"] = time.monotonic_ns()
            await ws.send(_packb(c))

    async def main():
        nonlocal done
        done = asyncio.Event()
        async with serve(handler, "127.0.0.1", 0, compression=None, max_size=None) as server:
            port = server.sockets[0].getsockname()[1]
            print(port, flush=True)
            try:
                await asyncio.wait_for(done.wait(), timeout=600)
            except asyncio.TimeoutError:
                return 1
        return 0

    return asyncio.run(main())


def bench_ws(a) -> Dict[str, Any]:
    row: Dict[str, Any] = {"transport": "websocket-msgpack", "label": "(d) websocket + msgpack (openpi-style)", "load_before": load1()}
    try:
        import msgpack  # noqa: F401
        import websockets  # noqa: F401
        from websockets.sync.client import connect
    except ImportError as e:
        row["not_measured"] = f"{e} (pip install -r scripts/requirements-train.txt)"
        return row
    from corridor_vla.wire import OBS_FLAG_REQUEST_CHUNK

    total = a.warmup + a.iters
    p = _child("ws-server", a)
    try:
        line = p.stdout.readline().strip()
        if not line.isdigit():
            raise RuntimeError(f"websocket server did not start: {p.communicate(timeout=10)[1][-1500:]}")
        port = int(line)
        with connect(f"ws://127.0.0.1:{port}", compression=None, max_size=None, open_timeout=30) as ws:
            meta = _unpackb(ws.recv())
            assert meta["t"] == T
            ws.socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            # hand-off: the server pushes total chunks
            ws.send(_packb({"cmd": "handoff", "n": total, "gap_us": a.gap_us}))
            lat: List[int] = []
            for _ in range(total):
                c = _unpackb(ws.recv(timeout=10))
                now = time.monotonic_ns()
                if c["seq"] > a.warmup:
                    lat.append(now - int(c["send_time_ns"]))
                assert c["actions"].shape == (T, wire().D_MIN) and c["anchors"].shape == (K, 3)
                ws.send(_packb({"ack": c["seq"]}))
            # round trip: observation dict -> chunk dict
            rtt: List[int] = []
            gap = a.gap_us * 1e-6
            for i in range(total):
                time.sleep(gap)
                o = _as_dict(observation(i + 1, OBS_FLAG_REQUEST_CHUNK))
                o["time_ns"] = t0 = time.monotonic_ns()
                ws.send(_packb(o))
                c = _unpackb(ws.recv(timeout=10))
                now = time.monotonic_ns()
                assert c["obs_seq"] == i + 1
                if i >= a.warmup:
                    rtt.append(now - t0)
            ws.send(_packb({"cmd": "quit"}))
        _finish(p, "websocket server")
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    row["handoff_us"] = quantiles(lat)
    row["roundtrip_us"] = quantiles(rtt)
    row["handoff_lost"] = row["roundtrip_lost"] = 0
    row["load_after"] = load1()
    row["notes"] = (f"websockets {websockets.__version__}, msgpack {'.'.join(map(str, msgpack.version))}; chunk {len(_packb(chunk_dict(1, 1)))} B "
                    f"and observation {len(_packb(_as_dict(observation(1, 0))))} B packed; TCP_NODELAY on both ends")
    return row


# ---------------------------------------------------------------------------------------------
# Report
def _fmt3(q: Optional[Dict[str, Any]]) -> str:
    if not q or "p50" not in q:
        return "—"
    return " / ".join(f"{q[f'p{p}']:,.1f}" for p in PCTS)


def _ratio(x: Optional[Dict[str, Any]], base: Optional[Dict[str, Any]]) -> str:
    if not x or not base or "p50" not in x or "p50" not in base or base["p50"] <= 0:
        return "—"
    return f"{x['p50'] / base['p50']:.1f}×"


def goals(rows: Dict[str, Dict[str, Any]]) -> List[Dict[str, Any]]:
    out = []
    a, b, c = rows.get("sdk"), rows.get("zenoh"), rows.get("lerobot")
    for fig in ("handoff_us", "roundtrip_us"):
        g = {"goal": f"(a) >= 100x faster than (c) at p50, {fig[:-3]}"}
        if a and c and "p50" in a.get(fig, {}) and "p50" in c.get(fig, {}):
            r = c[fig]["p50"] / a[fig]["p50"]
            g.update(ratio=round(r, 1), met=r >= 100)
        else:
            g.update(met=None, why="(c) or (a) not measured" + (f": {c['not_measured']}" if c and c.get("not_measured") else ""))
        out.append(g)
    rt = (a or {}).get("roundtrip_us", {})
    for q, bound in (("p50", 50), ("p99", 200)):
        g = {"goal": f"(a) round trip {q} <= {bound} us"}
        if q in rt:
            g.update(value=rt[q], unit="µs", met=rt[q] <= bound)
        else:
            g.update(met=None, why="(a) not measured")
        out.append(g)
    g = {"goal": "(a) serve loop CPU while waiting <= 2 % of a core"}
    if a and "idle_cpu_pct" in a:
        g.update(value=a["idle_cpu_pct"], unit="%", met=a["idle_cpu_pct"] <= 2)
    else:
        g.update(met=None, why="(a) not measured")
    out.append(g)
    for fig in ("handoff_us", "roundtrip_us"):
        g = {"goal": f"(b) <= 200 us p50, {fig[:-3]}"}
        if b and "p50" in b.get(fig, {}):
            g.update(p50_us=b[fig]["p50"], met=b[fig]["p50"] <= 200)
        else:
            g.update(met=None, why="(b) not measured")
        out.append(g)
    return out


def markdown(rep: Dict[str, Any]) -> str:
    rows = rep["rows"]
    base = rows.get("sdk", {})
    lines = ["| transport | hand-off p50 / p90 / p99 (µs) | round trip p50 / p90 / p99 (µs) | hand-off p50 ÷ (a) | round trip p50 ÷ (a) | load 1 min |",
             "|---|---|---|---|---|---|"]
    for key in ("sdk", "floor", "zenoh", "lerobot", "ws"):
        r = rows.get(key)
        if r is None:
            continue
        load = f"{r.get('load_before', '?')} → {r.get('load_after', '?')}"
        if r.get("not_measured"):
            lines.append(f"| {r['label']} | not measured ({r['not_measured']}) | — | — | — | {load} |")
            continue
        lines.append(f"| {r['label']} | {_fmt3(r.get('handoff_us'))} | {_fmt3(r.get('roundtrip_us'))} | "
                     f"{_ratio(r.get('handoff_us'), base.get('handoff_us'))} | {_ratio(r.get('roundtrip_us'), base.get('roundtrip_us'))} | {load} |")
    lines.append("")
    for g in rep["goals"]:
        if g["met"] is None:
            lines.append(f"- {g['goal']}: not evaluated ({g['why']})")
        elif "ratio" in g:
            lines.append(f"- {g['goal']}: {g['ratio']}× — {'met' if g['met'] else '**missed**'}")
        elif "value" in g:
            lines.append(f"- {g['goal']}: {g['value']} {g['unit']} — {'met' if g['met'] else '**missed**'}")
        else:
            lines.append(f"- {g['goal']}: {g['p50_us']} µs — {'met' if g['met'] else '**missed**'}")
    m = rep["machine"]
    lines.append(f"- machine: {m['cpus']} CPUs ({m['cpu']}), load average (1 min) {rep['load_start']} at the start, "
                 f"{rep['load_end']} at the end; {rep['iters']} samples per figure after {rep['warmup']} warm-up, {rep['gap_us']} µs apart")
    return "\n".join(lines)


def _cpu_name() -> str:
    try:
        for ln in Path("/proc/cpuinfo").read_text().splitlines():
            if ln.startswith("model name"):
                return ln.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


BENCHES = {"sdk": bench_sdk, "floor": bench_floor, "zenoh": bench_zenoh, "lerobot": bench_lerobot, "ws": bench_ws}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--iters", type=int, default=2000, help="measured samples per figure")
    ap.add_argument("--warmup", type=int, default=200, help="unmeasured samples first")
    ap.add_argument("--gap-us", type=int, default=1000, help="pause between samples (µs)")
    ap.add_argument("--only", default="sdk,zenoh,lerobot,ws", help="comma-separated subset of sdk,floor,zenoh,lerobot,ws")
    ap.add_argument("--corridor-bin", help="the corridor binary (default target/release/corridor)")
    ap.add_argument("--sdk-idle", choices=("wake", "spin"), default="wake",
                    help="(a)'s serve loop between observations: blocked on the executor end's wake-up, or polling without sleeping")
    ap.add_argument("--json", help="write the report as JSON here")
    ap.add_argument("--md", help="write the markdown table here")
    ap.add_argument("--role", help=argparse.SUPPRESS)
    ap.add_argument("--prefix", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.role:
        return {"sdk-handoff-policy": _sdk_handoff_policy, "sdk-serve-policy": _sdk_serve_policy, "floor-policy": _floor_policy,
                "ws-server": _ws_server}[a.role](a)
    if a.iters < 1 or a.warmup < 0 or a.gap_us < 0:
        ap.error("--iters >= 1, --warmup >= 0, --gap-us >= 0")
    sys.path.insert(0, str(REPO / "model" / "train" / "python"))
    which = [w.strip() for w in a.only.split(",") if w.strip()]
    bad = [w for w in which if w not in BENCHES]
    if bad:
        ap.error(f"--only: unknown {bad} (known: {sorted(BENCHES)})")
    rep: Dict[str, Any] = {"iters": a.iters, "warmup": a.warmup, "gap_us": a.gap_us, "payload": {"t": T, "d": wire().D_MIN, "k": K},
                           "machine": {"cpus": os.cpu_count(), "cpu": _cpu_name(), "nice": os.nice(0)},
                           "load_start": load1(), "started": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "rows": {}}
    for w in which:
        t0 = time.monotonic()
        try:
            row = BENCHES[w](a)
        except Exception as e:  # a failed measurement is reported as such, never filled in
            row = {"transport": w, "label": w, "not_measured": f"failed: {type(e).__name__}: {str(e)[:500]}", "load_before": None}
        row["seconds"] = round(time.monotonic() - t0, 1)
        rep["rows"][w] = row
        print(f"{w}: {json.dumps(row)}", file=sys.stderr, flush=True)
    rep["load_end"] = load1()
    rep["goals"] = goals(rep["rows"])
    md = markdown(rep)
    rep["markdown"] = md
    print(md)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(rep, indent=2) + "\n")
    if a.md:
        Path(a.md).parent.mkdir(parents=True, exist_ok=True)
        Path(a.md).write_text(md + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

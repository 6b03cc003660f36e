"""LeRobot's own async-inference transport, measured with the project's payload (T=50, D=10, K=3).

    .venv-lerobot/bin/python -m corridor_lerobot.bench_grpc --iters 2000 --warmup 200 --json OUT.json

Everything on the wire is the installed lerobot's: the ``transport.AsyncInference`` gRPC service
(``lerobot.transport.services_pb2_grpc``), its ``Observation`` / ``Actions`` / ``Empty``
messages, the observation streamed with ``lerobot.transport.utils.send_bytes_in_chunks`` and
reassembled with ``receive_bytes_in_chunks``, the channel options of ``grpc_channel_options``,
a server on ``grpc.server(ThreadPoolExecutor(max_workers=4))`` as ``lerobot.async_inference.
policy_server.serve`` builds it, and pickled ``TimedObservation`` / ``list[TimedAction]``
(``lerobot.async_inference.helpers``) with torch tensors, as ``RobotClient`` and
``PolicyServer`` pickle them. Only the model is left out: the server answers at once.

Two processes on loopback: this one (the robot client) starts the server (``--serve``, a child
process) and drives it. The payload is the project's chunk: T = 50 ``TimedAction``s whose
``action`` is a float32 tensor of D = 10 columns ``[dpos 3, drot 3, gripper, planned dp 3]``,
plus the K = 3 anchors (a float32 (3, 3) tensor), pickled together as ``(timed_actions,
anchors)``; the observation is a ``TimedObservation`` whose raw observation is a dict of floats
keyed like a LeRobot robot's (``q.0`` .. , one per value of the executor's ``Observation``).

- ``handoff_us``: one chunk from the server to the client. The client calls ``GetActions``; the
  server stamps ``time.monotonic_ns()`` when it has the chunk in hand, pickles it and returns it;
  the client stamps when it has unpickled it. Send stamp to receive stamp on the same clock
  (CLOCK_MONOTONIC is system-wide on Linux), so the request leg is not counted.
- ``roundtrip_us``: observation to chunk, LeRobot's way: the client's receiver thread waits in
  ``GetActions`` (a long poll, as ``RobotClient.receive_actions``) while the control loop sends
  the observation with ``SendObservations``; the server queues it (a ``Queue(maxsize=1)`` as
  ``PolicyServer``), its waiting ``GetActions`` pops it and answers with the chunk. From before
  the observation is pickled to the chunk unpickled in the receiver thread.

Output (also printed): ``{"transport": "lerobot-grpc", "handoff_us": {"p50", "p90", "p99"},
"roundtrip_us": {...}, "iters", "load"}`` (``load``: the 1-minute load average at the end),
plus descriptive extras (``payload``, ``lerobot``, ``grpc`` versions, ``chunk_bytes``).
"""

from __future__ import annotations

import argparse
import json
import os
import pickle  # nosec - LeRobot's own wire format
import queue
import subprocess
import sys
import threading
import time
from concurrent import futures
from pathlib import Path
from typing import Dict, List

import numpy as np

T, D, K = 50, 10, 3
ENV_DT = 0.05  # one chunk step, 50 ms
#: The executor's Observation, as a LeRobot robot's raw observation: one float per value.
OBS_FIELDS = [("q", 7), ("qd", 7), ("ee_pos", 3), ("ee_quat", 4), ("ee_cmd_pos", 3), ("ee_cmd_quat", 4), ("goal", 3),
              ("object", 3), ("gripper", 1), ("gripper_width", 1), ("task_id", 1)]


_BASE: dict = {}


def _chunk(stamp_ns: int, i0: int):
    """The server's answer, built as PolicyServer builds it: one (T, D) tensor from the "model"
    (made once here; a policy makes a new one per call) cut into T TimedActions."""
    import torch
    from lerobot.async_inference.helpers import TimedAction

    if "chunk" not in _BASE:
        _BASE["chunk"] = np.random.default_rng(0).normal(size=(T, D)).astype(np.float32) * 1e-3
    a = torch.from_numpy(_BASE["chunk"].copy())
    # TimedAction.timestamp is a float (seconds, as PolicyServer._time_action_chunk sets it);
    # the send stamp goes there in ns resolution through a float of seconds.
    t0 = stamp_ns / 1e9
    acts = [TimedAction(timestamp=t0 + i * ENV_DT, timestep=i0 + i, action=a[i]) for i in range(T)]
    anchors = a[[T // 3, 2 * T // 3, T - 1], 7:10].clone()
    return acts, anchors


def _observation(step: int):
    from lerobot.async_inference.helpers import TimedObservation

    if "obs" not in _BASE:  # what the robot read (not timed: reading the robot is no transport)
        rng = np.random.default_rng(1)
        raw = {}
        for name, n in OBS_FIELDS:
            for i in range(n):
                raw[name if n == 1 else f"{name}.{i}"] = float(rng.normal())
        raw["task"] = "reach the goal"
        _BASE["obs"] = raw
    return TimedObservation(timestamp=time.time(), timestep=step, observation=dict(_BASE["obs"]), must_go=True)


# ---------------------------------------------------------------------------------------------
# Server (the policy server's end, without a model)
def serve(port: int) -> int:
    import grpc
    from lerobot.transport import services_pb2, services_pb2_grpc
    from lerobot.transport.utils import receive_bytes_in_chunks

    class Servicer(services_pb2_grpc.AsyncInferenceServicer):
        def __init__(self):
            self.observation_queue: "queue.Queue" = queue.Queue(maxsize=1)
            self.shutdown_event = threading.Event()

        def Ready(self, request, context):  # noqa: N802
            return services_pb2.Empty()

        def SendPolicyInstructions(self, request, context):  # noqa: N802
            # the mode of the next GetActions calls: b"handoff" (answer at once) or b"roundtrip"
            self.mode = request.data.decode()
            return services_pb2.Empty()

        def SendObservations(self, request_iterator, context):  # noqa: N802
            received = receive_bytes_in_chunks(request_iterator, None, self.shutdown_event, "[bench]")
            obs = pickle.loads(received)  # nosec
            if self.observation_queue.full():
                try:
                    self.observation_queue.get_nowait()
                except queue.Empty:
                    pass
            self.observation_queue.put(obs)
            return services_pb2.Empty()

        def GetActions(self, request, context):  # noqa: N802
            if getattr(self, "mode", "handoff") == "handoff":
                step = 0
            else:
                try:
                    obs = self.observation_queue.get(timeout=2.0)
                except queue.Empty:
                    return services_pb2.Empty()
                step = obs.get_timestep()
            chunk = _chunk(time.monotonic_ns(), step)
            return services_pb2.Actions(data=pickle.dumps(chunk))  # nosec

    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    services_pb2_grpc.add_AsyncInferenceServicer_to_server(Servicer(), server)
    bound = server.add_insecure_port(f"127.0.0.1:{port}")
    server.start()
    print(json.dumps({"port": bound}), flush=True)
    try:
        sys.stdin.read()  # until the client closes our stdin (or dies)
    finally:
        server.stop(0)
    return 0


# ---------------------------------------------------------------------------------------------
# Client (the robot client's end)
def _pct(xs: List[float]) -> Dict[str, float]:
    a = np.asarray(xs, dtype=np.float64)
    return {p: round(float(np.percentile(a, q)), 1) for p, q in (("p50", 50), ("p90", 90), ("p99", 99))}


def run(iters: int, warmup: int) -> dict:
    import grpc
    import lerobot
    from lerobot.transport import services_pb2, services_pb2_grpc
    from lerobot.transport.utils import grpc_channel_options, send_bytes_in_chunks

    srv = subprocess.Popen([sys.executable, "-m", "corridor_lerobot.bench_grpc", "--serve", "--port", "0"],
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                           env=dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).resolve().parents[1]),
                                                                            os.environ.get("PYTHONPATH", "")])))
    try:
        line = srv.stdout.readline()
        if not line:
            raise RuntimeError(f"the gRPC server did not start (exit {srv.wait()})")
        port = json.loads(line)["port"]
        channel = grpc.insecure_channel(f"127.0.0.1:{port}", grpc_channel_options(initial_backoff=f"{ENV_DT:.4f}s"))
        stub = services_pb2_grpc.AsyncInferenceStub(channel)
        stub.Ready(services_pb2.Empty(), timeout=30)

        # (i) hand-off, server -> client
        stub.SendPolicyInstructions(services_pb2.PolicySetup(data=b"handoff"))
        handoff, nbytes = [], 0
        for i in range(warmup + iters):
            r = stub.GetActions(services_pb2.Empty())
            acts, anchors = pickle.loads(r.data)  # nosec
            t_recv = time.monotonic_ns()
            assert len(acts) == T and tuple(acts[0].get_action().shape) == (D,) and tuple(anchors.shape) == (K, 3)
            t_send = round(acts[0].get_timestamp() * 1e9)
            nbytes = len(r.data)
            if i >= warmup:
                handoff.append((t_recv - t_send) / 1e3)

        # (ii) observation -> chunk round trip, with a long-polling receiver thread
        stub.SendPolicyInstructions(services_pb2.PolicySetup(data=b"roundtrip"))
        got: "queue.Queue" = queue.Queue()
        running = threading.Event()
        running.set()

        def receive():
            while running.is_set():
                r = stub.GetActions(services_pb2.Empty())
                if len(r.data) == 0:
                    continue
                acts, anchors = pickle.loads(r.data)  # nosec
                got.put((time.monotonic_ns(), acts[0].get_timestep()))

        _observation(0)
        th = threading.Thread(target=receive, daemon=True)
        th.start()
        roundtrip = []
        time.sleep(0.05)  # the receiver is waiting in GetActions
        for i in range(warmup + iters):
            t0 = time.monotonic_ns()
            obs_bytes = pickle.dumps(_observation(i))  # nosec
            stub.SendObservations(send_bytes_in_chunks(obs_bytes, services_pb2.Observation, silent=True))
            t1, step = got.get(timeout=10)
            if step != i:
                raise RuntimeError(f"chunk for observation {step}, expected {i}")
            if i >= warmup:
                roundtrip.append((t1 - t0) / 1e3)
        running.clear()
        # one more observation lets the receiver's last GetActions return
        stub.SendObservations(send_bytes_in_chunks(pickle.dumps(_observation(-1)), services_pb2.Observation, silent=True))
        th.join(timeout=5)
        channel.close()
    finally:
        try:
            srv.stdin.close()
        except OSError:
            pass
        try:
            srv.wait(timeout=10)
        except subprocess.TimeoutExpired:
            srv.kill()
            srv.wait()
    return {
        "transport": "lerobot-grpc",
        "handoff_us": _pct(handoff),
        "roundtrip_us": _pct(roundtrip),
        "iters": iters,
        "load": round(os.getloadavg()[0], 2),
        "warmup": warmup,
        "payload": {"T": T, "D": D, "K": K, "chunk_bytes": nbytes, "observation_bytes": len(pickle.dumps(_observation(0)))},
        "lerobot": lerobot.__version__,
        "grpc": grpc.__version__,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m corridor_lerobot.bench_grpc", description=__doc__.split("\n\n")[0])
    ap.add_argument("--iters", type=int, default=2000, help="measured iterations of each measurement")
    ap.add_argument("--warmup", type=int, default=200, help="iterations run first and not counted")
    ap.add_argument("--json", type=Path, help="also write the result here")
    ap.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)  # the server process
    ap.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.serve:
        return serve(a.port)
    if a.iters < 1 or a.warmup < 0:
        ap.error("--iters must be >= 1 and --warmup >= 0")
    res = run(a.iters, a.warmup)
    text = json.dumps(res)
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""corridor_vla.zenoh_link: the bridge's wire format in Python, and the SDK over Zenoh.

Unit tests: the header is the one ``bridge/src/wire.rs`` documents (offsets, values from the Rust
layout tables), messages round-trip bit for bit, and every refusal reason of the Rust side is
one here (type name, size, layout hash, payload length, magic, version, header length, reserved,
truncation; random garbage never decodes).

Against the real processes: ``corridor-executor`` (MuJoCo, lockstep) and ``corridor bridge
robot`` on one iceoryx2 prefix, and a Python policy served by the SDK straight over Zenoh (no
iceoryx2, no Rust on its side): 3 reach episodes, every chunk accepted, nothing refused by the
Rust bridge, the executor's telemetry read back over Zenoh. Needs ``eclipse-zenoh`` and the binaries (``corridor``, ``corridor-executor``):
missing, these skip, and fail under ``CORRIDOR_STRICT=1``.
"""

from __future__ import annotations

import json
import os
import random
import socket
import struct
import subprocess
import time

import pytest

from corridor_vla import sdk, wire, zenoh_link as zl
from corridor_vla.wire import ActionChunk, Observation, Telemetry
from test_sdk import _bin, _missing, _stop


def _zenoh() -> None:
    try:
        import zenoh  # noqa: F401
    except ImportError:
        _missing("eclipse-zenoh not installed (pip install eclipse-zenoh==1.10.2)")


def _chunk() -> ActionChunk:
    c = ActionChunk()
    c.seq, c.session, c.t, c.d, c.k = 42, 0xDEADBEEF, 50, 10, 3
    c.actions[49][9] = -0.25
    c.anchors[2][0] = 1.5
    return c


def test_the_header_is_the_rust_one():
    h = zl.header(ActionChunk)
    assert len(h) == zl.HEADER_LEN == 72
    assert h[:4] == b"CVRB"
    assert struct.unpack_from("<HH", h, 4) == (1, 72)
    assert h[8:56] == b"corridor::ActionChunk/v3".ljust(48, b"\0")
    assert struct.unpack_from("<IIQ", h, 56) == (4264, 0, wire.ActionChunk.INFO["layout_hash"])
    for cls in (ActionChunk, Observation, Telemetry):
        assert zl.header(cls)[8:56].rstrip(b"\0").decode() == cls.type_name()


def test_messages_roundtrip_bit_for_bit():
    c = _chunk()
    b = zl.encode(c)
    assert len(b) == 72 + 4264
    d = zl.decode(ActionChunk, b)
    assert bytes(d) == bytes(c)
    o = Observation()
    o.seq, o.goal[1] = 7, 0.25
    assert bytes(zl.decode(Observation, zl.encode(o))) == bytes(o)


def _with(b: bytes, at: int, patch: bytes) -> bytes:
    return b[:at] + patch + b[at + len(patch):]


@pytest.mark.parametrize("reason,make", [
    ("truncated", lambda b: b[:71]),
    ("magic", lambda b: _with(b, 0, b"CVRA")),
    ("version", lambda b: _with(b, 4, struct.pack("<H", 2))),
    ("header_length", lambda b: _with(b, 6, struct.pack("<H", 64))),
    ("reserved", lambda b: _with(b, 60, struct.pack("<I", 1))),
    ("type_name", lambda b: _with(b, 8, b"corridor::Observation/v2")),
    ("type_name", lambda b: _with(b, 8 + 23, b"4")),
    ("size", lambda b: _with(b, 56, struct.pack("<I", 4248))),
    ("layout_hash", lambda b: _with(b, 64, struct.pack("<Q", wire.ActionChunk.INFO["layout_hash"] ^ 1))),
    ("payload_length", lambda b: b[:-1]),
    ("payload_length", lambda b: b + b"\0"),
])
def test_each_mismatch_is_refused_with_its_reason(reason, make):
    with pytest.raises(zl.WireError) as e:
        zl.decode(ActionChunk, make(zl.encode(_chunk())))
    assert e.value.reason == reason and reason in zl.REASONS


def test_garbage_never_decodes():
    rng = random.Random(7)
    good = zl.encode(_chunk())
    for i in range(2000):
        b = bytes(rng.getrandbits(8) for _ in range(rng.randrange(len(good) + 100)))
        if i % 2 and len(b) >= 8:
            b = good[:8] + b[8:]
        with pytest.raises(zl.WireError):
            zl.decode(ActionChunk, b)


def test_a_link_without_endpoints_and_a_wildcard_key_are_errors():
    _zenoh()
    with pytest.raises(ValueError, match="connect or listen"):
        zl.ZenohLink().config()
    with pytest.raises(ValueError, match="wildcards"):
        zl.ZenohConnection(zl.ZenohLink(connect=["tcp/127.0.0.1:9"], key_prefix="a/*"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_python_policy_on_zenoh_drives_the_executor_through_the_robot_bridge(tmp_path):
    _zenoh()
    corridor, executor = _bin("corridor"), _bin("corridor-executor")
    prefix = f"cvt_pyz_{os.getpid()}_{time.monotonic_ns() % 10**9}"
    key, port = f"cvt/{prefix}", _free_port()
    bridge_summary, exec_summary = tmp_path / "bridge.json", tmp_path / "executor.json"
    bridge = subprocess.Popen([str(corridor), "bridge", "robot", "--prefix", prefix, "--key-prefix", key, "--listen", f"tcp/127.0.0.1:{port}",
                               "--summary-json", str(bridge_summary)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    ex = subprocess.Popen([str(executor), "--prefix", prefix, "--plant", "mujoco", "--task", "reach", "--episodes", "3", "--clock", "sim",
                           "--reset-latch-each-episode", "--summary-json", str(exec_summary), "--output", "jsonl"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        link = zl.ZenohLink(connect=[f"tcp/127.0.0.1:{port}"], key_prefix=key)
        s = sdk.serve(sdk.LinePolicy(), prefix=prefix, mode="lockstep", connect_timeout_s=30, idle_timeout_s=3, duration_s=240, zenoh=link)
        rc = ex.wait(timeout=60)
        _, err = ex.communicate(timeout=10)
    finally:
        _stop(ex)
        _stop(bridge)
    assert rc == 0, err[-3000:]
    _, berr = bridge.communicate(timeout=10)
    assert bridge.returncode == 0, berr[-3000:]
    rep = json.loads(exec_summary.read_text())
    b = json.loads(bridge_summary.read_text())
    chunk_in = next(c for c in b["channels"] if c["channel"] == "chunk")
    print(f"\nSDK over Zenoh: success {rep['success_rate']:.2f} over {len(rep['episodes'])} episodes, {rep['chunks_accepted']} chunks accepted, "
          f"{s.chunks_sent} sent; robot bridge chunk channel {chunk_in}")
    assert s.transport == "zenoh" and s.refused == {} and s.bad_observations == 0
    assert len(rep["episodes"]) == 3 and rep["success_rate"] == 1.0, rep["episodes"]
    assert rep["faults"] == {}, rep["faults"]
    assert chunk_in["refused"] == {} and chunk_in["forwarded"] == s.chunks_sent == rep["chunks_accepted"] > 0, (chunk_in, s.to_dict())
    assert s.stop_reason.startswith("no observation for"), s.stop_reason
    # The executor's telemetry came over the bridge too: read, nothing refused.
    assert s.telemetry_records > 0 and s.executor_faults == {} and s.executor_states.get("nominal", 0) >= 2, s.to_dict()

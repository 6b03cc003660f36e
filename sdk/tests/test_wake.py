"""corridor_sdk.wake against the real executor (``corridor-executor --clock sim``, MuJoCo).

* While the executor waits for a policy it publishes nothing: a waiter blocked on
  ``{prefix}/wake`` the way the SDK's serve loop blocks (50 ms waits) is never woken and uses at
  most 2 % of a core (its process CPU time over 3 s of waiting).
* Once a policy is attached (here an observation subscriber and a chunk publisher that never
  sends, so the executor asks again every ``--chunk-wait-ms`` until it gives the policy up), the
  waiter is woken, the observations behind the wake-ups come in order, and none is published
  without waking it (a wait that times out while the executor runs finds no observation);
  after the executor is gone nothing wakes it.
* Without the service (no executor on the prefix) the waiter is a clear :class:`WakeError`.

The binary is looked up in ``$CORRIDOR_EXECUTOR``, ``$CARGO_TARGET_DIR/{release,debug}``,
``target/{release,debug}``; missing, these tests skip, and fail under ``CORRIDOR_STRICT=1``
(``make test`` builds it first).
"""

from __future__ import annotations

import ctypes
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

SDK = Path(__file__).resolve().parents[1]
REPO = SDK.parent
sys.path.insert(0, str(SDK))

from corridor_sdk.wake import ObservationWaiter, WakeError, service_name  # noqa: E402

from sdk_helpers import executor, missing as _missing, native_env  # noqa: E402


def _iox2():
    try:
        import iceoryx2
    except ImportError:
        _missing("the iceoryx2 Python package is not installed")
    return iceoryx2


def _wire():
    """The message mirrors (to read the observations the wake-ups announce)."""
    try:
        from corridor_sdk import wire  # type: ignore[attr-defined]
    except ImportError:
        try:
            sys.path.insert(0, str(REPO / "model" / "train" / "python"))
            from corridor_vla import wire
        except ImportError as e:
            _missing(f"no message mirrors (corridor_sdk.wire or corridor_vla.wire): {e}")
    return wire


def _executor() -> Path:
    return executor()


def _env() -> dict:
    return native_env(dict(os.environ))


def _prefix(tag: str) -> str:
    return f"wake-test-{tag}-{os.getpid()}-{time.monotonic_ns() % 10**9}"


def test_no_executor_no_wake_up_service_is_a_clear_error():
    _iox2()
    prefix = _prefix("none")
    with pytest.raises(WakeError, match=rf"no wake-up service {service_name(prefix)} .*corridor-executor"):
        ObservationWaiter(prefix, open_timeout_s=0.05)


def test_waiting_costs_no_cpu_and_every_observation_of_the_executor_wakes_the_waiter():
    iox2 = _iox2()
    wire = _wire()
    exe = _executor()
    prefix = _prefix("exec")
    wait_ms = 150
    proc = subprocess.Popen([str(exe), "--clock", "sim", "--prefix", prefix, "--task", "reach", "--episodes", "1",
                             "--policy-wait-s", "60", "--chunk-wait-ms", str(wait_ms)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=_env())
    try:
        try:
            waiter = ObservationWaiter(prefix, open_timeout_s=30)
        except WakeError:
            proc.kill()
            raise AssertionError(f"the executor created no wake-up service: {proc.communicate()[1][-1500:]}")

        # No policy yet: the executor publishes nothing. Wait as the serve loop does.
        woken = 0
        c0, t0 = time.process_time(), time.monotonic()
        while time.monotonic() - t0 < 3.0:
            woken += waiter.wait(0.05)
        cpu, wall = time.process_time() - c0, time.monotonic() - t0
        assert proc.poll() is None, f"the executor exited {proc.returncode}"
        assert woken == 0, f"woken {woken} times while the executor published nothing"
        assert cpu <= 0.02 * wall, f"waiting used {cpu * 1e3:.1f} ms of CPU in {wall:.2f} s ({100 * cpu / wall:.2f} % of a core)"

        # Attach as a policy that never answers: the executor asks, waits, asks again.
        node = iox2.NodeBuilder.new().config(iox2.config.default()).signal_handling_mode(iox2.SignalHandlingMode.Disabled).create(iox2.ServiceType.Ipc)
        obs_srv = node.service_builder(iox2.ServiceName.new(f"{prefix}/observation")).publish_subscribe(wire.Observation).open()
        chunk_srv = node.service_builder(iox2.ServiceName.new(f"{prefix}/chunk")).publish_subscribe(wire.ActionChunk).open()
        sub = obs_srv.subscriber_builder().buffer_size(4).create()
        pub = chunk_srv.publisher_builder().create()

        def pending():
            seqs = []
            while True:
                s = sub.receive()
                if s is None:
                    return seqs
                o = wire.Observation()
                ctypes.memmove(ctypes.addressof(o), s.payload_ptr, ctypes.sizeof(o))
                s.delete()
                seqs.append(int(o.seq))

        wakes, seen = 0, []
        deadline = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < deadline:
            if waiter.wait(1.0):
                wakes += 1
            elif proc.poll() is None:
                # A wait that timed out while the executor ran: nothing was published meanwhile.
                got = pending()
                assert not got, f"observations {got} published without waking the waiter"
            # The newest pending (a wake-up's observation may have been read after the one before).
            seen += pending()
        assert proc.poll() is not None, "the executor did not give the silent policy up within 60 s"
        seen += pending()
        assert wakes >= 3 and len(seen) >= 3, f"{wakes} wake-ups, observations seen: {seen}"
        assert seen == sorted(set(seen)), f"observations out of order or repeated: {seen}"
        # Gone: nothing wakes the waiter any more.
        waiter.wait(0)
        assert not waiter.wait(0.3)
        pub.delete()
        sub.delete()
        waiter.close()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()

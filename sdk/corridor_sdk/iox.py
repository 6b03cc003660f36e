"""The iceoryx2 transport: the executor's services opened from Python (official bindings).

The executor owns the services: :class:`Connection` opens them (waiting up to the connect
timeout for the executor to create them) and never creates them. Samples are copied out of the
shared memory at once (a service lends only 2 per subscriber); a chunk is written in place into
a loaned sample.
"""

from __future__ import annotations

import ctypes
import logging
import re
import time
from typing import Any, Callable, Dict, Optional

from . import wire
from .errors import ChunkPublisherTakenError, ContractError, ExecutorNotFoundError, SdkError
from .wake import ObservationWaiter, WakeError
from .wire import ActionChunk, Observation, Telemetry

log = logging.getLogger("corridor_sdk")

_NOT_INSTALLED = "the iceoryx2 Python package is not installed: pip install 'iceoryx2==0.10.*' (a dependency of corridor-sdk)"


def import_iceoryx2() -> Any:
    """The ``iceoryx2`` module, or :class:`SdkError` saying how to install it."""
    try:
        import iceoryx2
    except ImportError as e:
        raise SdkError(_NOT_INSTALLED) from e
    return iceoryx2


def new_node(iox2: Any) -> Any:
    """An iceoryx2 node with a config in code (iceoryx2's defaults, like corridor-ipc): no
    config-file search, no warning; no signal handlers (Ctrl-C stays Python's KeyboardInterrupt)."""
    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    return (iox2.NodeBuilder.new().config(iox2.config.default())
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled).create(iox2.ServiceType.Ipc))


def check_contract(names=("ActionChunk", "Observation", "Telemetry")) -> None:
    """The mirrors' type names and sizes are the contract's (ContractError otherwise)."""
    for name in names:
        cls, info = wire.MESSAGES[name], wire.CONTRACT["MESSAGES"][name]
        if cls.type_name() != info["type_name"] or ctypes.sizeof(cls) != info["size"]:
            raise ContractError(f"{name}: the mirror is {cls.type_name()} ({ctypes.sizeof(cls)} bytes), the contract file "
                                f"says {info['type_name']} ({info['size']} bytes): a corridor_sdk of mixed versions; reinstall it")


def _err_name(e: BaseException) -> str:
    return str(e.args[0]) if e.args else type(e).__name__


_TYPE_DETAIL = re.compile(r'type_name: StaticString<\d+> \{ len: \d+, data: "([^"]*)" \}, size: (\d+)')


def _check_service_type(srv: Any, cls: Any, name: str) -> None:
    """The service's payload type name and size are the mirror's. iceoryx2 0.10's Python
    TypeDetail has no getters, so they are read from its Debug text; iceoryx2 itself already
    refused an open with other type details (IncompatibleTypes)."""
    text = str(srv.static_config.message_type_details.payload)
    m = _TYPE_DETAIL.search(text)
    if m is None:
        return
    tn, size = m.group(1), int(m.group(2))
    if tn != cls.type_name() or size != ctypes.sizeof(cls):
        raise ContractError(f"{name} carries {tn} ({size} bytes); this SDK speaks {cls.type_name()} ({ctypes.sizeof(cls)} bytes)")


def take(subscriber: Any, cls: Any) -> Optional[Any]:
    """A copy of the oldest pending sample of ``subscriber`` as ``cls``, or None. The sample
    goes back at once (a service lends only 2 per subscriber)."""
    s = subscriber.receive()
    if s is None:
        return None
    m = cls()
    ctypes.memmove(ctypes.addressof(m), s.payload_ptr, ctypes.sizeof(m))
    s.delete()
    return m


def open_service(iox2: Any, node: Any, name: str, cls: Any, deadline: float, peer: str, not_found: Callable[[str], Exception]):
    """Open the publish-subscribe service ``name`` of ``cls`` that ``peer`` (the executor, the
    camera) creates, retrying until ``deadline``; then ``not_found(reason)`` is raised. A service of
    another type is a :class:`ContractError` at once."""
    while True:
        try:
            srv = node.service_builder(iox2.ServiceName.new(name)).publish_subscribe(cls).open()
        except iox2.PublishSubscribeOpenError as e:
            what = _err_name(e)
            if what == "IncompatibleTypes":
                raise ContractError(f"{name} exists with another message type than {cls.type_name()} "
                                    f"({ctypes.sizeof(cls)} bytes): {peer} and SDK are built from different contracts") from None
            if what not in ("DoesNotExist", "InsufficientPermissions", "ServiceInCorruptedState", "IsMarkedForDestruction",
                            "HangsInCreation"):
                raise SdkError(f"cannot open {name}: {what}") from None
            if time.monotonic() >= deadline:
                raise not_found(what) from None
            time.sleep(0.05)
            continue
        _check_service_type(srv, cls, name)
        return srv


#: The longest a wait on the executor's wake-up blocks: the serve loop's timeout and presence
#: checks run at least this often.
WAKE_TIMEOUT_S = 0.05


class Connection:
    """The node, the observation subscriber and the (single) chunk publisher on ``prefix``,
    the subscriber of the executor's telemetry (None when it cannot be had), and the listener of
    its observation wake-up ``{prefix}/wake`` (:mod:`corridor_sdk.wake`; None, polling, when the
    executor offers none)."""

    def __init__(self, prefix: str, connect_timeout_s: float = 10.0, takeover_timeout_s: float = 1.0):
        iox2 = import_iceoryx2()
        check_contract()
        self.iox2 = iox2
        self.prefix = prefix
        self.node = new_node(iox2)
        self.obs_name, self.chunk_name = f"{prefix}/observation", f"{prefix}/chunk"
        deadline = time.monotonic() + connect_timeout_s
        self.obs_srv = self._open(self.obs_name, Observation, deadline, connect_timeout_s)
        self.chunk_srv = self._open(self.chunk_name, ActionChunk, deadline, connect_timeout_s)
        maxp = self.chunk_srv.static_config.max_publishers
        if maxp != 1:
            raise ChunkPublisherTakenError(f"{self.chunk_name} admits {maxp} publishers, not 1: it was created by a program with "
                                           "other settings; stop it (or use another prefix)")
        # Before the two ports a lockstep executor waits for: it sends no record we miss.
        self.telemetry_name = f"{prefix}/telemetry"
        self.telemetry = self._telemetry_subscriber()
        self.publisher = self._chunk_publisher(takeover_timeout_s)
        # The waiter before the subscriber: a notification of the first observation is not missed.
        self.waiter = self._waiter()
        self.subscriber = self.obs_srv.subscriber_builder().buffer_size(4).create()

    def _waiter(self) -> Optional[ObservationWaiter]:
        """The listener of the executor's observation wake-up, or None (logged): an executor
        without it (an older one, a stand-in) is served by polling. Created with the other
        services, so one try, no wait."""
        try:
            return ObservationWaiter(self.prefix, node=self.node)
        except WakeError as e:
            log.info("no observation wake-up (%s): polling for observations", e)
            return None

    def _telemetry_subscriber(self):
        """The subscriber of the executor's telemetry, or None (warned): the feedback is a
        report, serving goes on without it. The executor creates its services together, so one
        try, no wait."""
        iox2 = self.iox2
        try:
            srv = open_service(iox2, self.node, self.telemetry_name, Telemetry, time.monotonic(), "executor", SdkError)
            sub = srv.subscriber_builder().buffer_size(4).create()
        except ContractError:
            raise
        except (SdkError, iox2.SubscriberCreateError) as e:
            log.warning("no executor feedback: cannot subscribe to %s (%s); serving without it", self.telemetry_name, _err_name(e))
            return None
        self.telemetry_srv = srv
        return sub

    def _open(self, name: str, cls: Any, deadline: float, timeout_s: float):
        return open_service(self.iox2, self.node, name, cls, deadline, "executor", lambda what: ExecutorNotFoundError(
            f"no executor: {name} not found within {timeout_s:g} s ({what}); start corridor-executor with --prefix {self.prefix}"))

    def _chunk_publisher(self, takeover_timeout_s: float):
        iox2 = self.iox2
        deadline = time.monotonic() + takeover_timeout_s
        while True:
            try:
                return self.chunk_srv.publisher_builder().create()
            except iox2.PublisherCreateError as e:
                if _err_name(e) != "ExceedsMaxSupportedPublishers":
                    raise SdkError(f"cannot publish on {self.chunk_name}: {_err_name(e)}") from None
            if time.monotonic() >= deadline:
                raise ChunkPublisherTakenError(
                    f"another policy is already publishing chunks on {self.chunk_name}; one commanding process per arm "
                    f"(the executor admits a single chunk publisher): stop it first (attached: {self._attached()})") from None
            # A SIGKILLed predecessor keeps its port until its dead node is cleaned up.
            self.chunk_srv.try_cleanup_dead_nodes()
            time.sleep(0.01)

    def _attached(self) -> str:
        """``pid N (executable), ...`` of the other processes attached to the chunk service (the
        Python bindings do not say which one holds the publisher; the executor is one of them)."""
        out = []
        try:
            st = self.iox2.ServiceType.Ipc
            me = self.node.id.value
            for state in self.chunk_srv.nodes:
                try:
                    view = state[0]
                    if view.id.value == me:
                        continue
                    d = view.details
                    m = re.search(r'data: "([^"]*)"', str(d.executable)) if d is not None else None
                    out.append(f"pid {view.id.pid(st)}" + (f" ({m.group(1)})" if m else ""))
                except Exception:  # a dead or inaccessible node
                    continue
        except Exception:
            pass
        return ", ".join(out) or "unknown"

    def receive(self) -> Optional[Observation]:
        """The oldest pending observation (a copy; the sample goes back at once), or None."""
        return take(self.subscriber, Observation)

    def wait(self, poll_s: float) -> None:
        """Wait for the next observation; :func:`corridor_sdk.serve` calls it when nothing is
        pending, then reads again (the one place the serve loop waits). With the executor's
        wake-up it blocks in the kernel until the executor notifies an observation, at most
        :data:`WAKE_TIMEOUT_S`; without it, it sleeps ``poll_s`` and the loop polls again."""
        if self.waiter is None:
            time.sleep(poll_s)
        else:
            self.waiter.wait(WAKE_TIMEOUT_S)

    def receive_telemetry(self) -> Optional[Telemetry]:
        """The oldest pending telemetry record (a copy), or None (also without a subscriber)."""
        return None if self.telemetry is None else take(self.telemetry, Telemetry)

    def send(self, fill: Callable[[ActionChunk], None]) -> bool:
        """Loan a chunk, let ``fill`` write it in place, send it; whether anyone heard it."""
        sample = self.publisher.loan_uninit()
        fill(ctypes.cast(sample.payload_ptr, ctypes.POINTER(ActionChunk)).contents)
        return bool(sample.assume_init().send())

    def refused(self) -> Dict[str, int]:
        return {}  # iceoryx2 matches the type itself

    def executor_present(self) -> bool:
        return self.obs_srv.dynamic_config.number_of_publishers > 0

    def close(self) -> None:
        if getattr(self, "waiter", None) is not None:
            self.waiter.close()
            self.waiter = None
        for a in ("subscriber", "publisher", "telemetry"):
            p = getattr(self, a, None)
            if p is not None:
                p.delete()
                setattr(self, a, None)

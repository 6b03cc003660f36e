"""Block until the executor publishes an observation, instead of polling for one.

The executor (``corridor-executor``, or ``corridor bridge`` relaying one) notifies the iceoryx2
event service ``{prefix}/wake`` after every observation it publishes on ``{prefix}/observation``
(``corridor_ipc::wake`` in the Rust workspace). :class:`ObservationWaiter` holds a listener of that
service; :meth:`ObservationWaiter.wait` blocks in the kernel until the next notification or the
timeout, so a policy waiting for its next observation costs no CPU and wakes as soon as one is
there::

    waiter = ObservationWaiter("corridor")
    while True:
        obs = receive()            # the newest pending observation, or None
        if obs is None:
            waiter.wait(0.05)      # True: woken by an observation; False: timed out
            continue
        ...

A notification says only that an observation was published: take the newest pending one after
waking, as without the waiter. Every notification pending when :meth:`~ObservationWaiter.wait`
returns is taken by it, so the next call blocks until the next observation; one published
between the receive and the wait is not lost (its notification is pending, the wait returns at
once).

:class:`WakeNotifier` is the executor's side, for stand-ins of the executor (benchmarks, tests):
it opens or creates the service with corridor-ipc's settings and notifies.

Needs only the iceoryx2 Python bindings (``iceoryx2==0.10.x``) and the standard library.
"""

from __future__ import annotations

import time
from typing import Any, Optional

# The service-name suffix and event id of corridor-ipc (ipc/src/wake.rs: WAKE_SERVICE,
# WAKE_OBSERVATION).
WAKE_SERVICE = "wake"
WAKE_OBSERVATION = 0
# The sizing corridor-ipc creates the service with (WAKE_NOTIFIERS; the listeners and nodes of
# ServicesConfig::default(): max_subscribers, max_nodes). Only WakeNotifier creates it here.
WAKE_NOTIFIERS = 2
WAKE_LISTENERS = 4
WAKE_NODES = 8

__all__ = ["WAKE_SERVICE", "WakeError", "ObservationWaiter", "WakeNotifier", "service_name"]


class WakeError(RuntimeError):
    """The wake-up service cannot be had (not there: no executor, or one without it)."""


def service_name(prefix: str) -> str:
    """``{prefix}/wake``, the name corridor-ipc gives the observation wake-up of ``prefix``."""
    return f"{prefix}/{WAKE_SERVICE}"


def _iox2() -> Any:
    try:
        import iceoryx2
    except ImportError as e:
        raise WakeError("the iceoryx2 Python package is not installed (pip install iceoryx2==0.10.0)") from e
    return iceoryx2


def _node(iox2: Any, node: Any) -> Any:
    if node is not None:
        return node
    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    # A config in code (no config-file search) and no signal handlers, like corridor-ipc.
    return (iox2.NodeBuilder.new().config(iox2.config.default())
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled).create(iox2.ServiceType.Ipc))


def _err_name(e: BaseException) -> str:
    return type(e).__name__ + (f" ({e})" if str(e) else "")


class ObservationWaiter:
    """A listener of ``{prefix}/wake``: :meth:`wait` blocks until the executor publishes an
    observation. ``node``: an iceoryx2 node of this process to create the port on (default: a
    node of its own). ``open_timeout_s``: how long to wait for the service to appear (the
    executor creates it with its other services); then :class:`WakeError`."""

    def __init__(self, prefix: str, node: Any = None, open_timeout_s: float = 0.0):
        iox2 = _iox2()
        self._iox2 = iox2
        self.name = service_name(prefix)
        self.node = _node(iox2, node)
        deadline = time.monotonic() + open_timeout_s
        while True:
            try:
                self._service = self.node.service_builder(iox2.ServiceName.new(self.name)).event().open()
                break
            except iox2.EventOpenError as e:
                if time.monotonic() >= deadline:
                    raise WakeError(f"no wake-up service {self.name} ({_err_name(e)}): is corridor-executor running "
                                    "with this prefix (a version that notifies observations)?") from None
                time.sleep(0.01)
        try:
            self._listener = self._service.listener_builder().create()
        except iox2.ListenerCreateError as e:
            raise WakeError(f"cannot listen on {self.name}: {_err_name(e)} (every listener slot taken?)") from None

    def wait(self, timeout_s: float) -> bool:
        """Block until an observation is published (True) or ``timeout_s`` passed (False); takes
        every notification pending. ``timeout_s <= 0`` does not block. A signal that interrupts
        the wait ends it early (False); Python then runs its handler (Ctrl-C: KeyboardInterrupt)."""
        if self._listener is None:
            raise WakeError(f"the waiter on {self.name} is closed")
        try:
            if timeout_s <= 0:
                got = self._listener.try_wait()
            else:
                got = self._listener.timed_wait(self._iox2.Duration.from_secs_f64(timeout_s))
        except self._iox2.ListenerWaitError as e:
            if "Interrupt" in _err_name(e):
                return False
            raise WakeError(f"waiting on {self.name} failed: {_err_name(e)}") from None
        return len(got) > 0

    def close(self) -> None:
        """Release the listener (also done when the process ends)."""
        if getattr(self, "_listener", None) is not None:
            self._listener.delete()
            self._listener = None

    def __enter__(self) -> "ObservationWaiter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class WakeNotifier:
    """The executor's side of ``{prefix}/wake``, for stand-ins of the executor: opens or creates
    the service with corridor-ipc's settings; :meth:`notify` after each observation published."""

    def __init__(self, prefix: str, node: Any = None):
        iox2 = _iox2()
        self.name = service_name(prefix)
        self.node = _node(iox2, node)
        srv = (self.node.service_builder(iox2.ServiceName.new(self.name)).event()
               .max_notifiers(WAKE_NOTIFIERS).max_listeners(WAKE_LISTENERS).max_nodes(WAKE_NODES).open_or_create())
        self._service = srv
        self._notifier = srv.notifier_builder().default_event_id(iox2.EventId.new(WAKE_OBSERVATION)).create()

    def notify(self) -> int:
        """Wake every listener; how many were notified."""
        return int(self._notifier.notify())

    def close(self) -> None:
        if getattr(self, "_notifier", None) is not None:
            self._notifier.delete()
            self._notifier = None

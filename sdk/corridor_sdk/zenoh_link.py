"""The corridor bridge's Zenoh wire format in Python, and a Zenoh transport for :mod:`corridor_sdk`.

A Python policy on a GPU host can talk to ``corridor bridge robot`` (on the robot host, next to
the executor) directly over Zenoh, with no Rust on the GPU host::

    # robot host
    corridor bridge robot --listen tcp/0.0.0.0:7447
    # GPU host
    python -m corridor_sdk --example line --zenoh-connect tcp/ROBOT_HOST:7447

Each message on a Zenoh key (``{key_prefix}/chunk``, ``/observation``, ``/telemetry``) is a
72-byte header and the raw bytes of the ``#[repr(C)]`` message, exactly as
``bridge/src/wire.rs`` lays it out (magic ``CVRB``, header version 1, header length 72, the type
name zero-padded to 48 bytes, payload size, 4 reserved zero bytes, layout hash; little-endian).
The type name, size and layout hash come from the Rust layout tables (:mod:`corridor_sdk.wire`),
so a mirror that drifts from the Rust contract is refused on both sides.

Needs the ``eclipse-zenoh`` package (1.10: ``pip install corridor-sdk[zenoh]``), imported only when a
Zenoh link is opened.
"""

from __future__ import annotations

import ctypes
import logging
import struct
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Callable, Optional, Sequence, Type

from .wire import ActionChunk, Observation, Telemetry

log = logging.getLogger("corridor_sdk.zenoh_link")

MAGIC = b"CVRB"
HEADER_VERSION = 1
TYPE_NAME_LEN = 48
HEADER_LEN = 72
# magic, version, header length, type name, payload size, reserved, layout hash
_HEADER = struct.Struct("<4sHH48sIIQ")
assert _HEADER.size == HEADER_LEN

#: Refusal reasons, as the Rust bridge names them (``corridor_bridge::Reason::name``).
REASONS = ("truncated", "magic", "version", "header_length", "reserved", "type_name", "size", "layout_hash", "payload_length")


class WireError(ValueError):
    """A Zenoh sample that is not a message of the expected type and layout; ``reason`` is one
    of :data:`REASONS`."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


def header(cls: Type[ctypes.Structure]) -> bytes:
    """The 72 header bytes of message class ``cls`` (:data:`corridor_sdk.wire.MESSAGES`)."""
    name = cls.type_name().encode()
    if len(name) > TYPE_NAME_LEN:
        raise ValueError(f"type name {cls.type_name()!r} longer than {TYPE_NAME_LEN} bytes")
    return _HEADER.pack(MAGIC, HEADER_VERSION, HEADER_LEN, name, ctypes.sizeof(cls), 0, cls.INFO["layout_hash"])


def encode(msg: ctypes.Structure) -> bytes:
    """Header and bytes of ``msg``, the form it takes on its Zenoh key."""
    return header(type(msg)) + bytes(memoryview(msg).cast("B"))


def decode(cls: Type[ctypes.Structure], data: bytes) -> ctypes.Structure:
    """A copy of the ``cls`` message in ``data``; :class:`WireError` unless the header is this
    side's (type name, size, layout hash) and exactly the declared payload follows."""
    if len(data) < HEADER_LEN:
        raise WireError("truncated", f"truncated: {len(data)} bytes, the header alone is {HEADER_LEN}")
    magic, version, hlen, name, size, reserved, lhash = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise WireError("magic", f"not a corridor bridge message (magic {magic!r})")
    if version != HEADER_VERSION:
        raise WireError("version", f"header version {version}, this side speaks {HEADER_VERSION}")
    if hlen != HEADER_LEN:
        raise WireError("header_length", f"header length {hlen}, expected {HEADER_LEN}")
    if reserved != 0:
        raise WireError("reserved", f"reserved header field is {reserved:#x}, expected 0")
    want = cls.type_name()
    if name != want.encode().ljust(TYPE_NAME_LEN, b"\0"):
        got = name.rstrip(b"\0").decode("utf-8", "replace")
        raise WireError("type_name", f"type name {got!r}, expected {want!r}")
    if size != ctypes.sizeof(cls):
        raise WireError("size", f"{want}: declared payload size {size} bytes, this side's is {ctypes.sizeof(cls)}")
    if lhash != cls.INFO["layout_hash"]:
        raise WireError("layout_hash", f"{want}: layout hash {lhash:#018x}, this side's is {cls.INFO['layout_hash']:#018x} "
                                       "(built from another wire contract)")
    if len(data) - HEADER_LEN != size:
        raise WireError("payload_length", f"payload of {len(data) - HEADER_LEN} bytes after the header, {size} declared")
    return cls.from_buffer_copy(data, HEADER_LEN)


@dataclass
class ZenohLink:
    """Where the policy's Zenoh session goes. ``connect``/``listen``: Zenoh endpoints
    (``tcp/host:7447``, ``tls/host:7447``); ``config_file``: a Zenoh JSON5 configuration (TLS,
    access control; the endpoints above override its own); ``key_prefix``: the robot bridge's
    ``--key-prefix``. Peer mode; as the Rust bridge, no multicast scouting and no automatic
    connection to peers announced by gossip, unless ``scouting``."""

    connect: Sequence[str] = ()
    listen: Sequence[str] = ()
    config_file: Optional[str] = None
    key_prefix: str = "corridor"
    scouting: bool = False

    def config(self) -> Any:
        import json

        import zenoh

        if not (self.connect or self.listen or self.config_file):
            raise ValueError("a Zenoh link needs connect or listen endpoints (e.g. tcp/ROBOT_HOST:7447), or a config file")
        c = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        if not self.config_file:
            c.insert_json5("mode", json.dumps("peer"))
        if self.connect:
            c.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.listen or not self.config_file:
            c.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        if not self.scouting:
            c.insert_json5("scouting/multicast/enabled", "false")
            c.insert_json5("scouting/gossip/autoconnect", '{"router": [], "peer": [], "client": []}')
        return c


@dataclass
class Refusals:
    """Counts refused samples per reason; logs the first of each reason once."""

    counts: Counter = field(default_factory=Counter)

    def refuse(self, what: str, e: WireError) -> None:
        if not self.counts[e.reason]:
            log.warning("refused a %s from Zenoh: %s (not used; further refusals for this reason are only counted)", what, e)
        self.counts[e.reason] += 1


class ZenohConnection:
    """The SDK's connection over Zenoh: observations from ``{key}/observation`` (a ring of 4,
    oldest dropped: the depth of the local service), the executor's telemetry from
    ``{key}/telemetry`` (the same ring; the robot bridge relays the newest record of each poll),
    chunks to ``{key}/chunk`` (real-time priority, sent at once, dropped rather than queued when
    the link is congested)."""

    def __init__(self, link: ZenohLink):
        try:
            import zenoh
        except ImportError as e:
            raise ImportError("the eclipse-zenoh package is not installed: pip install 'corridor-sdk[zenoh]' "
                              "(eclipse-zenoh 1.10, the version of the robot bridge)") from e
        self.zenoh = zenoh
        self.link = link
        for k in ("chunk", "observation", "telemetry"):
            key = f"{link.key_prefix}/{k}"
            try:
                zenoh.KeyExpr(key)
            except zenoh.ZError as e:
                raise ValueError(f"invalid Zenoh key {key!r} (from the key prefix): {e}") from None
            if "*" in key or "$" in key:
                raise ValueError(f"key prefix {link.key_prefix!r}: wildcards are not allowed (one concrete key per arm)")
        self.obs_name = f"zenoh {link.key_prefix}/observation"
        self.chunk_name = f"zenoh {link.key_prefix}/chunk"
        self.session = zenoh.open(link.config())
        self.refusals = Refusals()
        self.subscriber = self.session.declare_subscriber(f"{link.key_prefix}/observation", zenoh.handlers.RingChannel(4))
        self.telemetry_name = f"zenoh {link.key_prefix}/telemetry"
        self.telemetry = self.session.declare_subscriber(f"{link.key_prefix}/telemetry", zenoh.handlers.RingChannel(4))
        self.publisher = self.session.declare_publisher(f"{link.key_prefix}/chunk", congestion_control=zenoh.CongestionControl.DROP,
                                                        priority=zenoh.Priority.REAL_TIME, express=True)
        self._chunk = ActionChunk()

    def receive(self) -> Optional[Observation]:
        """The oldest pending observation that decodes, or None."""
        return self._receive(self.subscriber, Observation, "observation")

    def wait(self, timeout_s: float) -> None:
        """Wait for the next observation, at most ``timeout_s`` (see ``Connection.wait``): sleeps."""
        time.sleep(timeout_s)

    def receive_telemetry(self) -> Optional[Telemetry]:
        """The oldest pending telemetry record that decodes, or None."""
        return self._receive(self.telemetry, Telemetry, "telemetry record")

    def _receive(self, sub: Any, cls: Type[ctypes.Structure], what: str) -> Optional[Any]:
        while True:
            s = sub.handler.try_recv()
            if s is None:
                return None
            try:
                return decode(cls, s.payload.to_bytes())
            except WireError as e:
                self.refusals.refuse(what, e)

    def send(self, fill: Callable[[ActionChunk], None]) -> bool:
        """Fill a chunk and put it on Zenoh. Zenoh does not say who heard it: True."""
        fill(self._chunk)
        self.publisher.put(encode(self._chunk))
        return True

    def executor_present(self) -> bool:
        # Over a network the executor's absence is a silence, not a missing publisher: serve()'s
        # idle timeout ends the run; a link that drops and comes back is not an end.
        return True

    def refused(self) -> dict:
        return dict(self.refusals.counts)

    def close(self) -> None:
        for a in ("subscriber", "telemetry", "publisher"):
            p = getattr(self, a, None)
            if p is not None:
                p.undeclare()
                setattr(self, a, None)
        if getattr(self, "session", None) is not None:
            self.session.close()
            self.session = None

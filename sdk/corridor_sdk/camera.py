"""Camera frames for a vision policy (``corridor::msg::vision``): ``{prefix}/image``.

:class:`ImageSubscriber` receives the camera's frames (numpy views ``[V, H, W, 3]``) and
``frame_for(obs)`` picks the frame that may answer an observation by the rule of the Rust
``ImageFrame::check_for`` (:func:`frame_problem`: shape and cameras of the policy's
:class:`FrameSpec`, same episode, not of a later observation, at most ``max_age`` older; with
``max_age`` 0 only the observation's own frame).
"""

from __future__ import annotations

import ctypes
import logging
import math
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Deque, Optional, Sequence, Tuple, Union

import numpy as np

from . import wire
from .errors import CameraNotFoundError, NoFrameError
from .iox import check_contract, import_iceoryx2, new_node, open_service, take
from .wire import ImageFrame

log = logging.getLogger("corridor_sdk")


@dataclass(frozen=True)
class FrameSpec:
    """What a policy expects of its frames (``corridor::msg::FrameSpec``): the cameras' hash
    (``wire.cameras_hash`` of the names in view order), views, width, height, and the oldest
    frame it accepts, ``max_age_ns`` older than the observation (0: only its own frame)."""

    cameras_hash: int
    views: int
    width: int
    height: int
    max_age_ns: int = 0

    @property
    def bytes(self) -> int:
        return self.views * self.width * self.height * wire.IMAGE_CHANNELS

    @staticmethod
    def for_cameras(cameras: Sequence[str], width: int, height: int, max_age_ms: float = 0.0) -> "FrameSpec":
        """The spec of frames of these cameras (view order) and size."""
        return FrameSpec(wire.cameras_hash(cameras), len(cameras), int(width), int(height), _age_ns(max_age_ms))

    @staticmethod
    def from_manifest(bundle: Union[str, Path]) -> "FrameSpec":
        """The ``[image]`` table of a vision bundle's manifest (a bundle folder or its
        manifest.toml); ValueError when it has none."""
        import tomllib

        p = Path(bundle)
        if p.is_dir():
            p = p / "manifest.toml"
        with open(p, "rb") as f:
            man = tomllib.load(f)
        im = man.get("image")
        if im is None:
            raise ValueError(f"{p}: no [image] table (not a vision bundle)")
        spec = FrameSpec(int(im["cameras_hash"]), len(im["cameras"]), int(im["width"]), int(im["height"]), _age_ns(im.get("max_age_ms", 0.0)))
        if spec.cameras_hash != wire.cameras_hash(im["cameras"]):
            log.warning("%s: [image] cameras_hash %d is not the hash of its cameras %s", p, spec.cameras_hash, im["cameras"])
        return spec


def _age_ns(ms: float) -> int:
    ms = float(ms)
    if not (math.isfinite(ms) and ms >= 0.0):
        raise ValueError(f"max_age_ms = {ms}: expected milliseconds >= 0")
    return int(round(ms * 1e6))


class FrameError(ValueError):
    """Why a frame may not answer an observation (``corridor::msg::FrameError``); ``kind`` is one
    of ``bad_shape``, ``wrong_cameras``, ``other_episode``, ``from_the_future``, ``stale``."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


def frame_problem(frame: ImageFrame, obs: Any, spec: FrameSpec) -> Optional[FrameError]:
    """Why ``frame`` may not be used to answer ``obs`` (a ``wire.Observation`` or an
    :class:`ObservationView`), or None: the rule of ``ImageFrame::check_for``, in its order --
    shape within capacity, the spec's views, size and cameras, the observation's episode, not of a
    later observation, at most ``spec.max_age_ns`` older (with 0: only the observation's own)."""
    o = getattr(obs, "raw", obs)
    v, w, h = int(frame.views), int(frame.width), int(frame.height)
    if v == 0 or v > wire.VIEWS_MAX or w == 0 or h == 0 or w * h > wire.IMAGE_PIXELS_MAX:
        return FrameError("bad_shape", f"frame of {v} views of {w}x{h} is outside 1..={wire.VIEWS_MAX} views of at most "
                                       f"{wire.IMAGE_PIXELS_MAX} pixels")
    if (v, w, h, int(frame.cameras_hash)) != (spec.views, spec.width, spec.height, spec.cameras_hash):
        return FrameError("wrong_cameras", f"frame from cameras {int(frame.cameras_hash):#018x} ({v} views of {w}x{h}), the policy was "
                                           f"trained on {spec.cameras_hash:#018x} ({spec.views} views of {spec.width}x{spec.height})")
    if int(frame.episode) != int(o.episode):
        return FrameError("other_episode", f"frame belongs to episode {int(frame.episode)}, the observation to {int(o.episode)}")
    if int(frame.obs_seq) > int(o.seq) or int(frame.time_ns) > int(o.time_ns):
        return FrameError("from_the_future", f"frame shows observation {int(frame.obs_seq)}, later than {int(o.seq)}")
    age = int(o.time_ns) - int(frame.time_ns)
    if age > spec.max_age_ns or (spec.max_age_ns == 0 and int(frame.obs_seq) != int(o.seq)):
        return FrameError("stale", f"stale frame: it shows the scene {age / 1e6:.1f} ms before the observation")
    return None


def check_frame(frame: ImageFrame, obs: Any, spec: FrameSpec) -> None:
    """Raise the :class:`FrameError` of :func:`frame_problem`, if any."""
    e = frame_problem(frame, obs, spec)
    if e is not None:
        raise e


class FrameView:
    """One received frame (a private copy of the sample): :attr:`pixels` is a read-only numpy
    view ``[views, height, width, 3]`` uint8 of its image data; ``seq``, ``obs_seq``,
    ``time_ns``, ``send_time_ns``, ``cameras_hash``, ``episode``, ``views``, ``width``,
    ``height``; :attr:`raw` is the ctypes ``wire.ImageFrame``."""

    __slots__ = ("raw", "pixels")

    def __init__(self, raw: ImageFrame):
        self.raw = raw
        v, h, w = int(raw.views), int(raw.height), int(raw.width)
        n = v * h * w * wire.IMAGE_CHANNELS
        if not 0 < n <= ctypes.sizeof(raw.pixels):
            a = np.zeros((0, 0, 0, wire.IMAGE_CHANNELS), np.uint8)  # a frame of no or impossible shape (frame_problem says so)
        else:
            a = np.ctypeslib.as_array(raw.pixels)[:n].reshape(v, h, w, wire.IMAGE_CHANNELS)
        a.flags.writeable = False
        self.pixels = a

    seq = property(lambda self: int(self.raw.seq))
    obs_seq = property(lambda self: int(self.raw.obs_seq))
    time_ns = property(lambda self: int(self.raw.time_ns))
    send_time_ns = property(lambda self: int(self.raw.send_time_ns))
    cameras_hash = property(lambda self: int(self.raw.cameras_hash))
    episode = property(lambda self: int(self.raw.episode))
    views = property(lambda self: int(self.raw.views))
    width = property(lambda self: int(self.raw.width))
    height = property(lambda self: int(self.raw.height))

    def __repr__(self) -> str:
        return f"FrameView(seq={self.seq}, obs_seq={self.obs_seq}, episode={self.episode}, {self.views}x{self.height}x{self.width})"


class ImageSubscriber:
    """Subscriber of ``{prefix}/image``, the camera's frames, for a vision policy.

    The camera (``corridor-camera serve``) owns the service: this opens it, waiting up to
    ``connect_timeout_s`` for it to appear (:class:`CameraNotFoundError`). Received frames are
    copied out of the shared memory at once (the service lends 2 samples per subscriber) and the
    newest ``keep`` are kept; :meth:`frame_for` picks the one that may answer an observation.
    """

    def __init__(self, prefix: str, spec: FrameSpec, connect_timeout_s: float = 10.0, keep: int = 8, node: Any = None):
        iox2 = import_iceoryx2()
        check_contract(("ImageFrame",))
        self.iox2, self.prefix, self.spec = iox2, prefix, spec
        self.node = node or new_node(iox2)
        self.name = f"{prefix}/image"
        deadline = time.monotonic() + connect_timeout_s
        self.srv = open_service(iox2, self.node, self.name, ImageFrame, deadline, "camera", lambda what: CameraNotFoundError(
            f"no camera: {self.name} not found within {connect_timeout_s:g} s ({what}); start "
            f"corridor-camera serve --prefix {prefix} (and corridor-executor --publish-scene)"))
        self.subscriber = self.srv.subscriber_builder().buffer_size(4).create()
        self.frames: Deque[FrameView] = deque(maxlen=max(1, int(keep)))
        self.received = 0

    def camera_present(self) -> bool:
        """A publisher (the camera) is attached to the service."""
        return self.srv.dynamic_config.number_of_publishers > 0

    def receive(self) -> Optional[FrameView]:
        """The oldest pending frame (a copy; the sample goes back at once), or None. It is also
        kept for :meth:`frame_for`."""
        f = take(self.subscriber, ImageFrame)
        if f is None:
            return None
        v = FrameView(f)
        self.frames.append(v)
        self.received += 1
        return v

    def poll(self) -> int:
        """Take every pending frame; how many came."""
        n = 0
        while self.receive() is not None:
            n += 1
        return n

    def _pick(self, obs: Any, spec: FrameSpec) -> Tuple[Optional[FrameView], Optional[FrameError]]:
        first_err = None
        for v in reversed(self.frames):  # newest first
            e = frame_problem(v.raw, obs, spec)
            if e is None:
                return v, None
            first_err = first_err or e
        return None, first_err

    def frame_for(self, obs: Any, timeout_s: float = 0.0, poll_s: float = 0.0002, own_only: bool = False) -> FrameView:
        """The newest received frame that may answer ``obs`` (:func:`frame_problem` with the
        spec; ``own_only``: with ``max_age_ns`` 0, i.e. only the observation's own frame, as
        the Rust policy runner takes frames in lockstep), waiting up to ``timeout_s`` for it to
        come (the camera renders an observation's frame after the observation is sent).
        :class:`NoFrameError` saying why otherwise: no frame at all, or the newest frame's problem."""
        spec = FrameSpec(self.spec.cameras_hash, self.spec.views, self.spec.width, self.spec.height, 0) if own_only else self.spec
        deadline = time.monotonic() + timeout_s
        while True:
            self.poll()
            v, err = self._pick(obs, spec)
            if v is not None:
                return v
            if time.monotonic() >= deadline:
                o = getattr(obs, "raw", obs)
                why = str(err) if err is not None else f"no frame received on {self.name}"
                raise NoFrameError(f"no frame for observation {int(o.seq)} (episode {int(o.episode)}) within {timeout_s:g} s: {why}")
            time.sleep(poll_s)

    def close(self) -> None:
        if getattr(self, "subscriber", None) is not None:
            self.subscriber.delete()
            self.subscriber = None

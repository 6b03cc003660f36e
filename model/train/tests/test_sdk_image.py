"""corridor_sdk, the camera path of a vision policy: ``{prefix}/image`` frames over iceoryx2.

* The frame check (``sdk.frame_problem``) is the Rust ``ImageFrame::check_for``: the same verdict
  on every case of the camera's own test and on thousands of random frame/observation pairs
  (held against the Rust function through the extension's ``frame_check``).
* ``ImageSubscriber`` over real iceoryx2 (a camera played from Python, ``loopback.CameraEnd``,
  with corridor-ipc's settings): frames arrive as read-only numpy views [V, H, W, 3] of exactly
  the bytes sent; ``frame_for(obs)`` picks the observation's frame and says why there is none; no
  camera is a clear error within the timeout.
* ``serve(policy, frames=...)`` hands each observation its frame as ``obs.frame`` (the executor's
  end played from Python too), and leaves a request without a usable frame unanswered, counted.
* Against the real binaries (``corridor-executor --publish-scene`` + ``corridor-camera serve``,
  MuJoCo, lockstep): a Python reach policy that reads every chunk's frame runs its episodes with
  every chunk accepted and no frame missing. Missing binaries skip (fail under CORRIDOR_STRICT=1).
"""

from __future__ import annotations

import ctypes
import json
import os
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import corridor_sdk as sdk

from corridor_vla import _corridor, wire
from corridor_vla.wire import OBS_FLAG_EPISODE_START, OBS_FLAG_REQUEST_CHUNK

from test_sdk import REPO, _bin, _executor, _iceoryx2, _missing, _prefix, _stop, reach_rows  # noqa: F401

CAMS = ["front", "side"]
HASH = wire.cameras_hash(CAMS)
SPEC = sdk.FrameSpec(HASH, 2, 8, 6, 100_000_000)


def _obs(seq: int, time_ns: int, episode: int = 1, flags: int = 0) -> wire.Observation:
    o = wire.Observation()
    o.seq, o.time_ns, o.episode, o.n_joints, o.flags = seq, time_ns, episode, 7, flags
    o.ee_quat[0] = o.ee_cmd_quat[0] = 1.0
    return o


def _frame(obs_seq: int, time_ns: int, episode: int = 1, views: int = 2, width: int = 8, height: int = 6, chash: int = HASH,
           fill: int = 0) -> wire.ImageFrame:
    f = wire.ImageFrame()
    f.seq, f.obs_seq, f.time_ns, f.cameras_hash = obs_seq, obs_seq, time_ns, chash
    f.episode, f.views, f.width, f.height = episode, views, width, height
    n = views * width * height * 3
    if 0 < n <= ctypes.sizeof(f.pixels):
        np.ctypeslib.as_array(f.pixels)[:n] = (np.arange(n) + fill) % 256
    return f


def _rust(frame, obs, spec: sdk.FrameSpec):
    return _corridor.frame_check(bytes(frame), bytes(obs), spec.cameras_hash, spec.views, spec.width, spec.height, spec.max_age_ns)


def _kind(frame, obs, spec):
    e = sdk.frame_problem(frame, obs, spec)
    return None if e is None else e.kind


# ---------------------------------------------------------------------------------------------
# The rule
def test_the_frame_check_is_the_rust_one_on_the_cameras_cases():
    lockstep = sdk.FrameSpec(HASH, 2, 8, 6, 0)
    wall = sdk.FrameSpec(HASH, 2, 8, 6, 100_000_000)
    obs = _obs(11, 550_000_000)
    fa, fb = _frame(10, 500_000_000), _frame(11, 550_000_000)  # the previous observation's frame, its own
    cases = [
        (fb, obs, lockstep, None),
        (fa, obs, lockstep, "stale"),  # a frame of the previous observation is stale in lockstep
        (fa, obs, wall, None),  # a 50 ms old frame is young enough for a 100 ms bound
        (fa, obs, sdk.FrameSpec(HASH, 2, 8, 6, 40_000_000), "stale"),
        (fb, _obs(10, 500_000_000), wall, "from_the_future"),
        (fb, _obs(11, 550_000_000, episode=2), wall, "other_episode"),
        (_frame(11, 550_000_000, chash=wire.cameras_hash(["side", "front"])), obs, wall, "wrong_cameras"),
        (_frame(11, 550_000_000, width=16), obs, wall, "wrong_cameras"),
        (_frame(11, 550_000_000, views=3), obs, wall, "bad_shape"),
        (_frame(11, 550_000_000, views=0), obs, wall, "bad_shape"),
        (_frame(11, 550_000_000, width=97, height=96), obs, wall, "bad_shape"),
    ]
    for i, (f, o, spec, want) in enumerate(cases):
        assert _rust(f, o, spec) == want, (i, "the Rust verdict is not the expected one")
        assert _kind(f, o, spec) == want, (i, str(sdk.frame_problem(f, o, spec)))
    with pytest.raises(sdk.FrameError, match=r"stale frame: it shows the scene 50.0 ms before the observation"):
        sdk.check_frame(fa, obs, lockstep)
    sdk.check_frame(fb, obs, lockstep)


def test_the_frame_check_agrees_with_rust_on_random_pairs():
    rng = np.random.default_rng(16)
    kinds = {}
    for _ in range(3000):
        seq = int(rng.integers(1, 50))
        o = _obs(seq, seq * 50_000_000 + int(rng.integers(-2, 3)), episode=int(rng.integers(1, 3)))
        fs = max(0, seq + int(rng.integers(-4, 3)))
        f = _frame(fs, max(0, fs * 50_000_000 + int(rng.integers(-2, 3)) * int(rng.integers(0, 2))), episode=int(rng.integers(1, 3)),
                   views=int(rng.choice([0, 1, 2, 2, 2, 3])), width=int(rng.choice([8, 8, 8, 16, 200])), height=6,
                   chash=int(rng.choice([HASH, HASH, HASH, 7])))
        f.obs_seq = fs
        spec = sdk.FrameSpec(HASH, 2, 8, 6, int(rng.choice([0, 0, 50_000_000, 100_000_000, 120_000_000])))
        want = _rust(f, o, spec)
        assert _kind(f, o, spec) == want, (bytes(f)[:64], seq, spec)
        kinds[want] = kinds.get(want, 0) + 1
    # every verdict came up often enough for the agreement to mean something
    assert set(kinds) == {None, "bad_shape", "wrong_cameras", "stale", "from_the_future", "other_episode"}, kinds
    assert min(kinds.values()) >= 50, kinds


def test_frame_spec_from_a_vision_manifest(tmp_path):
    (tmp_path / "manifest.toml").write_text(
        f'[image]\ninput = "image"\ncameras = ["front", "side"]\nwidth = 64\nheight = 48\ncameras_hash = {HASH}\nmax_age_ms = 100.0\n')
    assert sdk.FrameSpec.from_manifest(tmp_path) == sdk.FrameSpec(HASH, 2, 64, 48, 100_000_000)
    assert sdk.FrameSpec.for_cameras(CAMS, 64, 48, 100.0) == sdk.FrameSpec.from_manifest(tmp_path / "manifest.toml")
    assert sdk.FrameSpec.for_cameras(CAMS, 64, 48).bytes == 2 * 64 * 48 * 3
    (tmp_path / "manifest.toml").write_text("[state]\nfields = []\n")
    with pytest.raises(ValueError, match=r"no \[image\] table"):
        sdk.FrameSpec.from_manifest(tmp_path)


# ---------------------------------------------------------------------------------------------
# Over iceoryx2
def test_image_subscriber_receives_frames_as_numpy_views():
    _iceoryx2()
    from corridor_vla.loopback import CameraEnd

    prefix = _prefix("img")
    cam = CameraEnd(prefix)
    sub = sdk.ImageSubscriber(prefix, sdk.FrameSpec(HASH, 2, 8, 6, 0), connect_timeout_s=5)
    try:
        assert sub.camera_present()
        with pytest.raises(sdk.NoFrameError, match=rf"no frame received on {prefix}/image"):
            sub.frame_for(_obs(10, 500_000_000), timeout_s=0.05)
        rng = np.random.default_rng(1)
        sent = [rng.integers(0, 256, (2, 6, 8, 3), dtype=np.uint8) for _ in range(3)]
        for i, px in enumerate(sent):
            cam.publish_views(px, seq=i + 1, obs_seq=10 + i, time_ns=(10 + i) * 50_000_000, episode=1, cameras_hash=HASH)
        got = []
        deadline = time.monotonic() + 5
        while len(got) < 3 and time.monotonic() < deadline:
            v = sub.receive()
            if v is not None:
                got.append(v)
        assert [v.obs_seq for v in got] == [10, 11, 12]
        for v, px in zip(got, sent):
            assert v.pixels.shape == (2, 6, 8, 3) and v.pixels.dtype == np.uint8 and np.array_equal(v.pixels, px)
            assert (v.views, v.width, v.height, v.cameras_hash, v.episode) == (2, 8, 6, HASH, 1) and v.send_time_ns > 0
            with pytest.raises(ValueError):
                v.pixels[0, 0, 0, 0] = 1  # read-only
        # the observation's own frame, among those received
        assert sub.frame_for(_obs(11, 550_000_000)).obs_seq == 11
        assert sub.frame_for(_obs(12, 600_000_000)).obs_seq == 12
        with pytest.raises(sdk.NoFrameError, match=r"observation 13 .*stale frame: it shows the scene 50.0 ms"):
            sub.frame_for(_obs(13, 650_000_000), timeout_s=0.05)
        with pytest.raises(sdk.NoFrameError, match="episode"):
            sub.frame_for(_obs(12, 600_000_000, episode=2))
        # a frame that comes while frame_for waits for it
        threading.Timer(0.1, lambda: cam.publish_views(sent[0], seq=4, obs_seq=13, time_ns=650_000_000, episode=1,
                                                       cameras_hash=HASH)).start()
        assert sub.frame_for(_obs(13, 650_000_000), timeout_s=5).seq == 4
    finally:
        sub.close()
        cam.close()


def test_no_camera_is_a_clear_error_not_a_hang():
    _iceoryx2()
    t0 = time.monotonic()
    with pytest.raises(sdk.CameraNotFoundError, match=r"no camera: .*/image not found within 0.3 s.*corridor-camera serve"):
        sdk.ImageSubscriber(_prefix("nocam"), SPEC, connect_timeout_s=0.3)
    assert time.monotonic() - t0 < 5


class _FramePolicy(sdk.Policy):
    """Records the frame each observation came with; its chunk says which frame it saw."""

    def __init__(self):
        self.seen = []

    def act(self, obs):
        f = obs.frame
        self.seen.append((obs.seq, None if f is None else f.obs_seq, None if f is None else int(f.pixels.sum())))
        a = np.zeros((10, 7))
        a[:, 6] = -1.0
        a[:, 0] = 1e-4 * (f.pixels[0, 0, 0, 0] if f is not None else 0)
        return a


def test_serve_hands_each_observation_its_frame():
    _iceoryx2()
    from corridor_vla.loopback import CameraEnd, ExecutorEnd

    prefix = _prefix("serveimg")
    end = ExecutorEnd(prefix, create=True)
    cam = CameraEnd(prefix)
    frames = sdk.ImageSubscriber(prefix, sdk.FrameSpec(HASH, 2, 8, 6, 100_000_000), connect_timeout_s=5)
    pol = _FramePolicy()
    result = {}

    def run():
        result["s"] = sdk.serve(pol, prefix=prefix, mode="lockstep", frames=frames, frame_timeout_s=0.3, max_chunks=4,
                                connect_timeout_s=10, idle_timeout_s=10)

    th = threading.Thread(target=run)
    th.start()
    try:
        end.wait_policy(10)
        obs = [_obs(i, i * 50_000_000, flags=OBS_FLAG_REQUEST_CHUNK | (OBS_FLAG_EPISODE_START if i == 1 else 0)) for i in range(1, 6)]
        pix = {o.seq: np.full((2, 6, 8, 3), 10 * o.seq, np.uint8) for o in obs}

        def before(i):
            o = obs[i]
            if o.seq != 3:  # observation 3 gets no frame of its own: the previous one is stale in lockstep
                cam.publish_views(pix[o.seq], seq=o.seq, obs_seq=o.seq, time_ns=o.time_ns, episode=1, cameras_hash=HASH)

        got = {}
        for i, o in enumerate(obs):
            before(i)
            end.publish(o)
            if o.seq == 3:
                time.sleep(0.6)  # past the frame timeout: not answered
                continue
            c = end.chunk_for(o.seq, timeout_s=10)
            got[o.seq] = float(np.ctypeslib.as_array(c.actions)[0, 0])
        th.join(timeout=20)
    finally:
        frames.close()
        cam.close()
        end.close()
    s = result["s"]
    assert s.frames_missing == 1 and s.chunks_sent == 4, s.to_dict()
    assert [(q, f) for q, f, _ in pol.seen] == [(1, 1), (2, 2), (4, 4), (5, 5)]
    assert all(tot == 10 * q * 2 * 6 * 8 * 3 for q, _, tot in pol.seen)  # the frame's bytes, not another's
    for q, a in got.items():
        assert a == pytest.approx(1e-4 * 10 * q, rel=1e-6)


# ---------------------------------------------------------------------------------------------
# The real camera
def _help_has(binary: Path, sub: list, flag: str) -> bool:
    r = subprocess.run([str(binary), *sub, "--help"], capture_output=True, text=True, timeout=30)
    return flag in r.stdout


class _SeeingReach(sdk.Policy):
    """The SDK test's scripted reach, which also checks that every chunk came with the
    observation's own frame, a rendered one."""

    def __init__(self):
        self.frames = []

    def act(self, obs):
        f = obs.frame
        assert f is not None and f.obs_seq == obs.seq and f.episode == obs.episode
        self.frames.append((f.pixels.shape, float(f.pixels.std())))
        return reach_rows(obs)


def test_a_python_vision_policy_reads_the_real_cameras_frames(tmp_path):
    _iceoryx2()
    exe = _executor()
    cam_bin = _bin("corridor-camera", "cargo build --release -p corridor-camera --bin corridor-camera")
    if not _help_has(exe, [], "--publish-scene"):
        _missing(f"{exe} has no --publish-scene (rebuild: cargo build --release -p corridor-executor-app --bin corridor-executor)")
    prefix = _prefix("realcam")
    summary = tmp_path / "exec.json"
    cam = subprocess.Popen([str(cam_bin), "serve", "--prefix", prefix, "--width", "32", "--height", "32"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc = None
    frames = None
    try:
        frames = sdk.ImageSubscriber(prefix, sdk.FrameSpec.for_cameras(CAMS, 32, 32, 0.0), connect_timeout_s=60)
        proc = subprocess.Popen([str(exe), "--prefix", prefix, "--output", "jsonl", "--summary-json", str(summary), "--plant", "mujoco",
                                 "--task", "reach", "--episodes", "2", "--clock", "sim", "--publish-scene", "--reset-latch-each-episode"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        pol = _SeeingReach()
        s = sdk.serve(pol, prefix=prefix, mode="lockstep", frames=frames, frame_timeout_s=5, connect_timeout_s=60, idle_timeout_s=30,
                      duration_s=240)
        rc = proc.wait(timeout=60)
        err = proc.communicate(timeout=10)[1]
    finally:
        if frames is not None:
            frames.close()
        if proc is not None:
            _stop(proc)
        _stop(cam)
    assert rc == 0, err[-3000:]
    rep = json.loads(summary.read_text())
    assert len(rep["episodes"]) == 2 and rep["faults"] == {}, rep
    assert s.chunks_sent == rep["chunks_accepted"] > 0 and s.frames_missing == 0, s.to_dict()
    assert len(pol.frames) == s.chunks_sent
    assert all(shape == (2, 32, 32, 3) and std > 1.0 for shape, std in pol.frames), pol.frames[:3]  # rendered, not blank
    print(f"\nvision SDK reach with the real camera: {len(rep['episodes'])} episodes, success {rep['success_rate']:.2f}, "
          f"{s.chunks_sent} chunks, each with its own rendered frame (pixel std {min(x for _, x in pol.frames):.1f}.."
          f"{max(x for _, x in pol.frames):.1f}), act p50 {s.act_ms_p50} ms")
    assert rep["success_rate"] == 1.0, rep["episodes"]


def test_serve_does_not_answer_a_replayed_observation():
    # The same seq and digest twice (the copy with the request flag) is a replay: not answered,
    # counted. Other content under that seq is answered, with its own digest in the chunk.
    _iceoryx2()
    from corridor_vla.loopback import ExecutorEnd

    prefix = _prefix("replay")
    end = ExecutorEnd(prefix, create=True)
    result = {}

    def act(obs):
        a = np.zeros((10, 7))
        a[:, 6] = -1.0
        return a

    th = threading.Thread(target=lambda: result.update(s=sdk.serve(act, prefix=prefix, mode="lockstep", max_chunks=2,
                                                                    connect_timeout_s=10, idle_timeout_s=3)))
    th.start()
    try:
        end.wait_policy(10)
        o = _obs(7, 350_000_000, flags=OBS_FLAG_REQUEST_CHUNK | OBS_FLAG_EPISODE_START)
        end.publish(o)
        c = end.chunk_for(7, timeout_s=10)
        assert (c.obs_seq, c.obs_time_ns, c.obs_digest) == (7, 350_000_000, wire.observation_digest(o))
        for _ in range(3):
            end.publish(o)
        time.sleep(0.5)
        assert end.receive() is None, "no chunk for a replay"
        moved = wire.Observation.from_buffer_copy(o)
        moved.object[1] += 0.15
        end.publish(moved)
        c = end.chunk_for(7, timeout_s=10)
        assert c.obs_digest == wire.observation_digest(moved) != wire.observation_digest(o)
        th.join(timeout=20)
    finally:
        end.close()
    s = result["s"]
    assert s.replayed_observations == 3 and s.chunks_sent == 2, s.to_dict()

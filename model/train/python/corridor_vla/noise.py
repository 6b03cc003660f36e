"""The Rust flow sampler's noise, bit for bit, in numpy (no torch).

``corridor-policy`` (model/src/onnx.rs, model/src/noise.rs) draws the initial noise z_1 of each
chunk from ``ChaCha8Rng`` (rand_chacha 0.9, seeded by rand_core 0.9's PCG32 seed expansion) as
``rand`` 0.9 ``random::<f64>()`` pairs through Box-Muller. Each episode has its own stream:
at the first chunk after an episode start the generator is reseeded with
:func:`episode_noise_seed` (the base seed mixed with the task, object and goal observed then),
so an episode's samples do not depend on how much noise earlier episodes drew. Before the first
episode start (a policy that subscribed late) the stream is ``seed_from_u64(base)`` itself.

:class:`SamplerNoise` holds that state for a Python sampler that must draw what the Rust one
draws (``corridor_vla.serve``); :func:`rust_noise` is one stream from its start (the export
check).
"""

from __future__ import annotations

from typing import Any, List

import numpy as np

_M32 = 0xFFFFFFFF
_M64 = 0xFFFFFFFFFFFFFFFF


def _pcg32_seed(state: int) -> List[int]:
    """rand_core 0.9 ``SeedableRng::seed_from_u64``: the 8 key words from a PCG32."""
    mul, inc = 6364136223846793005, 11634580027462260723
    words = []
    for _ in range(8):
        state = (state * mul + inc) & _M64
        xorshifted = (((state >> 18) ^ state) >> 27) & _M32
        rot = state >> 59
        words.append(((xorshifted >> rot) | (xorshifted << ((32 - rot) & 31))) & _M32)
    return words


def _chacha8_blocks(key: List[int], first_block: int, n_blocks: int) -> np.ndarray:
    """n_blocks consecutive ChaCha8 blocks (counter from first_block, stream 0), uint32 (n, 16)."""
    ctr = np.arange(first_block, first_block + n_blocks, dtype=np.uint64)
    x = np.zeros((16, n_blocks), dtype=np.uint32)
    x[0:4] = np.array([0x61707865, 0x3320646E, 0x79622D32, 0x6B206574], dtype=np.uint32)[:, None]
    x[4:12] = np.array(key, dtype=np.uint32)[:, None]
    x[12] = (ctr & np.uint64(_M32)).astype(np.uint32)
    x[13] = (ctr >> np.uint64(32)).astype(np.uint32)
    init = x.copy()

    def rotl(v, c):
        return (v << np.uint32(c)) | (v >> np.uint32(32 - c))

    def qr(a, b, c, d):
        x[a] += x[b]; x[d] = rotl(x[d] ^ x[a], 16)  # noqa: E702
        x[c] += x[d]; x[b] = rotl(x[b] ^ x[c], 12)  # noqa: E702
        x[a] += x[b]; x[d] = rotl(x[d] ^ x[a], 8)  # noqa: E702
        x[c] += x[d]; x[b] = rotl(x[b] ^ x[c], 7)  # noqa: E702

    with np.errstate(over="ignore"):
        for _ in range(4):  # 8 rounds
            qr(0, 4, 8, 12); qr(1, 5, 9, 13); qr(2, 6, 10, 14); qr(3, 7, 11, 15)  # noqa: E702
            qr(0, 5, 10, 15); qr(1, 6, 11, 12); qr(2, 7, 8, 13); qr(3, 4, 9, 14)  # noqa: E702
        x += init
    return x.T.copy()


def _normals(key: List[int], start: int, n: int) -> np.ndarray:
    """``fill_standard_normal`` of n values from the stream of ``key``, ``start`` u64 draws in.

    One normal takes one u64 (two key-stream words); Box-Muller takes them in pairs, so an odd
    n still consumes the pair of its last value (as the Rust remainder branch does) and
    ``start`` is always even. The words of a u64 never straddle two of rand_chacha's buffers
    for an even ``start``, so the stream is plain consecutive ChaCha8 blocks.
    """
    if start % 2:
        raise ValueError(f"start = {start}: the stream is drawn in pairs, so an offset is even")
    m = n + (n % 2)  # u64 draws consumed
    w0, w1 = 2 * start, 2 * (start + m)
    b0 = w0 // 16
    words = _chacha8_blocks(key, b0, (w1 + 15) // 16 - b0).reshape(-1)[w0 - 16 * b0 : w1 - 16 * b0].astype(np.uint64)
    u64 = words[0::2] | (words[1::2] << np.uint64(32))
    f = (u64 >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))  # rand 0.9 random::<f64>()
    u1 = 1.0 - f[0::2]  # (0, 1], so ln(u1) is finite
    u2 = f[1::2]
    r = np.sqrt(-2.0 * np.log(u1))
    th = 2.0 * np.pi * u2
    out = np.empty(m, dtype=np.float32)
    out[0::2] = (r * np.cos(th)).astype(np.float32)
    out[1::2] = (r * np.sin(th)).astype(np.float32)
    return out[:n]


def rust_noise(seed: int, n_values: int, skip_values: int = 0) -> np.ndarray:
    """The f32 normals ``fill_standard_normal`` draws from ``ChaCha8Rng::seed_from_u64(seed)``,
    values ``skip_values .. skip_values + n_values`` of the stream (``skip_values`` even)."""
    return _normals(_pcg32_seed(_u64("seed", seed)), skip_values, n_values)


def _u64(name: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= int(v) <= _M64:
        raise ValueError(f"{name} = {v!r} must be an integer in 0..=2^64-1 (a u64, as corridor-policy --seed)")
    return int(v)


def _mix(z: int) -> int:
    """splitmix64's finalizer (model/src/onnx.rs, ``episode_noise_seed``'s ``mix``)."""
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _M64
    return z ^ (z >> 31)


def episode_noise_seed(base: int, obs: Any) -> int:
    """The noise seed of the episode whose first chunk answers ``obs`` (``task_id``, ``object``
    (3,) and ``goal`` (3,): a ``wire.Observation`` or an ``sdk.ObservationView``), exactly
    ``corridor_model::onnx::episode_noise_seed``: splitmix64 over the base seed, the task id as a
    u64, then the IEEE-754 bit patterns of the f64 object and goal coordinates."""
    h = _mix(_u64("base", base) ^ 0x9E3779B97F4A7C15)
    pos = np.concatenate([np.asarray(obs.object, dtype=np.float64).reshape(3), np.asarray(obs.goal, dtype=np.float64).reshape(3)])
    # view, not float(): the exact bits (the sign of -0.0 included), as f64::to_bits.
    words = [int(obs.task_id) & _M32] + [int(w) for w in pos.view(np.uint64)]
    for w in words:
        h = _mix(h ^ w)
    return h


class SamplerNoise:
    """The Rust ``OnnxPolicy``'s noise state: :meth:`reset` at an episode start (the Rust
    ``Policy::reset``), :meth:`draw` for each chunk (reseeding first when an episode started).

    ``seed``: the base seed (``corridor-policy --seed``). ``stream_seed`` is the seed of the
    stream in force and ``drawn`` the u64 draws taken from it.
    """

    def __init__(self, seed: int = 0):
        self.base = _u64("seed", seed)
        self._pending = False
        self.reseed(self.base)

    def reseed(self, seed: int) -> None:
        """Restart the stream from ``seed`` (``OnnxPolicy::reseed``)."""
        self.stream_seed = _u64("seed", seed)
        self._key = _pcg32_seed(self.stream_seed)
        self.drawn = 0

    def reset(self) -> None:
        """An episode starts: the next :meth:`draw` seeds its stream from that observation."""
        self._pending = True

    def draw(self, obs: Any, n: int) -> np.ndarray:
        """The n normals (f32) of the next chunk, which answers ``obs``."""
        if self._pending:
            self.reseed(episode_noise_seed(self.base, obs))
            self._pending = False
        out = _normals(self._key, self.drawn, n)
        self.drawn += n + (n % 2)
        return out

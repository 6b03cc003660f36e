"""ONNX Runtime from Python, for checking a bundle's graphs against PyTorch without the Rust
policy process (a vision bundle's encoder takes camera frames, which the export check's Rust
parity run does not publish unless the policy binary reads them).

:func:`onnxruntime` imports the ``onnxruntime`` package when it is installed; otherwise it
unpacks the onnxruntime wheel that ``make setup`` keeps in ``.native/wheels/`` (the one whose
native library ``corridor-policy`` runs, so both sides use the same ONNX Runtime) into a cache
folder and imports it from there.
"""

from __future__ import annotations

import importlib
import os
import sys
import tempfile
import zipfile
from pathlib import Path
from typing import Dict, Optional

import numpy as np

REPO = Path(__file__).resolve().parents[4]


class OrtUnavailable(ImportError):
    """Neither an installed onnxruntime nor the wheel in .native/wheels/."""


def onnxruntime():
    """The ``onnxruntime`` module (installed, or from ``.native/wheels/``); :class:`OrtUnavailable`
    when there is neither."""
    try:
        return importlib.import_module("onnxruntime")
    except ImportError:
        pass
    wheels = sorted((REPO / ".native" / "wheels").glob("onnxruntime-*.whl"))
    if not wheels:
        raise OrtUnavailable("no onnxruntime: neither the Python package nor .native/wheels/onnxruntime-*.whl (make setup)")
    whl = wheels[-1]
    root = Path(os.environ.get("CORRIDOR_ORT_CACHE", Path(tempfile.gettempdir()) / "corridor-ort-py")) / whl.stem
    done = root / ".complete"
    if not done.exists():
        root.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(whl) as z:
            z.extractall(root)
        done.write_text(whl.name + "\n")
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    try:
        return importlib.import_module("onnxruntime")
    except ImportError as e:
        raise OrtUnavailable(f"onnxruntime from {whl} does not import: {e}") from e


class BundleSessions:
    """The two graphs of a bundle in ONNX Runtime (one intra-op thread and the optimization level
    of the Rust policy)."""

    def __init__(self, bundle: str | Path):
        ort = onnxruntime()
        opt = ort.SessionOptions()
        opt.intra_op_num_threads = 1
        opt.inter_op_num_threads = 1
        # As the Rust policy: fusions, not the NCHWc layout (CPU-dependent; docs/reproducibility.md).
        opt.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED
        b = Path(bundle)
        self.encoder = ort.InferenceSession(str(b / "encoder.onnx"), opt, providers=["CPUExecutionProvider"])
        self.expert = ort.InferenceSession(str(b / "expert.onnx"), opt, providers=["CPUExecutionProvider"])
        self.encoder_inputs = [i.name for i in self.encoder.get_inputs()]

    def encode(self, state: np.ndarray, task: int, image: Optional[np.ndarray] = None):
        """Normalized state (S,) f32, task id, frames uint8 (V, H, W, 3) -> context, anchors (K, 3)."""
        feed: Dict[str, np.ndarray] = {"state": state.astype(np.float32)[None], "task": np.array([task], dtype=np.int64)}
        if image is not None:
            feed["image"] = np.ascontiguousarray(image, dtype=np.uint8)[None]
        ctx, anchors = self.encoder.run(["context", "anchors"], feed)
        return ctx, anchors[0]

    def sample_normalized(self, state: np.ndarray, task: int, noise: np.ndarray, steps: int, image: Optional[np.ndarray] = None):
        """The Euler sampler of the Rust policy on these graphs: z <- z - v / N at s_i = 1 - i / N
        (f32), from ``noise`` (T, D). Returns (z (T, D), anchors (K, 3)), normalized."""
        ctx, anchors = self.encode(state, task, image)
        z = noise.astype(np.float32)[None].copy()
        dt = np.float32(1.0 / steps)
        for i in range(steps):
            s = np.array([np.float32(1.0) - np.float32(i) * dt], dtype=np.float32)
            (v,) = self.expert.run(["v"], {"context": ctx, "z": z, "s": s})
            z = z - dt * v
        return z[0], anchors

"""CorridorVLA's corridor loss and anchor labelling for PyTorch training loops.

The numbers come from the Rust crate ``corridor`` (the code the run-time executor checks the
robot with), through the compiled extension ``corridor_vla._corridor``:

- :func:`select_anchors` -- ground-truth anchors per chunk (RDP + DP minimax, or uniform);
- :func:`corridor_width` -- the corridor width delta per chunk;
- :func:`corridor_loss` -- per-sample ``L_buf`` and ``L_cons`` with their gradients;
- :func:`anchor_loss` -- per-sample ``L_dp`` (Huber / L1) with its gradient.

They take and return numpy arrays (float32 or float64; C-contiguous input is read in place) and
release the GIL while the batch is spread over threads. Conventions (docs/method.md and
``corridor/src/loss.rs``): anchor indices are 0-based step indices, strictly increasing, the last
one ``T - 1``; Huber uses PyTorch's SmoothL1 convention with ``beta``; ``L_buf`` omits the
paper's constant ``1/K sum_k``; ``w_tau = 2 tau / (T (T + 1))`` with ``tau = index + 1``.

The wire contract of the Rust crate (message layouts as ctypes mirrors, task ids, executor
states, fault names, action columns) is in :mod:`corridor_vla.wire`, the SDK's
(:mod:`corridor_sdk.wire`) plus what needs the extension. Serving your own Python policy to the
executor over iceoryx2 (write ``act(obs)``, call ``serve``) is the separate, pure-Python package
``corridor_sdk`` (``pip install ./sdk``), which this package depends on (``corridor_vla.sdk``
re-exports it).

PyTorch adapters (autograd Functions and ``nn.Module`` losses) live in
:mod:`corridor_vla.torch_ops`; a plain PyTorch/numpy implementation of the same formulas, for
tests and as readable documentation, in :mod:`corridor_vla.reference`. Neither is imported here,
so the package works without PyTorch; ``corridor_vla.CorridorLoss`` and ``corridor_vla.AnchorLoss``
import it on first use.
"""

from ._corridor import K_MAX, T_MAX, __version__, anchor_loss, corridor_loss, corridor_width, select_anchors

__all__ = [
    "K_MAX",
    "T_MAX",
    "__version__",
    "anchor_loss",
    "corridor_loss",
    "corridor_width",
    "select_anchors",
    "AnchorLoss",
    "CorridorLoss",
]


def __getattr__(name: str):
    # Lazy, so `import corridor_vla` does not pull in torch (the executor tooling and dataset
    # labelling scripts need only numpy).
    if name in ("CorridorLoss", "AnchorLoss"):
        from . import torch_ops

        return getattr(torch_ops, name)
    raise AttributeError(f"module 'corridor_vla' has no attribute {name!r}")

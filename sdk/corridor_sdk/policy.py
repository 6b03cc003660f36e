"""The policy interface: subclass :class:`Policy` and write ``act``."""

from __future__ import annotations

from typing import Any, Callable, Tuple, Union

import numpy as np

from .chunks import DEFAULT_K, Chunk
from .observation import ObservationView


class Policy:
    """Subclass and write :meth:`act`; :meth:`reset` is called at each episode start."""

    #: Anchors the SDK derives when :meth:`act` returns none.
    k: int = DEFAULT_K

    def act(self, obs: ObservationView) -> Union[np.ndarray, Chunk, Tuple[Any, ...]]:
        """Actions (T, 7) -- or a :class:`Chunk`, or ``(actions, planned_dp[, anchors])``."""
        raise NotImplementedError

    def reset(self) -> None:
        """A new episode starts (the observation carries ``OBS_FLAG_EPISODE_START``)."""


class FunctionPolicy(Policy):
    """A plain function ``obs -> actions | Chunk | tuple`` as a :class:`Policy`."""

    def __init__(self, fn: Callable[[ObservationView], Any], k: int = DEFAULT_K):
        self.fn, self.k = fn, k

    def act(self, obs: ObservationView):
        return self.fn(obs)

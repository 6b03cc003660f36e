"""Small statistics shared by the evaluation scripts; standard library only, so that a script run
by the system Python (scripts/heldout_eval.py) can load this file without the package."""
from __future__ import annotations

import math


#: The two-sided 95 % normal quantile Phi^-1(0.975) = 1.95996398454005423... (within an ulp).
Z95: float = 1.959963984540054


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of k successes in n trials ((0, 1) when n = 0); the 95 % interval by
    default. The one implementation: the study, scripts/heldout_eval.py and the LeRobot evaluation
    use it."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    # The bounds at k = 0 and k = n are exactly 0 and 1; computed, they can miss by an ulp.
    return (0.0 if k == 0 else max(0.0, c - h), 1.0 if k == n else min(1.0, c + h))

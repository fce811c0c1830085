"""The minimum-jerk time profile (Flash & Hogan 1985): the person's reaches and head turns, scripted joint moves.

No MuJoCo here, so the executor (which the planner's tests import) stays free of it.
"""
from __future__ import annotations

import numpy as np


def min_jerk(tau: np.ndarray | float) -> np.ndarray | float:
    """s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 for tau clipped to [0, 1]: from rest at 0 to rest at 1."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)

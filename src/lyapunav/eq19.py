"""Eq. 19, written once: the Lyapunov function, its increment and the decrease condition.

    L = MaxReward - value(s_0),    Delta_n L = value(s_0) - value(s_n),
    stable at a start when L > 0 and Delta_n L < 0 (a NaN breaks it).

``value`` is reward(s) (Eq. 13, Sec. 2.3) or Q(s, pi(s)) (Figure 4). Values arrive in float32
from the compiled rollout; the differences are taken in float64.
"""

from __future__ import annotations

import numpy as np


def lyapunov_function(max_reward: float, value_start) -> np.ndarray:
    """L = MaxReward - value(s_0) (Eq. 19)."""
    return max_reward - np.asarray(value_start, np.float64)


def lyapunov_increment(value_start, value_end) -> np.ndarray:
    """Delta_n L = value(s_0) - value(s_n) (Eq. 19)."""
    return np.asarray(value_start, np.float64) - np.asarray(value_end, np.float64)


def decreases(lyapunov, increment) -> np.ndarray:
    """The condition of Eq. 19: L > 0 and Delta_n L < 0 (False where either is NaN)."""
    return (np.asarray(lyapunov) > 0) & (np.asarray(increment) < 0)

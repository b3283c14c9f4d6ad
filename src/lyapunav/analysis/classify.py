"""Eq. 19, written once: the Lyapunov function, its increment and the decrease condition.

    L = MaxReward - value(s_0),    Delta_n L = value(s_0) - value(s_n),
    stable at a start when L > 0 and Delta_n L < 0 (a NaN breaks it).

``value`` is reward(s) (Eq. 13, Sec. 2.3) or Q(s, pi(s)) (Figure 4). value(s_n) arrives in float32
from the compiled rollout; with the reward, value(s_0) is exact (float64 at the start's given
values, :func:`lyapunav.dynamics.start_reward`), so that L and the target peak are decided on
exact values (SPEC.md); the differences are taken in float64. Figure 4's line 17 writes the
increment with the opposite sign, value(s_n) - value(s_0); Eq. 19 is followed (SPEC.md).

The masks follow the analysis' conventions (``strict`` or ``paper``,
:mod:`lyapunav.analysis.conventions`): under ``paper`` the infeasible starts are counted too. The
target peak (L <= 0) is reported apart under both.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np
from jax.typing import ArrayLike

from lyapunav.analysis.conventions import DEFAULT_CONVENTIONS, Conventions, counts_infeasible


def lyapunov_function(max_reward: float, value_start: ArrayLike) -> np.ndarray:
    """L = MaxReward - value(s_0) (Eq. 19)."""
    return max_reward - np.asarray(value_start, np.float64)


def lyapunov_increment(value_start: ArrayLike, value_end: ArrayLike) -> np.ndarray:
    """Delta_n L = value(s_0) - value(s_n) (Eq. 19; Figure 4's line 17 has the opposite sign,
    value(s_n) - value(s_0): Eq. 19 is followed, so Delta_n L < 0 is the decrease)."""
    return np.asarray(value_start, np.float64) - np.asarray(value_end, np.float64)


def decreases(lyapunov: ArrayLike, increment: ArrayLike) -> np.ndarray:
    """The condition of Eq. 19: L > 0 and Delta_n L < 0 (False where either is NaN)."""
    return (np.asarray(lyapunov) > 0) & (np.asarray(increment) < 0)


class Eq19Masks(NamedTuple):
    """The three masks of Eq. 19 over a set of starts (boolean arrays of the starts' shape).

    ``peak``: starts with L <= 0, i.e. value(s_0) >= MaxReward: the target peak, left out of the
    verdict (Sec. 3.1). ``counted``: the starts off the peak (L > 0, or L undefined) that the
    verdict is about: the feasible ones (``strict``), or all (``paper``). ``violating``: counted
    starts where the decrease condition fails, not (L > 0 and Delta_n L < 0): Delta_n L >= 0, or
    L or Delta_n L NaN. Under ``strict`` the peak holds feasible starts only.
    """

    peak: np.ndarray
    counted: np.ndarray
    violating: np.ndarray


def classify(
    infeasible: ArrayLike,
    lyapunov: ArrayLike,
    increment: ArrayLike,
    conventions: Conventions = DEFAULT_CONVENTIONS,
) -> Eq19Masks:
    """Eq. 19's masks from the infeasible starts, L and Delta_n L (all broadcast together),
    under ``conventions`` (module docstring).

    The one place these masks are computed, so that the grid, the heading sweep, the random-start
    certificate and the counterexample search judge a start by the same rule. The peak test is
    exact (no tolerance; L is exact with the reward as the value); a NaN L is not in the peak,
    so the start is counted and violating.
    """
    infeasible = np.asarray(infeasible, bool)
    eligible = np.ones_like(infeasible) if counts_infeasible(conventions) else ~infeasible
    lyapunov = np.asarray(lyapunov)
    peak = eligible & (lyapunov <= 0)
    counted = eligible & ~peak
    violating = counted & ~decreases(lyapunov, increment)
    return Eq19Masks(peak, counted, violating)


class Eq19Starts:
    """Eq. 19 and its verdict over the starts of a result (the grid, or the grid at K headings).

    A result that holds ``value_start``, ``value_end`` (value(s_0), value(s_n)), ``infeasible``
    (its shape, or the positions' shape that broadcasts over the headings), ``max_reward`` and
    ``conventions`` gets L, Delta_n L, the masks of :func:`classify` and the verdict from here,
    so that every result judges its starts by the same rule.
    """

    @functools.cached_property
    def lyapunov(self) -> np.ndarray:
        """L = MaxReward - value(s_0) (Eq. 19)."""
        return lyapunov_function(self.max_reward, self.value_start)

    @functools.cached_property
    def lyapunov_increment(self) -> np.ndarray:
        """Delta_n L = value(s_0) - value(s_n) (Eq. 19)."""
        return lyapunov_increment(self.value_start, self.value_end)

    @functools.cached_property
    def masks(self) -> Eq19Masks:
        """Eq. 19's masks (:func:`classify`)."""
        return classify(self.infeasible, self.lyapunov, self.lyapunov_increment, self.conventions)

    @property
    def peak(self) -> np.ndarray:
        """Starts with L <= 0: the target peak, not counted (Sec. 3.1)."""
        return self.masks.peak

    @property
    def counted(self) -> np.ndarray:
        """The starts that the verdict is about: off the peak (L > 0 or undefined), and feasible
        under ``strict``."""
        return self.masks.counted

    @property
    def violating(self) -> np.ndarray:
        """Counted starts that break Eq. 19: not (L > 0 and Delta_n L < 0); NaN breaks it."""
        return self.masks.violating

    @property
    def stable(self) -> bool:
        """Every counted start has L > 0 and Delta_n L < 0 (and some start is counted)."""
        return bool(self.counted.any()) and not bool(self.violating.any())

    @property
    def verdict(self) -> str:
        if not self.counted.any():
            return "no counted starts"
        return "stable" if self.stable else "unstable"

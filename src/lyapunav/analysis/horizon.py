"""The horizon profile: Eq. 19 at every horizon n = 1..N from the same rollout.

The paper judges the decrease condition at one horizon, n = 200 (Sec. 2.3). The rollout of the
analysis passes through every shorter horizon on its way, so :func:`lyapunav.rollout.closed_loop`
follows the sign of Delta_j L = value(s_0) - value(s_j) at every step j with running reductions
(no (n, starts) array is kept): per start, the last step at which Delta_j L >= 0; per step, the
number of counted starts at which Eq. 19 holds (L > 0 and Delta_j L < 0).

From these:

- per start, the smallest n from which Delta L stays negative through the horizon (the last
  breaking step + 1), or none (-1) when it breaks at the horizon itself;
- over the area, the share of counted starts that satisfy Eq. 19 at each n;
- the smallest n from which the verdict is *stable* at every horizon up to N (``stable_from_n``,
  the largest per-start n), and the smallest n at which it is stable at all (``first_stable_n``;
  the verdict may break again at a larger n).

**Decision.** A rollout that terminated stays where it ended (SPEC.md), so Delta_j L is constant
from its end step on. With a heading sweep, the starts are the (position, heading) pairs; a
position's n is the largest over its counted headings, none if any heading has none.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

#: ``stable_from`` codes besides a horizon n >= 1.
NEVER, NOT_COUNTED = -1, 0


@dataclass(frozen=True, eq=False)
class HorizonProfile:
    """Eq. 19 at every horizon up to ``horizon`` (module docstring).

    ``holding[n - 1]``: the counted starts at which Eq. 19 holds at horizon n;
    ``last_break``: per start ((ny, nx), or (K, ny, nx) with a heading sweep), the last step at
    which Delta L >= 0 (0: none); ``tracked``: the counted starts (same shape).
    """

    horizon: int
    holding: np.ndarray  # (horizon,) int64
    last_break: np.ndarray
    tracked: np.ndarray

    @property
    def counted(self) -> int:
        return int(self.tracked.sum())

    @functools.cached_property
    def share(self) -> np.ndarray:
        """(horizon,): the share of counted starts satisfying Eq. 19 at n = 1..horizon."""
        if not self.counted:
            return np.full(self.horizon, np.nan)
        return self.holding.astype(np.float64) / self.counted

    @functools.cached_property
    def stable_from(self) -> np.ndarray:
        """Per start, the smallest n from which Delta L < 0 through the horizon; NEVER (-1)
        when Eq. 19 breaks at the horizon; NOT_COUNTED (0) for the starts not counted."""
        start = np.where(self.last_break < self.horizon, self.last_break + 1, NEVER)
        return np.where(self.tracked, start, NOT_COUNTED).astype(np.int32)

    @functools.cached_property
    def position_stable_from(self) -> np.ndarray:
        """(ny, nx): per position, the largest n over its counted headings (NEVER if any
        heading has none); the same as :attr:`stable_from` without a heading sweep."""
        if self.stable_from.ndim == 2:
            return self.stable_from
        never = (self.stable_from == NEVER).any(axis=0)
        largest = self.stable_from.max(axis=0)
        return np.where(never, NEVER, largest).astype(np.int32)

    @property
    def stable_from_n(self) -> int | None:
        """The smallest n from which the verdict is stable at every horizon through the last
        (every counted start satisfies Eq. 19 at every m >= n); None if it is not stable at the
        last horizon."""
        counted = self.counted
        if not counted or self.holding[-1] != counted:
            return None
        broken = np.nonzero(self.holding != counted)[0]
        return int(broken[-1]) + 2 if broken.size else 1

    @property
    def first_stable_n(self) -> int | None:
        """The smallest n at which every counted start satisfies Eq. 19 (None: no such n)."""
        counted = self.counted
        stable = np.nonzero(self.holding == counted)[0] if counted else np.array([], int)
        return int(stable[0]) + 1 if stable.size else None

    @property
    def never_stable(self) -> int:
        """Counted starts at which Eq. 19 breaks at the last horizon."""
        return int((self.stable_from == NEVER).sum())

    def summary(self) -> dict[str, Any]:
        """The ``horizon_profile`` section of analysis.json."""
        counted_from = self.stable_from[self.tracked]
        stable_starts = counted_from[counted_from > 0]
        return {
            "horizon": self.horizon,
            "counted": self.counted,
            "stable_from_n": self.stable_from_n,
            "first_stable_n": self.first_stable_n,
            "never_stable": self.never_stable,
            "median_stable_from": float(np.median(stable_starts)) if stable_starts.size else None,
            "share": [float(value) for value in self.share],
            "holding": [int(value) for value in self.holding],
        }

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays saved in analysis.npz."""
        return {
            "profile_holding": self.holding,
            "profile_last_break": self.last_break,
            "stable_from": self.position_stable_from,
        }

    def statement(self) -> str:
        """The profile in words."""
        share = self.share[-1] if self.counted else float("nan")
        if self.stable_from_n is not None:
            head = (
                f"The verdict is stable at every horizon from n = {self.stable_from_n} "
                f"through n = {self.horizon}"
            )
        elif self.first_stable_n is not None:
            head = (
                f"The verdict is stable at n = {self.first_stable_n} but not at n = {self.horizon}"
            )
        else:
            head = f"The verdict is not stable at any horizon n <= {self.horizon}"
        return (
            f"{head}; {100 * share:.3g}% of the {self.counted:,} counted starts satisfy "
            f"Eq. 19 at n = {self.horizon}, and {self.never_stable:,} never settle to a "
            "negative Delta L."
        )


__all__ = ["NEVER", "NOT_COUNTED", "HorizonProfile"]

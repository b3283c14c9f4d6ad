"""The heading sweep: Eq. 19 from every grid position at K start headings (beyond Sec. 2.3).

The paper's grid starts every rollout at one heading, theta0 = 0 (Sec. 2.3, Figure 4). The start
heading enters the first observation (x, y, theta, RelPos) and so the first action; a policy may
keep its promise at one heading and break it at another. The sweep runs the grid at K headings,
all K x ny x nx starts as one batch of the same compiled closed loop (the headings stacked as more
starts, :func:`lyapunav.analysis.evaluate.evaluate_starts`), and reports per position the worst
Delta_n L over the headings and the heading that gives it.

**Decision (headings).** ``K`` headings are theta0 + 2 pi k / K, k = 0..K-1 (theta0 first); an
explicit list is taken as given (the first plays the role of theta0).

**Decision (worst case).** With a sweep, the grids of the analysis are the worst case over the
headings: at each position, the rollout from the heading with the largest Delta_n L among the
headings at which the start is counted (an undefined Delta L or L counts as +inf, as for the
zones). A position thus breaks Eq. 19 exactly when it breaks it at some heading, and the verdict,
zones and statistics of the analysis are over all headings: *stable* when every counted
(position, heading) start has L > 0 and Delta_n L < 0.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from lyapunav.analysis.classify import Eq19Starts
from lyapunav.analysis.conventions import DEFAULT_CONVENTIONS, Conventions
from lyapunav.errors import AnalysisError
from lyapunav.rollout import OUTCOMES
from lyapunav.scenario_spec import FLOAT32_MAX

#: The per-start arrays of a sweep, (K, ny, nx) (final_state (K, ny, nx, 3)), by name.
SWEEP_ARRAYS = (
    "value_start",
    "value_end",
    "final_state",
    "end_step",
    "outcome",
    "termination",
    "goal_step",
    "reached",
)
#: The largest number of headings of a sweep.
MAX_HEADINGS = 360


def checked_headings(headings: Any, theta0: float) -> np.ndarray | None:
    """The headings of a sweep (rad) from a count K or an explicit list; None: no sweep.

    A count gives theta0 + 2 pi k / K (Decision (headings)). Bad input raises
    :class:`~lyapunav.errors.AnalysisError` with a one-line message.
    """
    if headings is None:
        return None
    if isinstance(headings, bool):
        raise AnalysisError(f"headings must be a count K or a list of angles, got {headings!r}")
    if isinstance(headings, int | np.integer):
        count = int(headings)
        if count <= 0:
            raise AnalysisError(f"headings: K must be a positive whole number, got {count}")
        if count > MAX_HEADINGS:
            raise AnalysisError(f"headings: K must be at most {MAX_HEADINGS}, got {count}")
        return np.asarray([theta0 + 2.0 * math.pi * k / count for k in range(count)])
    if isinstance(headings, str) or not isinstance(headings, Sequence | np.ndarray):
        raise AnalysisError(f"headings must be a count K or a list of angles, got {headings!r}")
    values = list(headings)
    if not values:
        raise AnalysisError("headings: the list of headings is empty")
    if len(values) > MAX_HEADINGS:
        raise AnalysisError(f"headings: at most {MAX_HEADINGS} headings, got {len(values)}")
    angles = []
    for value in values:
        if isinstance(value, bool) or not isinstance(value, int | float | np.number):
            raise AnalysisError(f"headings: {value!r} is not an angle in rad")
        if not abs(float(value)) <= FLOAT32_MAX:
            raise AnalysisError(f"headings: {value!r} is not a finite angle (in float32)")
        angles.append(float(value))
    if len(set(angles)) != len(angles):
        twice = next(angle for angle in angles if angles.count(angle) > 1)
        raise AnalysisError(f"headings: {twice:g} is listed twice")
    return np.asarray(angles)


def parse_headings(text: str) -> int | list[float]:
    """``--headings``: a whole number K, or angles in rad separated by commas."""
    text = text.strip()
    if text.lstrip("+-").isdigit():
        return int(text)
    parts = [part.strip() for part in text.split(",")]
    try:
        return [float(part) for part in parts if part] or _bad_list(text)
    except ValueError:
        return _bad_list(text)


def _bad_list(text: str):
    raise AnalysisError(
        f"--headings: {text!r} is neither a count K nor a list of angles in rad (0,1.5708,3.1416)"
    )


@dataclass(frozen=True, eq=False)
class HeadingSweep(Eq19Starts):
    """Eq. 19 at K start headings from every grid position (module docstring).

    Arrays are (K, ny, nx), indexed ``[k, iy, ix]`` for heading ``theta[k]``; ``infeasible``
    (ny, nx) depends on the position only. L, Delta_n L, the masks (K, ny, nx) and the verdict
    over all (position, heading) starts come from :class:`~lyapunav.analysis.classify.Eq19Starts`,
    under the analysis' ``conventions``.
    """

    theta: np.ndarray  # (K,)
    value_start: np.ndarray
    value_end: np.ndarray
    final_state: np.ndarray  # (K, ny, nx, 3)
    end_step: np.ndarray
    outcome: np.ndarray
    termination: np.ndarray
    goal_step: np.ndarray
    reached: np.ndarray  # bool: passed within the goal radius while running
    infeasible: np.ndarray  # (ny, nx)
    max_reward: float
    conventions: Conventions = DEFAULT_CONVENTIONS

    @property
    def count(self) -> int:
        return int(self.theta.size)

    @functools.cached_property
    def severity(self) -> np.ndarray:
        """Delta_n L where counted (+inf where Eq. 19 is undefined), -inf elsewhere."""
        increment = self.lyapunov_increment
        undefined = np.isnan(increment) | ~(self.lyapunov > 0)
        return np.where(self.counted, np.where(undefined, np.inf, increment), -np.inf)

    @functools.cached_property
    def worst_index(self) -> np.ndarray:
        """(ny, nx) int: per position, the heading with the largest Delta_n L (the first on
        ties) among those at which the start is counted (Decision (worst case))."""
        return np.argmax(self.severity, axis=0).astype(np.int32)

    @property
    def worst_theta(self) -> np.ndarray:
        """(ny, nx): the heading giving the worst Delta_n L at each position, rad."""
        return self.theta[self.worst_index]

    def _take(self, array: np.ndarray) -> np.ndarray:
        index = self.worst_index[None]
        if array.ndim == 4:
            return np.take_along_axis(array, index[..., None], axis=0)[0]
        return np.take_along_axis(array, index, axis=0)[0]

    def composite(self) -> dict[str, np.ndarray]:
        """The worst-case grids (ny, nx): each position's arrays at its worst heading."""
        return {name: self._take(getattr(self, name)) for name in SWEEP_ARRAYS}

    @functools.cached_property
    def worst_heading(self) -> int:
        """The heading with the most violating positions (ties: the largest Delta_n L)."""
        violating = self.violating.reshape(self.count, -1).sum(axis=1)
        largest = self.severity.reshape(self.count, -1).max(axis=1)
        return int(np.lexsort((-largest, -violating))[0])

    def outcomes(self) -> dict[str, int]:
        """Navigation outcomes of every feasible (position, heading) start."""
        feasible = np.broadcast_to(~self.infeasible, self.outcome.shape)
        counts = np.bincount(self.outcome[feasible].astype(np.int64), minlength=len(OUTCOMES))
        return {name: int(counts[code]) for code, name in enumerate(OUTCOMES)}

    def reached_count(self) -> int:
        """Feasible (position, heading) starts that passed within the goal radius."""
        return int((self.reached & ~self.infeasible).sum())

    def per_heading(self, x: np.ndarray, y: np.ndarray) -> list[dict[str, Any]]:
        """One summary per heading: counts, verdict, the largest Delta_n L and where."""
        rows = []
        for k in range(self.count):
            counted = int(self.counted[k].sum())
            violating = int(self.violating[k].sum())
            severity = self.severity[k]
            largest = None
            if counted:
                row, column = np.unravel_index(int(np.argmax(severity)), severity.shape)
                value = float(self.lyapunov_increment[k, row, column])
                largest = {"value": value, "at": [float(x[column]), float(y[row])]}
            rows.append(
                {
                    "theta": float(self.theta[k]),
                    "verdict": "no counted starts"
                    if not counted
                    else ("unstable" if violating else "stable"),
                    "counted": counted,
                    "violating": violating,
                    "violating_fraction": violating / counted if counted else None,
                    "max_increment": largest,
                }
            )
        return rows

    def summary(self, x: np.ndarray, y: np.ndarray) -> dict[str, Any]:
        """The ``headings`` section of analysis.json."""
        positions_violating = int(self.violating.any(axis=0).sum())
        counts = self.worst_index[~self.infeasible]
        worst = self.worst_heading
        return {
            "count": self.count,
            "theta": [float(theta) for theta in self.theta],
            "verdict": self.verdict,
            "stable": self.stable,
            "starts": int(self.value_start.size),
            "counted": int(self.counted.sum()),
            "violating": int(self.violating.sum()),
            "positions_violating": positions_violating,
            "worst_heading": {
                "index": worst,
                "theta": float(self.theta[worst]),
                "violating": int(self.violating[worst].sum()),
            },
            "worst_heading_positions": [
                int(value) for value in np.bincount(counts, minlength=self.count)
            ],
            "per_heading": self.per_heading(x, y),
            "outcomes": self.outcomes(),
            "reached": self.reached_count(),
        }

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays saved in analysis.npz, names prefixed with ``heading_``."""
        saved = {f"heading_{name}": getattr(self, name) for name in SWEEP_ARRAYS}
        return {"heading_theta": self.theta, **saved, "worst_heading": self.worst_index}


__all__ = [
    "MAX_HEADINGS",
    "SWEEP_ARRAYS",
    "HeadingSweep",
    "checked_headings",
    "parse_headings",
]

"""Statistical certificates of the decrease condition (beyond the paper's grid).

The grid of Sec. 2.3 says nothing about the space between its points. Starts drawn uniformly at
random over the feasible area are independent Bernoulli trials of "violates Eq. 19"; with k
violations among N starts, the one-sided Clopper-Pearson bound gives, at confidence c, an upper
bound on the violating share p of the feasible area: P(p <= bound) >= c.

**Decisions.** The feasible area is what the analysis calls feasible: not in collision and inside
the area, decided exactly at the drawn (float32) start as the analysis decides it
(:func:`lyapunav.dynamics.start_infeasible`); it is sampled by rejection from the uniform
distribution over the area's rectangle. A start in the target peak (L <= 0) is feasible
and does not violate Eq. 19 (the peak is not counted in the verdict, Sec. 3.1), so the bound is on
the share of the whole feasible area. Over headings, theta is uniform in [-pi, pi) and the bound
is on the share of the feasible start space (x, y, theta).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.stats import beta

from lyapunav import dynamics
from lyapunav.errors import AnalysisError
from lyapunav.scenario import Scenario

#: Rejection rounds before giving up on a scenario with (almost) no feasible area.
_MAX_ROUNDS = 64


def clopper_pearson_upper(violations: int, trials: int, confidence: float) -> float:
    """One-sided upper Clopper-Pearson bound on a binomial share.

    The bound is the ``confidence`` quantile of Beta(k + 1, N - k); for k = 0 it equals
    1 - (1 - c)^(1/N) (about ln(1/(1-c)) / N), and for k = N it is 1.
    """
    if trials <= 0:
        raise ValueError("trials must be positive")
    if not 0 <= violations <= trials:
        raise ValueError("violations must be between 0 and trials")
    if not 0.0 < confidence < 1.0:
        raise ValueError("confidence must be in (0, 1)")
    if violations == trials:
        return 1.0
    if violations == 0:
        return float(1.0 - (1.0 - confidence) ** (1.0 / trials))
    return float(beta.ppf(confidence, violations + 1, trials - violations))


@dataclass(frozen=True)
class Certificate:
    """The result of a random-start check of Eq. 19 at one horizon."""

    trials: int
    violations: int
    confidence: float
    horizon: int
    upper_bound: float
    observed_share: float
    over_headings: bool = False
    peak: int = 0  # random starts in the target peak (feasible, not violating)
    seed: int | None = None
    theta: float | None = None  # the start heading when not over headings

    @classmethod
    def from_counts(
        cls,
        violations: int,
        trials: int,
        confidence: float,
        horizon: int,
        over_headings: bool = False,
        **details: Any,
    ) -> Certificate:
        """The certificate of ``violations`` among ``trials`` random starts, its bound at
        ``confidence`` (:func:`clopper_pearson_upper`); ``details``: the other fields."""
        return cls(
            trials=int(trials),
            violations=int(violations),
            confidence=float(confidence),
            horizon=int(horizon),
            upper_bound=clopper_pearson_upper(int(violations), int(trials), confidence),
            observed_share=int(violations) / int(trials),
            over_headings=bool(over_headings),
            **details,
        )

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Certificate:
        """The certificate of an analysis.json section (the bound recomputed from the counts)."""
        keys = ("over_headings", "peak", "seed", "theta")
        return cls.from_counts(
            data["violations"],
            data["trials"],
            data["confidence"],
            data["horizon"],
            **{key: data[key] for key in keys if key in data},
        )

    def statement(self) -> str:
        """The certificate in words a reader can quote."""
        space = "feasible start space" if self.over_headings else "feasible area"
        return (
            f"With {_percent(self.confidence)} confidence, at most {_percent(self.upper_bound)} "
            f"of the {space} violates the decrease condition at n = {self.horizon} "
            f"({self.violations:,} violations among {self.trials:,} random starts)."
        )

    def to_dict(self) -> dict:
        return {**asdict(self), "statement": self.statement()}


def _percent(share: float) -> str:
    """A share as a percentage with three significant digits (99%, 0.0461%, 12.5%)."""
    return f"{100.0 * share:.3g}%"


def random_feasible_starts(
    scenario: Scenario, count: int, rng: np.random.Generator, theta: float | None = None
) -> np.ndarray:
    """``count`` starts (x, y, theta) uniform over the feasible area (Decisions), float32.

    ``theta``: the start heading; None draws it uniformly in [-pi, pi) too.
    """
    x_min, x_max, y_min, y_max = scenario.area
    kept: list[np.ndarray] = []
    have = 0
    for _ in range(_MAX_ROUNDS):
        wanted = count - have
        if wanted <= 0:
            break
        draws = int(wanted * 1.25) + 16
        xy = np.stack(
            [rng.uniform(x_min, x_max, draws), rng.uniform(y_min, y_max, draws)], axis=-1
        ).astype(np.float32)
        headings = rng.uniform(-math.pi, math.pi, draws) if theta is None else np.full(draws, theta)
        starts = np.concatenate([xy, headings[:, None].astype(np.float32)], axis=1)
        free = ~dynamics.start_infeasible(scenario, xy)
        kept.append(starts[free][:wanted])
        have += kept[-1].shape[0]
    if have < count:
        raise AnalysisError(
            f"scenario '{scenario.name}' has almost no feasible area: {have} of {count} random "
            "starts found outside the obstacles' collision distance"
        )
    return np.concatenate(kept)


@dataclass(frozen=True, eq=False)
class RandomStartCheck:
    """The random starts behind a :class:`Certificate` and what each gave (Eq. 19 at n)."""

    certificate: Certificate
    starts: np.ndarray  # (N, 3) float32
    lyapunov_increment: np.ndarray  # (N,) Delta_n L
    peak: np.ndarray  # (N,) bool: in the target peak (L <= 0)
    violating: np.ndarray  # (N,) bool
    grid_share: float | None = None  # the violating share of the feasible grid starts

    def summary(self) -> dict[str, Any]:
        """The ``certificate`` section of analysis.json."""
        return {**self.certificate.to_dict(), "grid_violating_share": self.grid_share}

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays saved in analysis.npz."""
        return {
            "certificate_starts": self.starts,
            "certificate_increment": self.lyapunov_increment,
            "certificate_peak": self.peak,
            "certificate_violating": self.violating,
        }

    def statement(self) -> str:
        return self.certificate.statement()

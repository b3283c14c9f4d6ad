"""Statistical certificates of the decrease condition (beyond the paper's grid).

The grid of Sec. 2.3 says nothing about the space between its points. Starts drawn uniformly at
random over the feasible area are independent Bernoulli trials of "violates Eq. 19"; with k
violations among N starts, the one-sided Clopper-Pearson bound gives, at confidence c, an upper
bound on the violating share p of the feasible area: P(p <= bound) >= c.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from scipy.stats import beta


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

    @classmethod
    def from_counts(
        cls, violations: int, trials: int, confidence: float, horizon: int, over_headings=False
    ) -> Certificate:
        return cls(
            trials=int(trials),
            violations=int(violations),
            confidence=float(confidence),
            horizon=int(horizon),
            upper_bound=clopper_pearson_upper(int(violations), int(trials), confidence),
            observed_share=int(violations) / int(trials),
            over_headings=bool(over_headings),
        )

    def statement(self) -> str:
        """The certificate in words a reader can quote."""
        space = "feasible start space" if self.over_headings else "feasible area"
        return (
            f"With {_percent(self.confidence)} confidence, at most {_percent(self.upper_bound)} "
            f"of the {space} violates the decrease condition at n = {self.horizon} "
            f"({self.violations} violations among {self.trials:,} random starts)."
        )

    def to_dict(self) -> dict:
        return {**asdict(self), "statement": self.statement()}


def _percent(share: float) -> str:
    """A share as a percentage with three significant digits (99%, 0.0461%, 12.5%)."""
    return f"{100.0 * share:.3g}%"

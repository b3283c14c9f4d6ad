"""Clopper-Pearson certificates against known binomial cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import binom

from lyapunav.analysis.certificate import Certificate, clopper_pearson_upper


def test_zero_violations_closed_form():
    for trials in (10, 1000, 20_000):
        bound = clopper_pearson_upper(0, trials, 0.99)
        assert bound == pytest.approx(1 - 0.01 ** (1 / trials), rel=1e-12)
        assert bound == pytest.approx(math.log(100) / trials, rel=0.01 if trials > 100 else 0.3)


@pytest.mark.parametrize(("k", "n", "c"), [(1, 10, 0.95), (3, 100, 0.99), (50, 1000, 0.9)])
def test_bound_is_where_the_binomial_tail_equals_one_minus_confidence(k, n, c):
    # The exact upper bound p solves P(X <= k | n, p) = 1 - c.
    p = clopper_pearson_upper(k, n, c)
    assert binom.cdf(k, n, p) == pytest.approx(1 - c, rel=1e-6)


def test_known_value():
    # Clopper-Pearson one-sided 95% upper bound for 1 success in 10 trials: 0.3942 (tables).
    assert clopper_pearson_upper(1, 10, 0.95) == pytest.approx(0.3942, abs=1e-4)


def test_all_violations_bound_is_one():
    assert clopper_pearson_upper(5, 5, 0.99) == 1.0


@pytest.mark.parametrize("share", [0.001, 0.02, 0.3])
def test_exact_coverage_is_at_least_the_confidence(share):
    trials, confidence = 400, 0.9
    counts = np.arange(trials + 1)
    covers = np.array([clopper_pearson_upper(int(k), trials, confidence) >= share for k in counts])
    assert binom.pmf(counts, trials, share)[covers].sum() >= confidence


@pytest.mark.parametrize(
    ("args", "match"),
    [((-1, 5, 0.9), "violations"), ((0, 0, 0.9), "trials"), ((0, 5, 1.0), "confidence")],
)
def test_bad_arguments(args, match):
    with pytest.raises(ValueError, match=match):
        clopper_pearson_upper(*args)


def test_statement_in_words():
    certificate = Certificate.from_counts(0, 10_000, 0.99, horizon=200)
    assert certificate.statement() == (
        "With 99% confidence, at most 0.046% of the feasible area violates the decrease "
        "condition at n = 200 (0 violations among 10,000 random starts)."
    )
    assert certificate.to_dict()["upper_bound"] == pytest.approx(4.6041e-4, rel=1e-4)

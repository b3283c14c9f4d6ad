"""Eq. 19's masks, computed once by ``classify``, on a hand-computed example."""

from __future__ import annotations

import numpy as np

from lyapunav.analysis.classify import classify, lyapunov_function, lyapunov_increment


def test_classify_masks_by_hand():
    # starts: ordinary decrease, peak (value(s0) = MaxReward), infeasible, Delta L exactly 0,
    # Delta L > 0, NaN value at s_n, NaN value at s_0
    max_reward = 100.0
    value_start = np.array([50.0, 100.0, 10.0, 30.0, 40.0, 20.0, np.nan], np.float32)
    value_end = np.array([60.0, 100.0, 90.0, 30.0, 35.0, np.nan, 50.0], np.float32)
    infeasible = np.array([False, False, True, False, False, False, False])
    lyapunov = lyapunov_function(max_reward, value_start)
    increment = lyapunov_increment(value_start, value_end)

    masks = classify(infeasible, lyapunov, increment)

    np.testing.assert_array_equal(masks.peak, [False, True, False, False, False, False, False])
    np.testing.assert_array_equal(masks.counted, [True, False, False, True, True, True, True])
    # Delta L = 0 breaks the strict inequality; a NaN L or Delta L breaks it too
    np.testing.assert_array_equal(masks.violating, [False, False, False, True, True, True, True])
    assert all(mask.dtype == bool for mask in masks)


def test_classify_broadcasts_the_positions_over_headings():
    infeasible = np.array([[True, False]])  # (ny, nx) = (1, 2)
    lyapunov = np.array([[[5.0, -1.0]], [[5.0, 5.0]]])  # (K, ny, nx) = (2, 1, 2)
    increment = np.array([[[1.0, 1.0]], [[1.0, -1.0]]])

    peak, counted, violating = classify(infeasible[None], lyapunov, increment)

    np.testing.assert_array_equal(peak, [[[False, True]], [[False, False]]])
    np.testing.assert_array_equal(counted, [[[False, False]], [[False, True]]])
    np.testing.assert_array_equal(violating, np.zeros((2, 1, 2), bool))


def test_the_papers_conventions_count_the_infeasible_starts():
    # an infeasible start with Delta L > 0, one with Delta L < 0, an infeasible one in the peak
    infeasible = np.array([True, True, True, False])
    lyapunov = np.array([5.0, 5.0, -1.0, 5.0])
    increment = np.array([1.0, -1.0, -1.0, -1.0])

    strict = classify(infeasible, lyapunov, increment, "strict")
    paper = classify(infeasible, lyapunov, increment, "paper")

    np.testing.assert_array_equal(strict.counted, [False, False, False, True])
    np.testing.assert_array_equal(strict.peak, [False, False, False, False])
    np.testing.assert_array_equal(strict.violating, [False, False, False, False])
    np.testing.assert_array_equal(paper.counted, [True, True, False, True])
    np.testing.assert_array_equal(paper.peak, [False, False, True, False])
    np.testing.assert_array_equal(paper.violating, [True, False, False, False])
    assert classify(infeasible, lyapunov, increment).counted.tolist() == strict.counted.tolist()


def test_the_increment_follows_eq_19_not_figure_4_line_17():
    # value(s_0) = 10 < value(s_n) = 30: Eq. 19's Delta L = -20 (decreasing L); Figure 4's line
    # 17 would give +20
    assert lyapunov_increment(np.array([10.0]), np.array([30.0])).tolist() == [-20.0]

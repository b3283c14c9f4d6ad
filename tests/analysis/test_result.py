"""The result of an analysis: masks and verdict of Eq. 19 derived from the grids."""

from __future__ import annotations

import numpy as np

from lyapunav import Scenario
from lyapunav.analysis.result import LyapunovAnalysis


def _synthetic(value_start, value_end, infeasible=None, step=1.0) -> LyapunovAnalysis:
    value_start = np.asarray(value_start, np.float32)
    shape = value_start.shape
    return LyapunovAnalysis(
        scenario=Scenario.paper(),
        parameters={"grid_step": step, "horizon": 1, "theta0": 0.0, "value": "reward"}
        | {"max_reward": 100.0, "connectivity": 4},
        policy={},
        x=np.arange(shape[1]) * step,
        y=np.arange(shape[0]) * step,
        value_start=value_start,
        value_end=np.asarray(value_end, np.float32),
        final_state=np.zeros((*shape, 3), np.float32),
        end_step=np.ones(shape, np.int32),
        outcome=np.zeros(shape, np.int8),
        termination=np.zeros(shape, np.int8),
        infeasible=np.zeros(shape, bool) if infeasible is None else np.asarray(infeasible),
    )


def test_masks_and_verdict_on_a_synthetic_grid():
    value_start = [[1.0, 1.0, 150.0], [1.0, 1.0, 1.0]]
    value_end = [[2.0, 0.5, 1.0], [np.nan, 1.0, 5.0]]
    infeasible = [[False, False, False], [False, False, True]]
    result = _synthetic(value_start, value_end, infeasible)
    np.testing.assert_array_equal(result.peak, [[False, False, True], [False, False, False]])
    np.testing.assert_array_equal(result.counted, [[True, True, False], [True, True, False]])
    np.testing.assert_allclose(result.lyapunov[0, :2], [99.0, 99.0])
    np.testing.assert_allclose(result.lyapunov_increment[0, :2], [-1.0, 0.5])
    # Delta L = 0.5 > 0 breaks Eq. 19, so do Delta L = 0 (not < 0) and a NaN.
    np.testing.assert_array_equal(result.violating, [[False, True, False], [True, True, False]])
    assert not result.stable and result.statistics["violating"] == 3
    stable = _synthetic([[1.0, 1.0]], [[2.0, 3.0]])
    assert stable.stable and stable.verdict == "stable"
    empty = _synthetic([[1.0]], [[2.0]], infeasible=[[True]])
    assert not empty.stable and empty.verdict == "no counted starts"

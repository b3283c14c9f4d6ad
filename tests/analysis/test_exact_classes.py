"""The start classes of the grid (infeasible, target peak) are decided on exact values (SPEC.md):
the counts equal an independent computation in rational arithmetic, on two maps and several
grid steps, whatever float32 makes of the starts exactly at the collision distance or on the edge.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from helpers import paper_data
from lyapunav import Scenario, analyze
from lyapunav.policies import SteerToTarget


def decimal_map() -> Scenario:
    """A 12 m x 9 m map whose obstacle points sit at decimal positions: on the 0.1 m and 0.3 m
    grids some starts lie exactly 0.5 m from (3.3, 2.2) (3-4-5 offsets such as (3.0, 1.8)),
    and (10.1, 7.2), 0.05 m^2 from the target and exactly 5 m from (10.1, 2.2), has reward
    5 / 0.05 + 0.15 * 25 = 103.75 = MaxReward exactly: L = 0, in the target peak."""
    data = paper_data()
    data.update(name="decimal", area={"x": [0.0, 12.0], "y": [0.0, 9.0]})
    data["target"] = {"x": 10.0, "y": 7.0, "theta": 0.0}
    data["obstacles"] = {
        "points": [[3.3, 2.2], [10.1, 2.2], [1.5, 7.5]],
        "segment": [],
        "rectangle": [],
    }
    data["start"] = {"kind": "integer", "x": [0.0, 9.0], "y": [0.0, 9.0], "theta": [0.0, 6.28]}
    data["reward"]["max_reward"] = 103.75
    return Scenario.from_dict(data, source="decimal")


def _q(value: float) -> Fraction:
    """The decimal a float stands for (its shortest repr): 0.1 is 1/10."""
    return Fraction(repr(float(value)))


def _axis(low: float, high: float, step: float) -> list[Fraction]:
    """Every low + k * step within [low, high], exactly (the grid of Sec. 2.3)."""
    low, high, step = _q(low), _q(high), _q(step)
    count = int((high - low) / step) + 1
    return [low + k * step for k in range(count)]


def exact_classes(scenario: Scenario, step: float) -> tuple[np.ndarray, np.ndarray]:
    """(infeasible, peak) per grid start ``[iy, ix]`` in rational arithmetic: infeasible when
    the squared distance to some obstacle point is below the squared collision distance, peak
    when lambda_1 / dist_target^2 + lambda_2 dist_obs^2 >= MaxReward. A float64 pass decides the
    starts far from either boundary (by a margin a million times float64's error); the others
    are decided by Fractions."""
    x_min, x_max, y_min, y_max = scenario.area
    xs, ys = _axis(x_min, x_max, step), _axis(y_min, y_max, step)
    obstacles = [(_q(a), _q(b)) for a, b in scenario.obstacles]
    limit = _q(scenario.collision_distance) ** 2
    target_x, target_y = _q(scenario.target[0]), _q(scenario.target[1])
    lambda_1, lambda_2 = _q(scenario.lambda_1), _q(scenario.lambda_2)
    peak_value = _q(scenario.max_reward)

    grid_x, grid_y = np.meshgrid(np.array(xs, float), np.array(ys, float))
    points = np.asarray(scenario.obstacles, float)
    gaps = (grid_x[..., None] - points[:, 0]) ** 2 + (grid_y[..., None] - points[:, 1]) ** 2
    obstacle2 = gaps.min(axis=-1)
    target2 = (grid_x - float(target_x)) ** 2 + (grid_y - float(target_y)) ** 2
    with np.errstate(divide="ignore"):
        reward = float(lambda_1) / target2 + float(lambda_2) * obstacle2
    infeasible = obstacle2 < float(limit)
    peak = reward >= float(peak_value)
    near_wall = np.abs(obstacle2 - float(limit)) < 1e-6
    near_peak = np.abs(reward - float(peak_value)) < 1e-6 * float(peak_value)
    for row, column in zip(*np.nonzero(near_wall | near_peak), strict=True):
        x, y = xs[column], ys[row]
        nearest = min((x - a) ** 2 + (y - b) ** 2 for a, b in obstacles)
        infeasible[row, column] = nearest < limit
        target = (x - target_x) ** 2 + (y - target_y) ** 2
        peak[row, column] = target == 0 or lambda_1 / target + lambda_2 * nearest >= peak_value
    return infeasible, peak


CASES = [("paper", 0.1), ("paper", 0.3), ("decimal", 0.1), ("decimal", 0.3)]


@pytest.fixture(scope="module")
def maps() -> dict[str, Scenario]:
    return {"paper": Scenario.paper(), "decimal": decimal_map()}


@pytest.mark.parametrize(("name", "step"), CASES)
def test_the_counts_equal_exact_arithmetic(maps, name, step):
    scenario = maps[name]
    infeasible, peak = exact_classes(scenario, step)
    for conventions in ("strict", "paper"):
        result = analyze(
            SteerToTarget(scenario),
            scenario,
            grid_step=step,
            horizon=2,
            conventions=conventions,
            progress=False,
        )
        assert result.infeasible.shape == infeasible.shape
        np.testing.assert_array_equal(result.infeasible, infeasible)
        statistics = result.statistics
        assert statistics["infeasible"] == int(infeasible.sum())
        if conventions == "strict":
            assert statistics["peak"] == int((peak & ~infeasible).sum())
            assert statistics["counted"] == int((~peak & ~infeasible).sum())
        else:  # the infeasible starts are counted too
            assert statistics["peak"] == int(peak.sum())
            assert statistics["counted"] == int((~peak).sum())
        judged = result.counted | result.peak
        np.testing.assert_array_equal(judged, ~infeasible | (conventions == "paper"))


def test_the_boundary_starts_of_the_decimal_map(maps):
    """On the 0.1 m grid: the 3-4-5 starts around (3.3, 2.2) are feasible, (10.1, 7.2) is in
    the peak (L = 0 exactly), and float32 would have it otherwise."""
    scenario = maps["decimal"]
    result = analyze(SteerToTarget(scenario), scenario, grid_step=0.1, horizon=2)
    column = {round(float(x), 6): ix for ix, x in enumerate(result.x)}
    row = {round(float(y), 6): iy for iy, y in enumerate(result.y)}
    for x, y in ((3.0, 1.8), (3.6, 1.8), (3.0, 2.6), (3.6, 2.6), (2.9, 1.9), (3.7, 2.5)):
        assert not result.infeasible[row[y], column[x]], (x, y)
    assert result.infeasible[row[1.9], column[3.0]]  # 0.42 m away
    assert result.peak[row[7.2], column[10.1]] and result.lyapunov[row[7.2], column[10.1]] == 0
    assert not result.peak[row[6.8], column[10.1]]  # 5 / 0.05 + 0.15 * 4.6^2 < 103.75


def test_the_papers_grid_counts_with_steer_to_target():
    """The paper's 0.1 m grid at n = 200: 16,455 feasible starts (12 of them exactly 0.5 m from
    a block corner, such as (8.1, 6.2) from (8.5, 6.5)), 21 in the target peak, 16,434 counted;
    as exact arithmetic counts them."""
    scenario = Scenario.paper()
    result = analyze(SteerToTarget(scenario), scenario, grid_step=0.1, horizon=200)
    infeasible, peak = exact_classes(scenario, 0.1)
    statistics = result.statistics
    feasible = statistics["starts"] - statistics["infeasible"]
    assert feasible == int((~infeasible).sum()) == 16455
    assert statistics["counted"] == int((~infeasible & ~peak).sum()) == 16434
    assert statistics["peak"] == 21
    at_corner = [(8.1, 6.2), (8.2, 6.1), (8.1, 7.8), (9.9, 6.2), (9.8, 6.1), (9.9, 7.8)]
    for x, y in at_corner:
        ix, iy = int(round(x / 0.1)), int(round(y / 0.1))
        assert result.counted[iy, ix], (x, y)

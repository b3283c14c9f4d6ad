"""Focused training starts (lyapunav.guided.focus): the share, the cells, the choice, feasibility,
and the
focus starts of an analysis."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import SMALL
from lyapunav import dynamics
from lyapunav.analysis.analyze import analyze
from lyapunav.env.navigation import sample_start
from lyapunav.errors import PresetError
from lyapunav.guided.focus import (
    StartFocus,
    capacity_for,
    check_share,
    focus_at,
    focus_from_analysis,
    focus_mask,
    focus_points,
    free_cells,
    no_focus,
    training_start,
)
from lyapunav.policies import MLPPolicy
from lyapunav.rollout import OUTCOMES

N = 20_000
SIGMAS = 5.0


#: Focus starts far from the integer starts 1..4 (every cell at x, y >= 4.55), each with its own
#: heading, so that a start tells which focus start it came from.
POINTS = np.array(
    [
        [4.75, 4.75, 0.3],
        [5.25, 4.75, 0.7],
        [4.75, 5.25, 1.1],
        [5.5, 5.5, 1.5],
        [5.0, 5.75, 1.9],
    ],
    np.float32,
)
HALF = np.array([0.2, 0.1], np.float32)  # different in x and y: the axes must not be swapped


def make_focus(points: np.ndarray, share: float, half=HALF, capacity: int = 8) -> StartFocus:
    """Padding rows at (0, 0, 0): never to be chosen."""
    return focus_at(SMALL, points, share, half, capacity)


@jax.jit
def _draw(focus: StartFocus, keys: jax.Array) -> jax.Array:
    return jax.vmap(lambda key: training_start(SMALL, focus, key))(keys)


@jax.jit
def _baseline(keys: jax.Array) -> jax.Array:
    return jax.vmap(lambda key: sample_start(SMALL, key))(keys)


def draw(focus: StartFocus, count: int = N, seed: int = 0) -> np.ndarray:
    return np.asarray(_draw(focus, jax.random.split(jax.random.key(seed), count)))


def baseline(count: int = N, seed: int = 0) -> np.ndarray:
    return np.asarray(_baseline(jax.random.split(jax.random.key(seed), count)))


def source_of(starts: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The index of the focus start whose heading a start carries, -1 for none."""
    matches = starts[:, None, 2] == points[None, :, 2]
    return np.where(matches.any(axis=1), matches.argmax(axis=1), -1)


def feasible(starts: np.ndarray) -> np.ndarray:
    xy = jnp.asarray(starts[:, :2])
    return ~np.asarray(dynamics.collided(SMALL, xy) | dynamics.outside(SMALL, xy))


def assert_binomial(hits: int, trials: int, p: float) -> None:
    sigma = math.sqrt(trials * p * (1 - p))
    assert abs(hits - trials * p) <= SIGMAS * sigma, (hits, trials, p)


# -- the sampling ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def plain() -> np.ndarray:
    return baseline()


@pytest.mark.parametrize("share", [0.25, 0.5, 1.0])
def test_a_share_of_the_starts_lies_in_the_focus_cells(share, plain):
    starts = draw(make_focus(POINTS, share))
    in_cells = (starts[:, 0] > 4.5) & (starts[:, 1] > 4.5)
    # the scenario's own starts are integers in 1..4: disjoint from the cells
    assert plain[:, :2].max() <= 4.0
    assert_binomial(int(in_cells.sum()), N, share)
    source = source_of(starts, POINTS)
    assert np.array_equal(source >= 0, in_cells)  # focused: exactly a focus start's heading
    # every focused start lies within half a grid step (in x and in y) of its focus start
    focused, origin = starts[in_cells], POINTS[source[in_cells]]
    offset = np.abs(focused[:, :2] - origin[:, :2])
    assert np.all(offset <= HALF * (1 + 1e-6) + 1e-6)
    # ... uniformly over the cell, not at its grid start only
    assert np.mean(offset / HALF, axis=0) == pytest.approx([0.5, 0.5], abs=0.03)
    assert np.all(offset.max(axis=0) > 0.95 * HALF)
    # the other starts are the scenario's, drawn with the same key as without focus
    assert np.array_equal(starts[~in_cells], plain[~in_cells])
    assert np.all(feasible(starts))


def test_the_focus_starts_are_chosen_uniformly():
    starts = draw(make_focus(POINTS, 1.0), seed=1)
    source = source_of(starts, POINTS)
    assert np.all(source >= 0)  # never a padding row of the capacity
    counts = np.bincount(source, minlength=len(POINTS))
    expected = N / len(POINTS)
    chi_square = float(np.sum((counts - expected) ** 2 / expected))
    # 4 degrees of freedom: P(chi2 > 23.5) < 1e-4
    assert chi_square < 23.5, counts
    for count in counts:
        assert_binomial(int(count), N, 1 / len(POINTS))


def test_cells_overlapping_an_obstacle_or_the_border_give_feasible_starts():
    points = np.array(
        [
            [3.0, 3.6, 0.5],  # 0.6 m above the obstacle at (3, 3): the cell's lower part collides
            [5.9, 5.9, 1.0],  # the cell reaches past the area's corner
            [2.0, 0.6, 2.0],  # the cell's lower part is within 0.5 m of the wall along y = 0
        ],
        np.float32,
    )
    half = np.array([0.25, 0.25], np.float32)
    assert np.all(feasible(points))  # the grid starts themselves are feasible
    starts = draw(make_focus(points, 1.0, half=half, capacity=4), seed=2)
    assert np.all(feasible(starts))
    source = source_of(starts, points)
    assert np.all(source >= 0)
    origin = points[source]
    assert np.all(np.abs(starts[:, :2] - origin[:, :2]) <= half + 1e-6)
    at_grid_start = np.all(starts[:, :2] == origin[:, :2], axis=1)
    rng = np.random.default_rng(0)
    for index, point in enumerate(points):
        # part of each cell is blocked (numpy, by Monte Carlo): its episodes start at the grid start
        cell = point[:2] + rng.uniform(-1.0, 1.0, (200_000, 2)) * half
        assert 0.05 < float(np.mean(~SMALL.is_free(cell))) < 0.6
        assert np.all(at_grid_start[source == index])


def test_the_cells_spread_exactly_where_they_are_wholly_free():
    half = np.array([0.25, 0.25], np.float32)
    rng = np.random.default_rng(1)
    candidates = rng.uniform(0.3, 5.7, (400, 2))
    candidates = candidates[SMALL.is_free(candidates)]
    points = np.concatenate([candidates, np.zeros((len(candidates), 1))], axis=1)
    spread = free_cells(SMALL, points, half)
    assert spread.any() and not spread.all()
    for point, free in zip(points, spread, strict=True):
        cell = point[:2] + rng.uniform(-1.0, 1.0, (4000, 2)) * half
        if free:  # conservative: a cell called free is free everywhere
            assert SMALL.is_free(cell).all()


@pytest.mark.parametrize("case", ["share 0", "count 0", "no_focus"])
def test_without_focus_the_starts_are_the_scenarios_own(case, plain):
    focus = {
        "share 0": make_focus(POINTS, 0.0),
        "count 0": make_focus(POINTS, 1.0)._replace(count=jnp.asarray(0, jnp.int32)),
        "no_focus": no_focus(8),
    }[case]
    assert np.array_equal(draw(focus), plain)


# -- the focus starts of an analysis --------------------------------------------------------


@pytest.fixture(scope="module")
def analysis():
    """A random actor on the small map: violation zones, collisions, and infeasible starts."""
    return analyze(MLPPolicy.random(3), SMALL, grid_step=0.5, horizon=60, theta0=0.7)


@pytest.fixture(scope="module")
def swept():
    """The same at three headings."""
    return analyze(MLPPolicy.random(3), SMALL, grid_step=0.5, horizon=60, headings=3)


def lost(outcome: np.ndarray) -> np.ndarray:
    """The starts that do not navigate: collision or none."""
    return (outcome == OUTCOMES.index("collision")) | (outcome == OUTCOMES.index("none"))


def test_focus_starts_are_the_violating_and_the_feasible_starts_that_do_not_navigate(analysis):
    # one start that keeps Eq. 19 and navigated is made to hover (outcome none) instead
    kept = ~analysis.violating & ~analysis.infeasible & ~lost(analysis.outcome)
    row, column = np.argwhere(kept)[0]
    outcome = analysis.outcome.copy()
    outcome[row, column] = OUTCOMES.index("none")
    analysis = dataclasses.replace(analysis, outcome=outcome)
    collided = analysis.outcome == OUTCOMES.index("collision")
    hovered = analysis.outcome == OUTCOMES.index("none")
    expected = analysis.violating | (lost(analysis.outcome) & ~analysis.infeasible)
    # the test means something: each kind of start is there
    assert (analysis.violating & ~collided).any()
    assert (collided & ~analysis.violating & ~analysis.infeasible).any()
    assert (hovered & ~analysis.violating & ~analysis.infeasible).any()
    assert (analysis.infeasible & collided).any()
    mask = focus_mask(analysis)
    assert mask.shape == analysis.infeasible.shape and mask.dtype == bool
    assert np.array_equal(mask, expected)
    assert not (mask & analysis.infeasible).any()
    points = focus_points(analysis)
    assert points.dtype == np.float32 and points.shape == (int(expected.sum()), 3)
    rows, columns = np.nonzero(expected)
    wanted = np.stack([analysis.x[columns], analysis.y[rows]], axis=-1).astype(np.float32)
    assert {tuple(p) for p in points[:, :2].tolist()} == {tuple(p) for p in wanted.tolist()}
    assert np.all(points[:, 2] == np.float32(0.7))
    assert np.all(feasible(points))


def test_a_sweeps_focus_starts_are_every_failing_start_at_its_heading(swept):
    sweep = swept.headings
    feasible_start = ~swept.infeasible[None]
    expected = sweep.violating | (lost(sweep.outcome) & feasible_start)
    # a position that fails at one heading and not at another: the sweep adds starts
    assert (expected.any(axis=0) & ~expected.all(axis=0)).any()
    points = focus_points(swept)
    index, rows, columns = np.nonzero(expected)
    wanted = np.stack([swept.x[columns], swept.y[rows], sweep.theta[index]], axis=-1)
    assert points.shape == (int(expected.sum()), 3)
    assert np.array_equal(points, wanted.astype(np.float32))
    assert np.array_equal(focus_mask(swept), expected.any(axis=0))
    assert np.all(feasible(points))


def test_extra_focus_starts_follow_the_analysis(analysis):
    extra = np.array([[2.25, 1.75, 0.4], [3.6, 2.1, -2.0]])
    points = focus_points(analysis, extra)
    count = int(focus_mask(analysis).sum())
    assert points.shape == (count + 2, 3)
    assert np.array_equal(points[:count], focus_points(analysis))
    assert np.array_equal(points[count:], extra.astype(np.float32))
    focus = focus_from_analysis(analysis, 0.5, extra=extra)
    assert int(focus.count) == count + 2
    assert np.array_equal(np.asarray(focus.points[: count + 2]), points)


def test_focus_from_analysis(analysis):
    focus = focus_from_analysis(analysis, 0.3)
    count = int(focus_mask(analysis).sum())
    capacity = focus.points.shape[0]
    assert int(focus.count) == count
    assert capacity >= count and capacity & (capacity - 1) == 0 and capacity < 2 * count
    assert np.array_equal(np.asarray(focus.points[:count]), focus_points(analysis))
    assert float(focus.share) == pytest.approx(0.3)
    assert np.allclose(np.asarray(focus.half_cell), [0.25, 0.25])
    starts = draw(focus, count=4000, seed=4)
    focused = source_of(starts, np.asarray(focus.points[:count]))  # heading 0.7: the focus's
    assert_binomial(int((focused >= 0).sum()), 4000, 0.3)
    assert np.all(feasible(starts))


def test_an_analysis_without_focus_starts_gives_no_focus(analysis, plain):
    # every start decreasing and reaching the goal: nothing to focus on
    stable = dataclasses.replace(
        analysis,
        value_end=analysis.value_start + 1.0,
        outcome=np.full_like(analysis.outcome, OUTCOMES.index("goal")),
    )
    assert not focus_mask(stable).any() and focus_points(stable).shape == (0, 3)
    focus = focus_from_analysis(stable, 0.8)
    assert int(focus.count) == 0 and float(focus.share) == 0.0
    assert np.array_equal(draw(focus), plain)


def test_capacity_is_a_power_of_two():
    assert [capacity_for(n) for n in (0, 1, 2, 3, 4, 5, 64, 65)] == [1, 1, 2, 4, 4, 8, 64, 128]


@pytest.mark.parametrize("share", [-0.1, 1.5, float("nan")])
def test_check_share_rejects_values_outside_0_1(share, analysis):
    with pytest.raises(PresetError, match="--focus-share"):
        check_share(share)
    with pytest.raises(PresetError, match="--focus-share"):
        focus_from_analysis(analysis, share)


def test_check_share_accepts_0_and_1():
    assert check_share(0) == 0.0 and check_share(1) == 1.0 and check_share(0.5) == 0.5

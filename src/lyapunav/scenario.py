"""Scenarios: the map, the target, the vehicle and the reward constants (SPEC.md, Scenario).

A scenario is data, read from a TOML file and validated on load. The shipped default,
``scenarios/paper.toml``, is the map of the paper's Figure 6 as decided in SPEC.md. The file's
models and the expansion of its obstacle shapes into points are in :mod:`lyapunav.scenario_spec`;
here is the :class:`Scenario` built from them, and the checks across fields that a schema cannot
express (float32 resolution, target and starts inside the area and free).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from lyapunav.errors import ScenarioError, located
from lyapunav.files import load_model, validate_model
from lyapunav.scenario_spec import FLOAT32_MAX, ScenarioSpec, StartSpec, expand_obstacles

#: Floor of dist_target in Eq. 13 so that the reward stays finite (SPEC.md, Decision).
TARGET_DISTANCE_FLOOR = 1e-6
#: The most integer training-start cells (the paper's 0..10 x 0..10 has 121).
#: Tolerance (m) of the exact classification of starts: far below any real gap between a start's
#: obstacle distance and the collision distance (grid values are decimals: on a 0.001 m grid the
#: gap is at least 1e-6 m), far above float64 rounding at the map's coordinates (about 1e-15 m).
#: A start within it of the collision distance or of the area's edge lies on it: feasible.
EXACT_TOLERANCE = 1e-9
#: The scenarios that ship in ``lyapunav/scenarios/`` (:meth:`Scenario.shipped`).
SHIPPED = ("paper", "detour")
MAX_START_CELLS = 1_000_000
#: A length (the step V dt, the collision distance, the goal radius) must span at least this many
#: float32 steps at the largest coordinate of the map, or the positions cannot resolve it.
RESOLUTION_ULPS = 64


@dataclass(frozen=True, eq=False)
class Scenario:
    """A navigation scenario: area, obstacle points, target, vehicle and reward constants.

    Build it with :meth:`paper`, :meth:`from_toml` or :meth:`from_dict`. Instances are immutable;
    they compare and hash by content (not by ``source``, which only names them in messages), so
    they can be static arguments of ``jax.jit`` and equal scenarios share compiled programs (an
    agent loaded twice, or every agent of one scenario, compiles its rollout once).
    """

    spec: ScenarioSpec
    source: str = "<memory>"
    obstacles: np.ndarray = field(init=False, repr=False)
    _key: str = field(init=False, repr=False)

    def __post_init__(self) -> None:
        _check_start_cells(self.spec.start, self.source)
        points = expand_obstacles(self.spec.obstacles, self.source)
        points.setflags(write=False)
        object.__setattr__(self, "obstacles", points)
        object.__setattr__(self, "_key", self.spec.model_dump_json())
        _check_geometry(self)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Scenario) and other._key == self._key

    def __hash__(self) -> int:
        return hash(self._key)

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def paper(cls) -> Scenario:
        """The default scenario of the paper (Figure 6, Sec. 3.1)."""
        return cls.shipped("paper")

    @classmethod
    @functools.cache
    def shipped(cls, name: str) -> Scenario:
        """A scenario that ships with lyapunav, by name (:data:`SHIPPED`): ``paper``, the
        paper's map, or ``detour``, a second map (another target corner, a wall to go around);
        one instance per name."""
        if name not in SHIPPED:
            raise ScenarioError(f"no shipped scenario {name!r}; shipped: {', '.join(SHIPPED)}")
        text = resources.files("lyapunav").joinpath(f"scenarios/{name}.toml").read_text("utf-8")
        return cls.from_toml_text(text, source=name)

    @classmethod
    def from_toml(cls, path: str | Path) -> Scenario:
        """Read and validate a scenario file; any problem raises :class:`ScenarioError`."""
        return cls(spec=load_model(path, ScenarioSpec, ScenarioError), source=str(path))

    @classmethod
    def from_toml_text(cls, text: str, source: str = "<memory>") -> Scenario:
        return cls(spec=load_model(source, ScenarioSpec, ScenarioError, text), source=source)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<memory>") -> Scenario:
        return cls(spec=validate_model(data, ScenarioSpec, ScenarioError, source), source=source)

    @classmethod
    def resolve(cls, scenario: Scenario | str | Path | None) -> Scenario:
        """A Scenario from a Scenario, a shipped name (``"paper"``, ``"detour"``; a file of that
        name in the working folder comes first, a folder does not), a file path, or None (the
        paper's)."""
        if scenario is None:
            return cls.paper()
        if str(scenario) in SHIPPED and not Path(str(scenario)).is_file():
            return cls.shipped(str(scenario))
        if isinstance(scenario, Scenario):
            return scenario
        return cls.from_toml(scenario)

    def to_dict(self) -> dict[str, Any]:
        """The scenario as plain data (the content of a scenario file); inverse of from_dict."""
        return self.spec.model_dump(mode="json")

    def with_starts_over_area(self) -> Scenario:
        """This scenario with the start distribution of its analysis grid: x0, y0 uniform over
        the whole area and theta0 uniform in [0, 2 pi) (the paper's starts are integers in
        0..10, Sec. 3; the grid of the analysis covers the area)."""
        x_low, x_high, y_low, y_high = self.area
        start = StartSpec(
            kind="uniform", x=[x_low, x_high], y=[y_low, y_high], theta=[0.0, 2.0 * math.pi]
        )
        return Scenario(spec=self.spec.model_copy(update={"start": start}), source=self.source)

    # -- convenient views ---------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def target(self) -> tuple[float, float, float]:
        """(x, y, theta) of the target (Sec. 3.1)."""
        t = self.spec.target
        return (t.x, t.y, t.theta)

    @property
    def area(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the navigation area."""
        a = self.spec.area
        return (a.x[0], a.x[1], a.y[0], a.y[1])

    @property
    def collision_distance(self) -> float:
        return self.spec.collision_distance

    @property
    def goal_radius(self) -> float:
        return self.spec.goal_radius

    @property
    def speed(self) -> float:
        return self.spec.vehicle.speed

    @property
    def dt(self) -> float:
        return self.spec.vehicle.dt

    @property
    def alpha_3(self) -> float:
        return self.spec.vehicle.alpha_3

    @property
    def lambda_1(self) -> float:
        return self.spec.reward.lambda_1

    @property
    def lambda_2(self) -> float:
        return self.spec.reward.lambda_2

    @property
    def max_reward(self) -> float:
        return self.spec.reward.max_reward

    @property
    def start(self) -> StartSpec:
        return self.spec.start

    @property
    def max_obstacle_distance(self) -> float:
        """An upper bound of the obstacle distance of any point of the area (Eq. 11)."""
        if len(self.obstacles) == 0:
            return 0.0
        x_min, x_max, y_min, y_max = self.area
        corners = np.array([[x_min, y_min], [x_min, y_max], [x_max, y_min], [x_max, y_max]])
        gaps = np.linalg.norm(corners[:, None, :] - self.obstacles[None], axis=-1)
        return float(gaps.min(axis=1).max() + math.hypot(x_max - x_min, y_max - y_min))

    def free_start_cells(self) -> np.ndarray:
        """For an ``integer`` start distribution, the (M, 2) integer starts that are free."""
        xs, ys = _integer_axes(self.spec.start)
        grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
        return grid[self.is_free(grid)]

    def start_obstacle_distance(self, xy: np.ndarray) -> np.ndarray:
        """dist_obs of Eq. 11 at positions (..., 2) in float64 (the nearest obstacle point from a
        k-d tree, fast on large maps); +inf without obstacles."""
        xy = np.asarray(xy, np.float64)[..., :2]
        if len(self.obstacles) == 0:
            return np.full(xy.shape[:-1], np.inf)
        distance, _ = self._tree.query(xy.reshape(-1, 2))
        return np.asarray(distance, np.float64).reshape(xy.shape[:-1])

    def start_collided(self, xy: np.ndarray) -> np.ndarray:
        """Positions (..., 2) closer than the collision distance to an obstacle point (Sec. 2.2),
        exactly: one within :data:`EXACT_TOLERANCE` of the collision distance is at it, so not
        in collision (the 3-4-5 starts such as (8.1, 6.2) from (8.5, 6.5); SPEC.md)."""
        limit = self.collision_distance - EXACT_TOLERANCE
        return self.start_obstacle_distance(xy) < limit

    def start_outside(self, xy: np.ndarray) -> np.ndarray:
        """Positions (..., 2) outside the navigation area, exactly: one within
        :data:`EXACT_TOLERANCE` of the area's edge is on it, so inside."""
        xy = np.asarray(xy, np.float64)
        x_min, x_max, y_min, y_max = self.area
        x, y = xy[..., 0], xy[..., 1]
        return (
            (x < x_min - EXACT_TOLERANCE)
            | (x > x_max + EXACT_TOLERANCE)
            | (y < y_min - EXACT_TOLERANCE)
            | (y > y_max + EXACT_TOLERANCE)
        )

    def is_free(self, xy: np.ndarray) -> np.ndarray:
        """Whether positions (..., 2) are feasible starts: inside the area and not in collision,
        decided exactly (:meth:`start_collided`, :meth:`start_outside`). The one rule for grid
        starts, random starts and training starts alike."""
        return ~(self.start_collided(xy) | self.start_outside(xy))

    @functools.cached_property
    def _tree(self) -> cKDTree:
        return cKDTree(np.asarray(self.obstacles, np.float64))

    def summary(self) -> dict[str, Any]:
        """A short description for ``lyapunav scenario check``."""
        x_min, x_max, y_min, y_max = self.area
        return {
            "name": self.name,
            "source": self.source,
            "area": f"x in [{x_min:g}, {x_max:g}] m, y in [{y_min:g}, {y_max:g}] m",
            "obstacle points": len(self.obstacles),
            "target": "({:g}, {:g}, {:g})".format(*self.target),
            "collision distance": f"{self.collision_distance:g} m",
            "goal radius": f"{self.goal_radius:g} m",
            "vehicle": f"V = {self.speed:g} m/s, dt = {self.dt:g} s, alpha_3 = {self.alpha_3:g}",
            "reward": (
                f"lambda_1 = {self.lambda_1:g}, lambda_2 = {self.lambda_2:g}, "
                f"MaxReward = {self.max_reward:g}"
            ),
            "starts": _describe_starts(self),
        }


def _describe_starts(scenario: Scenario) -> str:
    start = scenario.start
    theta = f"theta0 in [{start.theta[0]:g}, {start.theta[1]:g})"
    if start.kind == "integer":
        count = len(scenario.free_start_cells())
        return f"integer x0 in {list(start.x)}, y0 in {list(start.y)} ({count} free), {theta}"
    return f"uniform x0 in {list(start.x)}, y0 in {list(start.y)}, {theta}"


def _integer_axes(start: StartSpec) -> tuple[np.ndarray, np.ndarray]:
    """The integers of the x and y ranges of an ``integer`` start distribution."""
    xs = np.arange(math.ceil(start.x[0]), math.floor(start.x[1]) + 1, dtype=float)
    ys = np.arange(math.ceil(start.y[0]), math.floor(start.y[1]) + 1, dtype=float)
    return xs, ys


def _check_start_cells(start: StartSpec, source: str) -> None:
    """Refuse, before making them, more than MAX_START_CELLS integer start cells."""
    if start.kind != "integer":
        return
    count = 1.0
    for low, high in (start.x, start.y):
        count *= max(0.0, math.floor(high) - math.ceil(low) + 1.0)
    if count > MAX_START_CELLS:
        problem = (
            f"{count:.4g} integer start cells, more than {MAX_START_CELLS:,}; "
            'use kind = "uniform" or smaller ranges'
        )
        raise ScenarioError(located(source, "start", problem))


def _check_float32(scenario: Scenario) -> None:
    """The lengths must be resolvable by float32 positions at the map's largest coordinate, and
    the reward (Eq. 13, whose target term is largest at the distance floor) finite in float32."""
    spec, src = scenario.spec, scenario.source
    coordinates = [*scenario.area, *scenario.target[:2], *np.abs(scenario.obstacles).ravel()]
    largest = np.float32(max(abs(value) for value in coordinates))
    resolution = RESOLUTION_ULPS * float(np.spacing(largest))
    step = float(np.float32(spec.vehicle.speed) * np.float32(spec.vehicle.dt))
    lengths = (
        ("vehicle", "the step speed x dt", step),
        ("collision_distance", "the collision distance", spec.collision_distance),
        ("goal_radius", "the goal radius", spec.goal_radius),
    )
    x_min, x_max, y_min, y_max = scenario.area
    diagonal = math.hypot(x_max - x_min, y_max - y_min)
    if not step <= diagonal:
        problem = f"the step speed x dt, {step:.4g} m, crosses the whole area ({diagonal:g} m)"
        raise ScenarioError(located(src, "vehicle", problem))
    for key, name, length in lengths:
        if not resolution <= length:
            problem = (
                f"{name}, {length:.4g} m, is not resolvable by float32 positions at "
                f"coordinates up to {float(largest):g} m (at least {resolution:.3g} m, "
                f"{RESOLUTION_ULPS} float32 steps there)"
            )
            raise ScenarioError(located(src, key, problem))
    from_target = spec.reward.lambda_1 / TARGET_DISTANCE_FLOOR**2
    from_obstacles = spec.reward.lambda_2 * scenario.max_obstacle_distance**2
    if not from_target + from_obstacles <= FLOAT32_MAX:
        problem = (
            f"the reward (Eq. 13) reaches {from_target + from_obstacles:.4g} (lambda_1 / "
            f"{TARGET_DISTANCE_FLOOR:g}^2 + lambda_2 x the largest obstacle distance^2), "
            "beyond float32"
        )
        raise ScenarioError(located(src, "reward", problem))


def _check_geometry(scenario: Scenario) -> None:
    """Cross-field checks that a schema cannot express."""
    _check_float32(scenario)
    spec, src = scenario.spec, scenario.source
    x_min, x_max, y_min, y_max = scenario.area
    target = spec.target
    if not (x_min <= target.x <= x_max and y_min <= target.y <= y_max):
        raise ScenarioError(located(src, "target", "lies outside the area"))
    if not scenario.is_free(np.array([target.x, target.y])):
        raise ScenarioError(
            located(src, "target", "lies within the collision distance of an obstacle")
        )
    start = spec.start
    for name, (low, high), (a_low, a_high) in (
        ("start.x", start.x, (x_min, x_max)),
        ("start.y", start.y, (y_min, y_max)),
    ):
        if low < a_low or high > a_high:
            raise ScenarioError(located(src, name, f"range {[low, high]} leaves the area"))
    if not _has_free_start(scenario):
        raise ScenarioError(located(src, "start", "no free start: every start is in collision"))


def _has_free_start(scenario: Scenario) -> bool:
    start = scenario.spec.start
    if start.kind == "integer":
        return len(scenario.free_start_cells()) > 0
    xs = np.linspace(start.x[0], start.x[1], 201)
    ys = np.linspace(start.y[0], start.y[1], 201)
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)
    return bool(scenario.is_free(grid).any())

"""Scenarios: the map, the target, the vehicle and the reward constants (SPEC.md, Scenario).

A scenario is data, read from a TOML file and validated on load. The shipped default,
``scenarios/paper.toml``, is the map of the paper's Figure 6 as decided in SPEC.md. Obstacles are
points ("crosses"); a file lists points and shapes that expand to points: a ``segment`` sampled
every ``spacing`` metres and a filled ``rectangle`` of points ``spacing`` apart.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from lyapunav.errors import ScenarioError, located
from lyapunav.files import parse_toml, read_toml

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
#: Two numbers: [low, high] or [x, y] (TOML arrays are lists).
Pair = Annotated[list[float], Field(min_length=2, max_length=2)]


class _Strict(BaseModel):
    """Unknown keys, non-finite and non-numeric values are errors (ints are accepted as floats)."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


def _ordered(pair: Pair, name: str) -> Pair:
    if pair[0] > pair[1]:
        raise ValueError(f"{name} must be [low, high] with low <= high, got {list(pair)}")
    return pair


class AreaSpec(_Strict):
    x: Pair
    y: Pair

    @model_validator(mode="after")
    def _non_empty(self) -> AreaSpec:
        for name, (low, high) in (("x", self.x), ("y", self.y)):
            if not low < high:
                raise ValueError(f"area {name} must be [low, high] with low < high")
        return self


class PoseSpec(_Strict):
    x: float
    y: float
    theta: float = 0.0


class VehicleSpec(_Strict):
    speed: Positive
    dt: Positive
    alpha_3: Positive


class RewardSpec(_Strict):
    lambda_1: NonNegative
    lambda_2: NonNegative
    max_reward: Positive


class SegmentSpec(_Strict):
    start: Pair
    end: Pair
    spacing: Positive


class RectangleSpec(_Strict):
    min: Pair
    max: Pair
    spacing: Positive

    @model_validator(mode="after")
    def _ordered_corners(self) -> RectangleSpec:
        if self.min[0] > self.max[0] or self.min[1] > self.max[1]:
            raise ValueError("rectangle min must be <= max in x and in y")
        return self


class ObstaclesSpec(_Strict):
    points: list[Pair] = []
    segment: list[SegmentSpec] = []
    rectangle: list[RectangleSpec] = []


class StartSpec(_Strict):
    """Training start distribution (Sec. 3).

    ``integer``: x0, y0 uniform over the integers in the ranges; ``uniform``: x0, y0 uniform over
    the box. theta0 is uniform in [theta low, theta high). Starts within the collision distance of
    an obstacle, or outside the area, are drawn again (SPEC.md, Decision (starts)).
    """

    kind: Literal["integer", "uniform"] = "integer"
    x: Pair
    y: Pair
    theta: Pair = [0.0, 2.0 * math.pi]

    @model_validator(mode="after")
    def _ordered_ranges(self) -> StartSpec:
        for name in ("x", "y", "theta"):
            _ordered(getattr(self, name), f"start {name}")
        return self


class ScenarioSpec(_Strict):
    """The validated content of a scenario file."""

    name: str
    description: str = ""
    collision_distance: Positive
    goal_radius: Positive
    area: AreaSpec
    target: PoseSpec
    vehicle: VehicleSpec
    reward: RewardSpec
    obstacles: ObstaclesSpec = ObstaclesSpec()
    start: StartSpec


def _segment_points(seg: SegmentSpec) -> np.ndarray:
    start, end = np.asarray(seg.start, float), np.asarray(seg.end, float)
    length = float(np.linalg.norm(end - start))
    count = int(math.floor(length / seg.spacing + 1e-9)) + 1
    fractions = np.arange(count) * seg.spacing / length if length > 0 else np.zeros(1)
    return start + fractions[:, None] * (end - start)


def _rectangle_points(rect: RectangleSpec) -> np.ndarray:
    axes = [
        low + rect.spacing * np.arange(int(math.floor((high - low) / rect.spacing + 1e-9)) + 1)
        for low, high in ((rect.min[0], rect.max[0]), (rect.min[1], rect.max[1]))
    ]
    grid_x, grid_y = np.meshgrid(*axes, indexing="ij")
    return np.stack([grid_x.ravel(), grid_y.ravel()], axis=-1)


def expand_obstacles(spec: ObstaclesSpec) -> np.ndarray:
    """All obstacle points, (N, 2), listed points first, duplicates (to 1e-9 m) removed."""
    parts = [np.asarray(spec.points, float).reshape(-1, 2)]
    parts += [_segment_points(seg) for seg in spec.segment]
    parts += [_rectangle_points(rect) for rect in spec.rectangle]
    points = np.concatenate(parts, axis=0)
    _, first = np.unique(np.round(points, 9), axis=0, return_index=True)
    return points[np.sort(first)]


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
        points = expand_obstacles(self.spec.obstacles)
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
    @functools.cache
    def paper(cls) -> Scenario:
        """The default scenario of the paper (Figure 6, Sec. 3.1)."""
        text = resources.files("lyapunav").joinpath("scenarios/paper.toml").read_text("utf-8")
        return cls.from_toml_text(text, source="paper")

    @classmethod
    def from_toml(cls, path: str | Path) -> Scenario:
        """Read and validate a scenario file; any problem raises :class:`ScenarioError`."""
        return cls.from_dict(read_toml(path, ScenarioError), source=str(path))

    @classmethod
    def from_toml_text(cls, text: str, source: str = "<memory>") -> Scenario:
        return cls.from_dict(parse_toml(text, source, ScenarioError), source=source)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<memory>") -> Scenario:
        try:
            spec = ScenarioSpec.model_validate(data)
        except ValidationError as exc:
            raise ScenarioError(_describe(exc, source)) from None
        return cls(spec=spec, source=source)

    @classmethod
    def resolve(cls, scenario: Scenario | str | Path | None) -> Scenario:
        """A Scenario from a Scenario, the name ``"paper"``, a file path, or None (the default)."""
        if scenario is None or (str(scenario) == "paper" and not Path(str(scenario)).exists()):
            return cls.paper()
        if isinstance(scenario, Scenario):
            return scenario
        return cls.from_toml(scenario)

    def to_dict(self) -> dict[str, Any]:
        """The scenario as plain data (the content of a scenario file); inverse of from_dict."""
        return self.spec.model_dump(mode="json")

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
        start = self.spec.start
        xs = np.arange(math.ceil(start.x[0]), math.floor(start.x[1]) + 1, dtype=float)
        ys = np.arange(math.ceil(start.y[0]), math.floor(start.y[1]) + 1, dtype=float)
        grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
        return grid[self.is_free(grid)]

    def is_free(self, xy: np.ndarray) -> np.ndarray:
        """Whether positions (..., 2) are inside the area and not within the collision distance."""
        xy = np.asarray(xy, float)
        x_min, x_max, y_min, y_max = self.area
        inside = (
            (xy[..., 0] >= x_min)
            & (xy[..., 0] <= x_max)
            & (xy[..., 1] >= y_min)
            & (xy[..., 1] <= y_max)
        )
        if len(self.obstacles) == 0:
            return inside
        gaps = np.linalg.norm(xy[..., None, :] - self.obstacles, axis=-1).min(axis=-1)
        return inside & (gaps >= self.collision_distance)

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


def _check_geometry(scenario: Scenario) -> None:
    """Cross-field checks that a schema cannot express."""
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


def _describe(exc: ValidationError, source: str) -> str:
    """The first pydantic error as ``FILE: key 'a.b[0].c': problem``."""
    error = exc.errors()[0]
    where = ""
    for part in error["loc"]:
        where += f"[{part}]" if isinstance(part, int) else (f".{part}" if where else str(part))
    kind = error["type"]
    if kind == "missing":
        problem = "missing"
    elif kind == "extra_forbidden":
        problem = "unknown key"
    elif kind == "finite_number":
        problem = "must be a finite number"
    elif kind in ("float_type", "int_type"):
        problem = f"must be a number, got {error.get('input')!r}"
    else:
        problem = error["msg"].removeprefix("Value error, ")
        if "input" in error and not isinstance(error["input"], dict):
            problem += f" (got {error['input']!r})"
    return located(source, where or None, problem)

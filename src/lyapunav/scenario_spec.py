"""The scenario file's models: the pydantic schema of a scenario TOML file (SPEC.md, Scenario).

Every model is strict: an unknown key, a non-finite or non-numeric value is an error naming the
field. Obstacles are points ("crosses"); a file lists points and shapes that expand to points
(:func:`expand_obstacles`): a ``segment`` sampled every ``spacing`` metres and a filled
``rectangle`` of points ``spacing`` apart, counted before they are expanded so that a huge map is
refused before any array is made. :class:`~lyapunav.scenario.Scenario` builds on these models.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

from lyapunav.errors import ScenarioError, located

#: Every equation runs in float32: a scenario's numbers must be finite there, its positive
#: constants must stay positive there (at least the smallest normal float32).
FLOAT32_MAX = float(np.finfo(np.float32).max)
FLOAT32_TINY = float(np.finfo(np.float32).tiny)
#: The most obstacle points a scenario may expand to (the paper's map has 121): each step of
#: each rollout may measure its distance to all of them (Eq. 11).
MAX_OBSTACLE_POINTS = 100_000


def _float32(value: float) -> float:
    if abs(value) > FLOAT32_MAX:
        raise ValueError(f"must be finite in float32, at most {FLOAT32_MAX:.4g} in magnitude")
    return value


def _normal(value: float) -> float:
    if value < FLOAT32_TINY:
        raise ValueError(f"must be at least {FLOAT32_TINY:.4g} (zero in float32 otherwise)")
    return _float32(value)


Number = Annotated[float, AfterValidator(_float32)]
Positive = Annotated[float, Field(gt=0), AfterValidator(_normal)]
NonNegative = Annotated[float, Field(ge=0), AfterValidator(_float32)]
#: Two numbers: [low, high] or [x, y] (TOML arrays are lists).
Pair = Annotated[list[Number], Field(min_length=2, max_length=2)]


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
    x: Number
    y: Number
    theta: Number = 0.0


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


def _samples(length: float, spacing: float) -> float:
    """Points every ``spacing`` m over ``length`` m, both ends included (a float: it may be
    huge, and is compared with the limit before any array is made)."""
    return math.floor(length / spacing + 1e-9) + 1.0


def _segment_length(seg: SegmentSpec) -> float:
    return float(np.linalg.norm(np.asarray(seg.end, float) - np.asarray(seg.start, float)))


def _shape_counts(spec: ObstaclesSpec) -> list[tuple[str, float]]:
    """(key, number of points) of every listed point set and shape, before expanding it."""
    counts = [("obstacles.points", float(len(spec.points)))]
    counts += [
        (f"obstacles.segment[{i}]", _samples(_segment_length(seg), seg.spacing))
        for i, seg in enumerate(spec.segment)
    ]
    counts += [
        (
            f"obstacles.rectangle[{i}]",
            _samples(rect.max[0] - rect.min[0], rect.spacing)
            * _samples(rect.max[1] - rect.min[1], rect.spacing),
        )
        for i, rect in enumerate(spec.rectangle)
    ]
    return counts


def _check_obstacle_count(spec: ObstaclesSpec, source: str) -> None:
    """Refuse, before expanding the shapes, a map of more than MAX_OBSTACLE_POINTS points."""
    counts = _shape_counts(spec)
    total = sum(count for _, count in counts)
    if total > MAX_OBSTACLE_POINTS:
        key, largest = max(counts, key=lambda item: item[1])
        problem = (
            f"expands to {total:.4g} obstacle points, more than {MAX_OBSTACLE_POINTS:,} "
            f"(the largest part, {key}, has {largest:.4g}); choose a larger spacing"
        )
        raise ScenarioError(located(source, "obstacles", problem))


def _segment_points(seg: SegmentSpec) -> np.ndarray:
    start, end = np.asarray(seg.start, float), np.asarray(seg.end, float)
    length = _segment_length(seg)
    count = int(_samples(length, seg.spacing))
    fractions = np.arange(count) * seg.spacing / length if length > 0 else np.zeros(1)
    return start + fractions[:, None] * (end - start)


def _rectangle_points(rect: RectangleSpec) -> np.ndarray:
    axes = [
        low + rect.spacing * np.arange(int(_samples(high - low, rect.spacing)))
        for low, high in ((rect.min[0], rect.max[0]), (rect.min[1], rect.max[1]))
    ]
    grid_x, grid_y = np.meshgrid(*axes, indexing="ij")
    return np.stack([grid_x.ravel(), grid_y.ravel()], axis=-1)


def expand_obstacles(spec: ObstaclesSpec, source: str = "<memory>") -> np.ndarray:
    """All obstacle points, (N, 2), listed points first, duplicates (to 1e-9 m) removed.

    A map of more than :data:`MAX_OBSTACLE_POINTS` points raises ScenarioError, before any
    array is made.
    """
    _check_obstacle_count(spec, source)
    parts = [np.asarray(spec.points, float).reshape(-1, 2)]
    parts += [_segment_points(seg) for seg in spec.segment]
    parts += [_rectangle_points(rect) for rect in spec.rectangle]
    points = np.concatenate(parts, axis=0)
    _, first = np.unique(np.round(points, 9), axis=0, return_index=True)
    return points[np.sort(first)]


__all__ = [
    "FLOAT32_MAX",
    "FLOAT32_TINY",
    "MAX_OBSTACLE_POINTS",
    "AreaSpec",
    "NonNegative",
    "Number",
    "ObstaclesSpec",
    "Pair",
    "PoseSpec",
    "Positive",
    "RectangleSpec",
    "RewardSpec",
    "ScenarioSpec",
    "SegmentSpec",
    "StartSpec",
    "VehicleSpec",
    "expand_obstacles",
]

"""Violation zones: where the counted starts break Eq. 19, as connected sets of grid cells.

**Decision (zones).** The counted starts that break Eq. 19 (L <= 0 or Delta_n L >= 0, or either
undefined) form *violation zones*: connected components of grid cells, 4-connectivity (cells that
share an edge). Zone 1 is the worst: the largest Delta_n L (NaN counts as +inf), then the largest.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from jax.typing import ArrayLike
from scipy import ndimage

from lyapunav.rollout import OUTCOMES

#: Connectivity of the violation zones: 4 = cells sharing an edge.
CONNECTIVITY = 4

_FOUR_NEIGHBOURS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], dtype=bool)


@dataclass(frozen=True)
class Zone:
    """A violation zone: a connected set of counted starts with L <= 0 or Delta_n L >= 0."""

    id: int
    cells: int
    area_m2: float
    bbox: tuple[float, float, float, float]  # (x_min, x_max, y_min, y_max) of the cell centres
    centroid: tuple[float, float]
    worst_increment: float  # the largest Delta_n L in the zone
    worst_at: tuple[float, float]
    outcomes: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The zone as analysis.json lists it."""
        return {
            "id": self.id,
            "cells": self.cells,
            "area_m2": self.area_m2,
            "bbox": {key: value for key, value in zip(_BBOX_KEYS, self.bbox, strict=True)},
            "centroid": list(self.centroid),
            "worst_increment": self.worst_increment,
            "worst_at": list(self.worst_at),
            "outcomes": dict(self.outcomes),
        }


_BBOX_KEYS = ("x_min", "x_max", "y_min", "y_max")


def violation_zones(
    violating: ArrayLike,
    increment: ArrayLike,
    x: ArrayLike,
    y: ArrayLike,
    outcome: ArrayLike | None = None,
) -> tuple[np.ndarray, list[Zone]]:
    """The connected components (4-connectivity) of ``violating`` (a (ny, nx) bool grid).

    Returns the label grid (0 outside the zones, zone k labelled k) and the zones, the worst
    first: by largest Delta_n L (NaN counts as +inf), then by size. Areas count each cell as
    step_x * step_y m^2.
    """
    violating, increment = np.asarray(violating, bool), np.asarray(increment)
    x, y = np.asarray(x), np.asarray(y)
    labels, count = ndimage.label(violating, structure=_FOUR_NEIGHBOURS)
    if count == 0:
        return labels.astype(np.int32), []
    index = np.arange(1, count + 1)
    severity = np.where(np.isnan(increment), np.inf, increment)
    worst = np.asarray(ndimage.maximum(severity, labels, index), float).reshape(-1)
    cells = np.bincount(labels.ravel(), minlength=count + 1)[1:]
    order = np.lexsort((-cells, -worst))  # worst first, then the largest
    relabel = np.zeros(count + 1, np.int32)
    relabel[order + 1] = np.arange(1, count + 1)
    labels = relabel[labels]
    area = cell_area(x, y)
    positions = ndimage.maximum_position(severity, labels, index)
    centres = ndimage.center_of_mass(violating, labels, index)
    boxes = ndimage.find_objects(labels)
    kinds = len(OUTCOMES)
    codes = np.zeros_like(labels) if outcome is None else np.asarray(outcome, np.int64)
    by_zone = np.bincount((labels * kinds + codes).ravel(), minlength=(count + 1) * kinds)
    by_zone = by_zone.reshape(count + 1, kinds)
    zones = []
    for zone_id in index:
        rows, columns = boxes[zone_id - 1]
        at_row, at_column = positions[zone_id - 1]
        centre_row, centre_column = centres[zone_id - 1]
        zones.append(
            Zone(
                id=int(zone_id),
                cells=int(cells[order[zone_id - 1]]),
                area_m2=round(float(cells[order[zone_id - 1]] * area), 10),
                bbox=(
                    float(x[columns.start]),
                    float(x[columns.stop - 1]),
                    float(y[rows.start]),
                    float(y[rows.stop - 1]),
                ),
                centroid=(_at(x, centre_column), _at(y, centre_row)),
                worst_increment=float(increment[at_row, at_column]),
                worst_at=(float(x[at_column]), float(y[at_row])),
                outcomes=_named_counts(by_zone[zone_id]) if outcome is not None else {},
            )
        )
    return labels, zones


def _spacing(axis: np.ndarray) -> float:
    return float(axis[1] - axis[0]) if axis.size > 1 else 0.0


def cell_area(x: ArrayLike, y: ArrayLike) -> float:
    """m^2 per grid cell (0.01 for a 0.1 m grid, not 0.010000000000000002)."""
    return round(_spacing(np.asarray(x)) * _spacing(np.asarray(y)), 12)


def _at(axis: np.ndarray, position: float) -> float:
    return float(np.interp(position, np.arange(axis.size), axis))


def _named_counts(counts: np.ndarray) -> dict[str, int]:
    return {name: int(counts[code]) for code, name in enumerate(OUTCOMES)}


def outcome_counts(codes: ArrayLike) -> dict[str, int]:
    """How many of the outcome codes (into :data:`~lyapunav.rollout.OUTCOMES`) are each outcome."""
    counts = np.bincount(np.asarray(codes, np.int64).ravel(), minlength=len(OUTCOMES))
    return _named_counts(counts)


__all__ = ["CONNECTIVITY", "Zone", "cell_area", "outcome_counts", "violation_zones"]

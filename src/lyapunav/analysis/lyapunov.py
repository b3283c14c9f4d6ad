"""The Lyapunov stability analysis over the navigation area (Sec. 2.3, Figure 4, Eq. 19).

From every start s_0 of a grid over the area (x, y in {x_min, x_min + step, ...}, theta = theta0),
the closed loop s(t+1) = f(s(t), pi(s(t))) (Eq. 18) runs for n steps, and

    L = MaxReward - reward(s_0) > 0,    Delta_n L = reward(s_0) - reward(s_n) < 0    (Eq. 19).

With ``value="critic"``, the value is the critic's, value(s) = Q(s, pi(s)), as in Figure 4's
pseudocode: L = MaxReward - V(s_0), Delta_n L = V(s_0) - V(s_n).

**Decisions** (SPEC.md, Lyapunov analysis). A rollout that terminates stays where it ended, so
s_n is its final state. Starts already in collision or outside the area are *infeasible*; starts
with L <= 0 (the target peak, reward(s_0) >= MaxReward) are the *peak*; both are reported apart
and not counted. The verdict is *stable* when every counted start has L > 0 and Delta_n L < 0
(and there is at least one counted start). The counted starts that break Eq. 19 form
*violation zones*: connected components of grid cells, 4-connectivity (cells that share an edge).

**Decision (grid).** The grid starts at the area's lower corner and holds every multiple of the
step that lies in the area (141 x 141 points for 0.1 m on [0, 14]); a step that does not divide
the area leaves the last row short of the upper edge rather than outside the area.

Grids are arrays indexed ``[iy, ix]`` (rows are y, as in an image with the origin below).

Each start also gets ``goal_step``, the first step j at which s_j was within the goal radius while
running (-1: never), from which the comparison takes its mean steps to goal.

**Beyond the grid**, each on request and each its own section of the result and of
analysis.json: the heading sweep (:mod:`lyapunav.analysis.headings`; the grids are then the worst
case over
the headings and the verdict is over all of them), the horizon profile
(:mod:`lyapunav.analysis.horizon`,
from the same rollout), the random-start certificate (:mod:`lyapunav.analysis.certificate`) and the
counterexample search (:mod:`lyapunav.analysis.falsify`).
"""

from __future__ import annotations

import dataclasses
import datetime
import functools
import hashlib
import io
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np
from scipy import ndimage

from lyapunav.analysis.certificate import (
    Certificate,
    RandomStartCheck,
    checked_confidence,
    random_feasible_starts,
)
from lyapunav.analysis.classify import Eq19Starts, classify, lyapunov_function, lyapunov_increment
from lyapunav.analysis.evaluate import (
    balanced_chunk,
    check_workload,
    checked_max_reward,
    checked_number,
    evaluate_starts,
)
from lyapunav.analysis.falsify import Falsification, checked_budget, falsify
from lyapunav.analysis.headings import SWEEP_ARRAYS, HeadingSweep, checked_headings
from lyapunav.analysis.horizon import HorizonProfile
from lyapunav.errors import AnalysisError, LyapunavError, located, option
from lyapunav.files import atomic_path, atomic_write, read_document, read_marker, to_json
from lyapunav.policies import (
    check_actions,
    compiled,
    describe,
    has_critic,
    resolve_scenario,
)
from lyapunav.rollout import OUTCOMES, outcome_codes
from lyapunav.scenario import Scenario
from lyapunav.trajectories import Trajectories, checked_horizon, checked_steps
from lyapunav.version import __version__

#: What the Lyapunov function is built from (Sec. 2.3 text; Figure 4's pseudocode).
VALUES = ("reward", "critic")
#: Connectivity of the violation zones: 4 = cells sharing an edge.
CONNECTIVITY = 4
#: Starts evaluated by one compiled call; larger grids run chunk by chunk.
DEFAULT_CHUNK = 32768
#: Zones listed in analysis.json (all are in the label grid of analysis.npz).
JSON_ZONES = 1000

FORMAT = "lyapunav-analysis"
#: Version 2 added ``goal_step`` and the sections beyond the grid (headings, horizon_profile,
#: certificate, counterexamples); version 1 files still load.
FORMAT_VERSION = 2
SUPPORTED_VERSIONS = (1, 2)
#: Key of analysis.json holding the sha256 of analysis.npz. An optional key of version 2 (older
#: readers ignore it): files written before it load, checked by their statistics alone.
GRIDS_SHA256 = "grids_sha256"
#: Prefix of the counterexample trajectories in analysis.npz.
COUNTEREXAMPLE = "counterexample_"
JSON_NAME = "analysis.json"
GRIDS_NAME = "analysis.npz"

_FOUR_NEIGHBOURS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], dtype=bool)


# -- the grid of starts ----------------------------------------------------------------------


def grid_count(low: float, high: float, step: float) -> float:
    """The points of :func:`grid_axis` (a float: it is compared with the limits before any
    array is made, and may be huge)."""
    return math.floor((high - low) / step + 1e-9) + 1.0


def grid_axis(low: float, high: float, step: float) -> np.ndarray:
    """{low, low + step, ...} up to high (Decision (grid)): 141 points for [0, 14] by 0.1."""
    count = int(grid_count(low, high, step))
    # Rounded to 1e-10 m so that 0.1 * 6 reads 0.6, not 0.6000000000000001.
    return np.minimum(np.round(low + step * np.arange(count), 10), high)


def start_grid(scenario: Scenario, grid_step: float) -> tuple[np.ndarray, np.ndarray]:
    """The x and y axes of the grid of starts over the scenario's area."""
    x_min, x_max, y_min, y_max = scenario.area
    return grid_axis(x_min, x_max, grid_step), grid_axis(y_min, y_max, grid_step)


def grid_starts(x: np.ndarray, y: np.ndarray, theta0: float) -> np.ndarray:
    """The (len(y) * len(x), 3) starts (x, y, theta0) in row-major ``[iy, ix]`` order."""
    grid_x, grid_y = np.meshgrid(x, y)
    theta = np.full(grid_x.size, theta0)
    return np.stack([grid_x.ravel(), grid_y.ravel(), theta], axis=-1).astype(np.float32)


# -- the compiled evaluation -----------------------------------------------------------------


# -- masks, statistics, zones, verdict -------------------------------------------------------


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
    violating: np.ndarray,
    increment: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    outcome: np.ndarray | None = None,
) -> tuple[np.ndarray, list[Zone]]:
    """The connected components (4-connectivity) of ``violating`` (a (ny, nx) bool grid).

    Returns the label grid (0 outside the zones, zone k labelled k) and the zones, the worst
    first: by largest Delta_n L (NaN counts as +inf), then by size. Areas count each cell as
    step_x * step_y m^2.
    """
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
    cell_area = _cell_area(x, y)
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
                area_m2=round(float(cells[order[zone_id - 1]] * cell_area), 10),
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


def _cell_area(x: np.ndarray, y: np.ndarray) -> float:
    """m^2 per grid cell (0.01 for a 0.1 m grid, not 0.010000000000000002)."""
    return round(_spacing(x) * _spacing(y), 12)


def _at(axis: np.ndarray, position: float) -> float:
    return float(np.interp(position, np.arange(axis.size), axis))


def _named_counts(counts: np.ndarray) -> dict[str, int]:
    return {name: int(counts[code]) for code, name in enumerate(OUTCOMES)}


def _outcome_counts(codes: np.ndarray) -> dict[str, int]:
    return _named_counts(np.bincount(np.asarray(codes, np.int64).ravel(), minlength=len(OUTCOMES)))


def _extreme(values: np.ndarray, mask: np.ndarray, x, y, largest: bool) -> dict[str, Any]:
    candidates = np.where(mask & ~np.isnan(values), values, -np.inf if largest else np.inf)
    if not mask.any() or not np.isfinite(candidates).any():
        return {"value": None, "at": None}
    flat = int(np.argmax(candidates) if largest else np.argmin(candidates))
    row, column = np.unravel_index(flat, values.shape)
    return {"value": float(values[row, column]), "at": [float(x[column]), float(y[row])]}


# -- the result ------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LyapunovAnalysis(Eq19Starts):
    """The result of :func:`analyze`: the grids of Eq. 19, masks, statistics, zones, verdict.

    Grids are (ny, nx) arrays indexed ``[iy, ix]`` at positions ``x[ix]``, ``y[iy]``.
    ``outcome`` holds codes into :data:`~lyapunav.rollout.OUTCOMES`. L, Delta_n L, the masks
    and the verdict come from :class:`~lyapunav.analysis.classify.Eq19Starts`.
    """

    scenario: Scenario
    parameters: dict[str, Any]
    policy: dict[str, Any]
    x: np.ndarray
    y: np.ndarray
    value_start: np.ndarray  # reward(s_0), or V(s_0)
    value_end: np.ndarray  # reward(s_n), or V(s_n)
    final_state: np.ndarray  # (ny, nx, 3)
    end_step: np.ndarray
    outcome: np.ndarray
    termination: np.ndarray  # how each rollout ended: NONE (running), EXIT or COLLISION
    infeasible: np.ndarray
    elapsed_s: float = 0.0
    goal_step: np.ndarray | None = None  # first step within the goal radius, -1: never
    # Beyond the grid (each None when not asked for): the heading sweep (the grids above are then
    # the worst case over the headings), the horizon profile, the random-start certificate and
    # the counterexample search.
    headings: HeadingSweep | None = None
    profile: HorizonProfile | None = None
    certificate: RandomStartCheck | None = None
    counterexamples: Falsification | None = None

    # -- Eq. 19 and the masks ------------------------------------------------------------
    @property
    def max_reward(self) -> float:
        return float(self.parameters["max_reward"])

    @property
    def outcome_names(self) -> np.ndarray:
        """The navigation outcome of every start as strings (goal, exit, collision, none)."""
        return np.asarray(OUTCOMES)[self.outcome]

    @functools.cached_property
    def _zones(self) -> tuple[np.ndarray, list[Zone]]:
        increment = self.lyapunov_increment
        return violation_zones(self.violating, increment, self.x, self.y, self.outcome)

    @property
    def zone_labels(self) -> np.ndarray:
        """(ny, nx) int32: 0 outside the violation zones, k in zone k (zone 1 is the worst)."""
        return self._zones[0]

    @property
    def zones(self) -> list[Zone]:
        return self._zones[1]

    @property
    def start_heading(self) -> np.ndarray:
        """(ny, nx): the start heading of each grid start (the worst heading with a sweep)."""
        if self.headings is not None:
            return self.headings.worst_theta
        return np.full(self.infeasible.shape, float(self.parameters["theta0"]))

    @property
    def grid_headings(self) -> np.ndarray:
        """The start headings the grid was analyzed at: theta0, or the sweep's."""
        if self.headings is not None:
            return self.headings.theta
        return np.asarray([float(self.parameters["theta0"])])

    def at_heading(self, index: int) -> LyapunovAnalysis:
        """The analysis of one heading of the sweep, as if it had been run alone."""
        if self.headings is None:
            raise AnalysisError("this analysis has no heading sweep")
        sweep = self.headings
        parameters = {**self.parameters, "theta0": float(sweep.theta[index]), "headings": None}
        return LyapunovAnalysis(
            scenario=self.scenario,
            parameters=parameters,
            policy=self.policy,
            x=self.x,
            y=self.y,
            **{name: getattr(sweep, name)[index] for name in SWEEP_ARRAYS},
            infeasible=self.infeasible,
        )

    def mean_steps_to_goal(self) -> float | None:
        """Mean first step within the goal radius over the feasible starts whose outcome is
        goal (every heading of a sweep); None without such starts or without ``goal_step``."""
        if self.headings is not None:
            feasible = np.broadcast_to(~self.infeasible, self.headings.outcome.shape)
            outcome, goal_step = self.headings.outcome, self.headings.goal_step
        elif self.goal_step is not None:
            feasible, outcome, goal_step = ~self.infeasible, self.outcome, self.goal_step
        else:
            return None
        reached = feasible & (outcome == OUTCOMES.index("goal"))
        return float(np.mean(goal_step[reached])) if reached.any() else None

    @functools.cached_property
    def statistics(self) -> dict[str, Any]:
        """Counts, extremes over the counted starts (the paper's max L, min Delta L), outcomes."""
        counted, x, y = self.counted, self.x, self.y
        counted_count = int(counted.sum())
        violating = int(self.violating.sum())
        feasible = int((~self.infeasible).sum())
        return {
            "starts": int(self.infeasible.size),
            "infeasible": int(self.infeasible.sum()),
            "peak": int(self.peak.sum()),
            "counted": counted_count,
            "violating": violating,
            "violating_fraction": violating / counted_count if counted_count else None,
            "violating_area_m2": round(violating * _cell_area(x, y), 10),
            "zones": len(self.zones),
            "lyapunov": {
                "max": _extreme(self.lyapunov, counted, x, y, largest=True),
                "min": _extreme(self.lyapunov, counted, x, y, largest=False),
            },
            "lyapunov_increment": {
                "max": _extreme(self.lyapunov_increment, counted, x, y, largest=True),
                "min": _extreme(self.lyapunov_increment, counted, x, y, largest=False),
            },
            "outcomes": _outcome_counts(self.outcome[counted]),
            "outcomes_all_feasible": _outcome_counts(self.outcome[~self.infeasible]),
            "violating_share_of_feasible": violating / feasible if feasible else None,
            "mean_steps_to_goal": self.mean_steps_to_goal(),
        }

    # -- saving and loading --------------------------------------------------------------
    def grids(self) -> dict[str, np.ndarray]:
        """The arrays saved in analysis.npz (the sections' after the grids)."""
        grids = self._main_grids()
        if self.goal_step is not None:
            grids["goal_step"] = self.goal_step
        for section in (self.headings, self.profile, self.certificate):
            if section is not None:
                grids.update(section.arrays())
        if self.counterexamples is not None and self.counterexamples.trajectories is not None:
            grids.update(self.counterexamples.trajectories.to_arrays(COUNTEREXAMPLE))
        return grids

    def _main_grids(self) -> dict[str, np.ndarray]:
        return {
            "x": self.x,
            "y": self.y,
            "lyapunov": self.lyapunov,
            "lyapunov_increment": self.lyapunov_increment,
            "value_start": self.value_start,
            "value_end": self.value_end,
            "final_state": self.final_state,
            "end_step": self.end_step,
            "outcome": self.outcome,
            "termination": self.termination,
            "infeasible": self.infeasible,
            "peak": self.peak,
            "counted": self.counted,
            "violating": self.violating,
            "zone_labels": self.zone_labels,
        }

    def summary(self) -> dict[str, Any]:
        """The content of analysis.json (without the grids)."""

        zones = self.zones
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "equation": "L = MaxReward - value(s0) > 0, Delta_n L = value(s0) - value(s_n) < 0",
            "parameters": self.parameters,
            "grid": {"nx": int(self.x.size), "ny": int(self.y.size), "indexing": "[iy, ix]"},
            "verdict": self.verdict,
            "stable": self.stable,
            "statistics": self.statistics,
            "zones": [zone.to_dict() for zone in zones[:JSON_ZONES]],
            "zones_listed": min(len(zones), JSON_ZONES),
            "headings": None if self.headings is None else self.headings.summary(self.x, self.y),
            "horizon_profile": None if self.profile is None else self.profile.summary(),
            "certificate": None if self.certificate is None else self.certificate.summary(),
            "counterexamples": None
            if self.counterexamples is None
            else self.counterexamples.to_dict(),
            "outcome_codes": list(OUTCOMES),
            "policy": self.policy,
            "scenario": self.scenario.to_dict(),
            "elapsed_s": self.elapsed_s,
            "lyapunav_version": __version__,
            "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        }

    def save(self, folder: str | Path) -> Path:
        """Write ``folder/analysis.npz`` (the grids) then ``folder/analysis.json``, atomically;
        analysis.json records the sha256 of analysis.npz, so that a pair of files that do not
        belong together is refused on loading."""
        folder = Path(folder)
        with atomic_path(folder / GRIDS_NAME) as temporary:
            with open(temporary, "wb") as handle:
                np.savez_compressed(handle, **self.grids())
            digest = hashlib.sha256(temporary.read_bytes()).hexdigest()
        atomic_write(folder / JSON_NAME, to_json({**self.summary(), GRIDS_SHA256: digest}))
        return folder

    @classmethod
    def load(cls, folder: str | Path) -> LyapunovAnalysis:
        """Read a saved analysis (never unpickles); any problem raises AnalysisError."""
        return load_analysis(folder)


# -- loading ---------------------------------------------------------------------------------


def is_analysis_folder(folder: str | Path) -> bool:
    """Whether ``folder`` holds a saved analysis (an analysis.json of this format), the result
    that ``lyapunav analyze`` may replace whole."""
    return read_marker(folder, JSON_NAME, FORMAT) is not None


_GRID_DTYPES = {
    "lyapunov": "f",
    "lyapunov_increment": "f",
    "value_start": "f",
    "value_end": "f",
    "final_state": "f",
    "end_step": "i",
    "outcome": "i",
    "termination": "i",
    "infeasible": "b",
}


def load_analysis(folder: str | Path) -> LyapunovAnalysis:
    """Read ``analysis.json`` and ``analysis.npz`` from a folder (or either file's path).

    The grids are read with ``allow_pickle=False``; shapes, types and the consistency of the two
    files (the sha256 of analysis.npz recorded in analysis.json, the verdict and counts
    recomputed from the grids) are checked. Files of format version 1 (before the sections beyond
    the grid and ``goal_step``) and files without the sha256 load too.
    """
    folder = Path(folder)
    if folder.name in (JSON_NAME, GRIDS_NAME):
        folder = folder.parent
    json_path, grids_path = folder / JSON_NAME, folder / GRIDS_NAME
    document = _read_document(json_path)
    arrays = _read_grids(grids_path, _grids_digest(document, json_path))
    try:
        scenario = Scenario.from_dict(document["scenario"], source=f"{json_path}: scenario")
    except (LyapunavError, TypeError) as exc:
        raise AnalysisError(located(json_path, "scenario", f"invalid ({exc})")) from None
    parameters = _require(document, json_path, "parameters", dict)
    _require(parameters, json_path, "max_reward", float | int, "parameters.")
    shape = (arrays["y"].size, arrays["x"].size)
    goal_step = arrays.get("goal_step")
    if goal_step is not None:
        _check_array(grids_path, "goal_step", goal_step, shape, "i")
    result = LyapunovAnalysis(
        scenario=scenario,
        parameters=parameters,
        policy=document.get("policy", {}),
        x=arrays["x"],
        y=arrays["y"],
        value_start=arrays["value_start"],
        value_end=arrays["value_end"],
        final_state=arrays["final_state"],
        end_step=arrays["end_step"],
        outcome=arrays["outcome"].astype(np.int8),
        termination=arrays["termination"].astype(np.int8),
        infeasible=arrays["infeasible"],
        elapsed_s=float(document.get("elapsed_s") or 0.0),
        goal_step=goal_step,
    )
    _check_consistent(result, document, json_path)
    sections = _load_sections(result, document, arrays, json_path, grids_path)
    return dataclasses.replace(result, **sections) if sections else result


def _check_array(path: Path, name: str, array, shape: tuple, kind: str) -> None:
    if array is None:
        raise AnalysisError(located(path, name, "missing"))
    if array.shape != shape:
        raise AnalysisError(located(path, name, f"has shape {array.shape}, expected {shape}"))
    if array.dtype.kind != kind and not (kind == "i" and array.dtype.kind == "u"):
        problem = f"has dtype {array.dtype}, expected kind '{kind}'"
        raise AnalysisError(located(path, name, problem))


def _load_sections(result, document, arrays, json_path, grids_path) -> dict[str, Any]:
    """The sections beyond the grid that the files hold, each checked against the grids."""
    shape = result.infeasible.shape
    sections: dict[str, Any] = {}
    sweep = None
    if "heading_theta" in arrays:
        theta = arrays["heading_theta"]
        if theta.ndim != 1 or theta.dtype.kind != "f" or theta.size == 0:
            raise AnalysisError(located(grids_path, "heading_theta", "must be a 1-D float array"))
        swept = (theta.size, *shape)
        values = {}
        for name in SWEEP_ARRAYS:
            kind = _GRID_DTYPES.get(name, "i")
            expected = (*swept, 3) if name == "final_state" else swept
            _check_array(
                grids_path, f"heading_{name}", arrays.get(f"heading_{name}"), expected, kind
            )
            values[name] = arrays[f"heading_{name}"]
        sweep = HeadingSweep(
            theta=theta, infeasible=result.infeasible, max_reward=result.max_reward, **values
        )
        if not np.array_equal(sweep.composite()["value_end"], result.value_end, equal_nan=True):
            problem = "the grids are not the worst case of the heading sweep"
            raise AnalysisError(located(grids_path, "heading_value_end", problem))
        if not isinstance(document.get("headings"), dict):
            raise AnalysisError(located(json_path, "headings", "missing for the heading sweep"))
        sections["headings"] = sweep
    if "profile_holding" in arrays:
        horizon = int(result.parameters.get("horizon", 0))
        holding = arrays["profile_holding"]
        _check_array(grids_path, "profile_holding", holding, (horizon,), "i")
        tracked = result.counted if sweep is None else sweep.counted
        last_break = arrays.get("profile_last_break")
        _check_array(grids_path, "profile_last_break", last_break, tracked.shape, "i")
        profile = HorizonProfile(horizon, holding.astype(np.int64), last_break, tracked)
        expected = int(tracked.sum()) - int(
            (result.violating if sweep is None else sweep.violating).sum()
        )
        if int(holding[-1]) != expected:
            problem = f"ends at {int(holding[-1])}, not the {expected} starts that satisfy Eq. 19"
            raise AnalysisError(located(grids_path, "profile_holding", problem))
        sections["profile"] = profile
    if isinstance(document.get("certificate"), dict):
        sections["certificate"] = _load_certificate(document["certificate"], arrays, json_path)
    if isinstance(document.get("counterexamples"), dict):
        sections["counterexamples"] = _load_counterexamples(
            result.scenario, document["counterexamples"], arrays, json_path, grids_path
        )
    return sections


def _load_certificate(data: dict, arrays, json_path: Path) -> RandomStartCheck:
    try:
        certificate = Certificate.from_dict(data)
    except (KeyError, TypeError, ValueError) as exc:
        raise AnalysisError(located(json_path, "certificate", f"invalid ({exc})")) from None
    count = certificate.trials
    names = ("starts", "increment", "peak", "violating")
    loaded = {name: arrays.get(f"certificate_{name}") for name in names}
    if any(array is None for array in loaded.values()):
        empty = np.zeros(0)
        loaded = {"starts": np.zeros((0, 3)), "increment": empty}
        loaded |= {"peak": empty.astype(bool), "violating": empty.astype(bool)}
    elif loaded["starts"].shape != (count, 3) or int(loaded["violating"].sum()) != (
        certificate.violations
    ):
        problem = f"does not match the {count} random starts of {GRIDS_NAME}"
        raise AnalysisError(located(json_path, "certificate", problem))
    return RandomStartCheck(
        certificate,
        loaded["starts"],
        loaded["increment"],
        loaded["peak"],
        loaded["violating"],
        data.get("grid_violating_share"),
    )


def _load_counterexamples(scenario, data: dict, arrays, json_path: Path, grids_path: Path):
    try:
        trajectories = None
        if f"{COUNTEREXAMPLE}states" in arrays:
            trajectories = Trajectories.from_arrays(scenario, arrays, COUNTEREXAMPLE)
    except ValueError as exc:
        raise AnalysisError(located(grids_path, "counterexample", str(exc))) from None
    try:
        return Falsification.from_dict(data, trajectories)
    except (KeyError, TypeError, ValueError) as exc:
        raise AnalysisError(located(json_path, "counterexamples", f"invalid ({exc})")) from None


def _read_document(json_path: Path) -> dict[str, Any]:
    document = read_document(
        json_path, FORMAT, SUPPORTED_VERSIONS, AnalysisError, "missing: not an analysis folder"
    )
    for key in ("scenario", "parameters", "statistics", "stable"):
        if key not in document:
            raise AnalysisError(located(json_path, key, "missing"))
    return document


def _require(mapping: dict, source: Path, key: str, kind, prefix: str = "") -> Any:
    if key not in mapping:
        raise AnalysisError(located(source, prefix + key, "missing"))
    if not isinstance(mapping[key], kind):
        raise AnalysisError(located(source, prefix + key, f"has the wrong type ({mapping[key]!r})"))
    return mapping[key]


def _grids_digest(document: dict[str, Any], json_path: Path) -> str | None:
    digest = document.get(GRIDS_SHA256)
    if digest is not None and not (isinstance(digest, str) and len(digest) == 64):
        raise AnalysisError(located(json_path, GRIDS_SHA256, "must be a sha256 hex digest"))
    return digest


def _read_grids(grids_path: Path, digest: str | None) -> dict[str, np.ndarray]:
    """The arrays of analysis.npz, whose sha256 must be ``digest`` (when it is known)."""
    try:
        data = grids_path.read_bytes()
    except FileNotFoundError:
        problem = "missing (the grids of the analysis)"
        raise AnalysisError(located(grids_path, None, problem)) from None
    except OSError as exc:
        raise AnalysisError(located(grids_path, None, f"cannot be read ({exc})")) from None
    if digest is not None and hashlib.sha256(data).hexdigest() != digest.lower():
        problem = f"does not match the sha256 in {JSON_NAME}: the two files do not belong together"
        raise AnalysisError(located(grids_path, None, problem))
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
    except Exception as exc:  # zipfile / pickle refusal / damaged data
        raise AnalysisError(located(grids_path, None, f"not a valid .npz file ({exc})")) from None
    for name in ("x", "y"):
        if name not in arrays:
            raise AnalysisError(located(grids_path, name, "missing"))
        if arrays[name].ndim != 1 or arrays[name].dtype.kind != "f" or arrays[name].size == 0:
            raise AnalysisError(located(grids_path, name, "must be a 1-D float array"))
    shape = (arrays["y"].size, arrays["x"].size)
    for name, kind in _GRID_DTYPES.items():
        expected = (*shape, 3) if name == "final_state" else shape
        _check_array(grids_path, name, arrays.get(name), expected, kind)
    if arrays["outcome"].min(initial=0) < 0 or arrays["outcome"].max(initial=0) >= len(OUTCOMES):
        raise AnalysisError(located(grids_path, "outcome", "holds codes outside 0..3"))
    return arrays


def _check_consistent(result: LyapunovAnalysis, document: dict, json_path: Path) -> None:
    statistics = document["statistics"]
    for key in ("starts", "counted", "violating", "peak", "infeasible"):
        if statistics.get(key) != result.statistics[key]:
            problem = (
                f"{statistics.get(key)!r} does not match the grids of {GRIDS_NAME} "
                f"({result.statistics[key]}): the two files do not belong together"
            )
            raise AnalysisError(located(json_path, f"statistics.{key}", problem))
    if document["stable"] != result.stable:
        raise AnalysisError(located(json_path, "stable", f"does not match {GRIDS_NAME}"))


# -- the analysis ----------------------------------------------------------------------------


def checked_grid_step(grid_step: Any, scenario: Scenario | None, name: str = "grid step") -> float:
    """A grid step in m: a positive number, at most the scenario's area (when given); ``name``
    is the option the message names."""
    step = checked_number(grid_step, name)
    if step <= 0:
        raise AnalysisError(f"{name} must be > 0 m, got {step:g}")
    if scenario is None:
        return step
    x_min, x_max, y_min, y_max = scenario.area
    if step > min(x_max - x_min, y_max - y_min):
        raise AnalysisError(
            f"{name} {step:g} m is larger than the area ({x_max - x_min:g} m x "
            f"{y_max - y_min:g} m of scenario '{scenario.name}')"
        )
    return step


def _checked_count(count: Any, name: str) -> int:
    if isinstance(count, bool) or not isinstance(count, int | np.integer) or count <= 0:
        raise AnalysisError(f"{name} must be a positive whole number, got {count!r}")
    return int(count)


def grid_size(scenario: Scenario, grid_step: float, headings: int = 1) -> str:
    """``"nx x ny starts"`` (and the headings) of a grid, for the messages of the limits."""
    x_min, x_max, y_min, y_max = scenario.area
    nx, ny = grid_count(x_min, x_max, grid_step), grid_count(y_min, y_max, grid_step)
    text = f"{nx:.7g} x {ny:.7g} starts" + (f" x {headings} headings" if headings > 1 else "")
    return text + f" ({nx * ny * headings:.3g})"


def analyze(
    policy: Any,
    scenario: Scenario | str | Path | None = None,
    grid_step: float = 0.1,
    horizon: int = 200,
    theta0: float = 0.0,
    value: str = "reward",
    max_reward: float | None = None,
    *,
    headings: int | Sequence[float] | None = None,
    horizon_profile: bool = False,
    random_starts: int | None = None,
    confidence: float = 0.99,
    random_headings: bool = False,
    counterexamples: int | None = None,
    seed: int = 0,
    chunk_size: int = DEFAULT_CHUNK,
    progress: bool | None = None,
) -> LyapunovAnalysis:
    """The Lyapunov analysis of Sec. 2.3 over the navigation area (Figure 4, Eq. 19).

    ``policy``: an agent (:func:`lyapunav.load_agent`), a compiled policy or any object with
    ``act``; ``scenario``: the map (default: the policy's own, else the paper's); ``grid_step``:
    the spacing of the starts in m; ``horizon``: n, the steps of the closed loop; ``theta0``:
    the start heading; ``value``: ``"reward"`` (Sec. 2.3) or ``"critic"`` (Figure 4's
    Q(s, pi(s))); ``max_reward``: MaxReward (default the scenario's, 100). ``chunk_size``
    starts run per compiled call; ``progress`` shows a progress bar (default: when the grid
    takes more than one chunk). Bad arguments raise :class:`~lyapunav.errors.AnalysisError`.

    Beyond the grid (each adds its section to the result and to analysis.json):

    - ``headings``: a count K or a list of start headings (rad): the grid at every heading in one
      compiled run, the grids of the result the worst case over them
      (:mod:`lyapunav.analysis.headings`);
    - ``horizon_profile``: Eq. 19 at every n <= horizon from the same rollout
      (:mod:`lyapunav.analysis.horizon`);
    - ``random_starts``: N starts uniform over the feasible area (and over headings with
      ``random_headings``) and the Clopper-Pearson bound at ``confidence`` on the violating
      share (:mod:`lyapunav.analysis.certificate`);
    - ``counterexamples``: a budget of rollouts for the counterexample search seeded from the
      grid (:func:`lyapunav.analysis.falsify.falsify`), over headings when the grid or the random
      starts cover headings, else at theta0.

    ``seed`` seeds the random starts and the search.
    """
    began = time.perf_counter()
    scenario = resolve_scenario(policy, scenario)
    step = checked_grid_step(grid_step, scenario, option("grid_step"))
    horizon = checked_horizon(horizon, option("horizon"))
    theta0 = checked_number(theta0, option("theta0"))
    if value not in VALUES:
        raise AnalysisError(f"{option('value')} must be one of {', '.join(VALUES)}, got {value!r}")
    if max_reward is None:
        peak = scenario.max_reward
    else:
        peak = checked_max_reward(max_reward, option("max_reward"))
    chunk = checked_steps(chunk_size, option("chunk_size"))
    thetas = checked_headings(headings, theta0)
    if random_starts is not None:
        random_starts = _checked_count(random_starts, "random starts")
    confidence = checked_confidence(confidence)
    if counterexamples is not None:
        counterexamples = checked_budget(counterexamples)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise AnalysisError(f"{option('seed')} must be a whole number, got {seed!r}")
    swept = [theta0] if thetas is None else list(thetas)
    check_grid_workload(scenario, step, len(swept), horizon, random_starts)
    runner = compiled(policy)
    check_actions(runner, scenario)
    if value == "critic":
        _check_critic(runner, scenario)
    x, y = start_grid(scenario, step)
    starts = np.concatenate([grid_starts(x, y, heading) for heading in swept])
    out = evaluate_starts(
        runner,
        scenario,
        starts,
        horizon,
        value == "critic",
        balanced_chunk(starts.shape[0], chunk),
        progress,
        profile=horizon_profile,
        max_reward=peak,
    )
    shape = (len(swept), y.size, x.size)
    per_start = {
        "value_start": out["value_start"].reshape(shape),
        "value_end": out["value_end"].reshape(shape),
        "final_state": out["final_state"].reshape(*shape, 3),
        "end_step": out["end_step"].reshape(shape),
        "outcome": outcome_codes(out["termination"], out["reached_goal"]).reshape(shape),
        "termination": out["termination"].reshape(shape),
        "goal_step": out["goal_step"].reshape(shape),
    }
    infeasible = out["infeasible"].reshape(shape)[0]
    sweep = None
    if thetas is None:
        grids = {name: array[0] for name, array in per_start.items()}
    else:
        sweep = HeadingSweep(theta=thetas, infeasible=infeasible, max_reward=peak, **per_start)
        grids = sweep.composite()
    parameters = {
        "grid_step": step,
        "horizon": horizon,
        "theta0": theta0,
        "value": value,
        "max_reward": peak,
        "connectivity": CONNECTIVITY,
        "headings": None if thetas is None else [float(theta) for theta in thetas],
    }
    result = LyapunovAnalysis(
        scenario=scenario,
        parameters=parameters,
        policy=describe(policy),
        x=x,
        y=y,
        infeasible=infeasible,
        headings=sweep,
        **grids,
    )
    sections: dict[str, Any] = {}
    if horizon_profile:
        last_break = out["last_break"].reshape(shape)
        sections["profile"] = HorizonProfile(
            horizon,
            out["holding"],
            last_break[0] if sweep is None else last_break,
            result.counted if sweep is None else sweep.counted,
        )
    if random_starts is not None:
        sections["certificate"] = _random_start_check(
            runner, scenario, result, random_starts, confidence, random_headings, int(seed), chunk
        )
    if counterexamples is not None:
        over_headings = thetas is not None or (random_starts is not None and random_headings)
        sections["counterexamples"] = falsify(
            policy,
            scenario,
            horizon=horizon,
            budget=counterexamples,
            theta=None if over_headings else theta0,
            analysis=result,
            max_reward=peak,
            seed=seed,
            value=value,
        )
    return dataclasses.replace(result, **sections, elapsed_s=time.perf_counter() - began)


def check_grid_workload(
    scenario: Scenario,
    step: float,
    headings: int,
    horizon: int,
    random_starts: int | None = None,
    name: str = "grid step",
) -> None:
    """The grid (and the random starts) within the limits of :func:`check_workload`; ``name``
    is the option of the step, for the message."""
    x_min, x_max, y_min, y_max = scenario.area
    starts = grid_count(x_min, x_max, step) * grid_count(y_min, y_max, step) * headings
    what = f"{name} {step:g} m gives {grid_size(scenario, step, headings)},"
    check_workload(starts, horizon, scenario, what, "choose a larger step or a shorter horizon")
    if random_starts is not None:
        what = f"{random_starts:,} random starts,"
        check_workload(random_starts, horizon, scenario, what, "choose fewer")


def _random_start_check(
    runner, scenario, result, count, confidence, over_headings, seed, chunk
) -> RandomStartCheck:
    """Eq. 19 at n from ``count`` starts uniform over the feasible area (and headings), and the
    Clopper-Pearson bound on the violating share (:mod:`lyapunav.analysis.certificate`)."""
    parameters = result.parameters
    theta0 = None if over_headings else float(parameters["theta0"])
    starts = random_feasible_starts(scenario, count, np.random.default_rng(seed), theta0)
    out = evaluate_starts(
        runner,
        scenario,
        starts,
        parameters["horizon"],
        parameters["value"] == "critic",
        balanced_chunk(count, chunk),
        progress=False,
    )
    lyapunov = lyapunov_function(result.max_reward, out["value_start"])
    increment = lyapunov_increment(out["value_start"], out["value_end"])
    peak, _, violating = classify(out["infeasible"], lyapunov, increment)
    certificate = Certificate.from_counts(
        int(violating.sum()),
        count,
        confidence,
        int(parameters["horizon"]),
        over_headings=over_headings,
        peak=int(peak.sum()),
        seed=seed,
        theta=theta0,
    )
    return RandomStartCheck(
        certificate, starts, increment, peak, violating, _grid_violating_share(result)
    )


def _grid_violating_share(result: LyapunovAnalysis) -> float | None:
    """The violating share of the feasible grid starts, every (position, heading) of a sweep:
    the grid's counterpart of the certificate's observed share."""
    sweep = result.headings
    feasible = int((~result.infeasible).sum()) * (1 if sweep is None else sweep.count)
    violating = int((result.violating if sweep is None else sweep.violating).sum())
    return violating / feasible if feasible else None


def _check_critic(runner: Any, scenario: Scenario) -> None:
    if not has_critic(runner):
        raise AnalysisError(
            f"value 'critic' needs a critic, and {describe(runner)['type']} has none "
            "(critic_apply + critic_params, or q)"
        )
    observation = jnp.asarray([[*scenario.target[:2], 0.0, 0.0]] * 2, jnp.float32)
    try:
        values = np.asarray(
            runner.critic_apply(runner.critic_params, observation, jnp.zeros(2, jnp.float32))
        )
    except Exception as exc:
        raise AnalysisError(f"the critic fails on observations of shape (2, 4): {exc}") from None
    if values.shape != (2,):
        raise AnalysisError(f"the critic returned shape {values.shape} for 2 observations")


__all__ = [
    "CONNECTIVITY",
    "VALUES",
    "LyapunovAnalysis",
    "Zone",
    "analyze",
    "check_grid_workload",
    "check_workload",
    "checked_grid_step",
    "checked_max_reward",
    "grid_axis",
    "grid_starts",
    "load_analysis",
    "start_grid",
    "violation_zones",
]

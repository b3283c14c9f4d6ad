"""Saved analyses: the folder of ``analysis.json`` and ``analysis.npz``, written and read here.

``analysis.json`` holds the parameters, the verdict, the statistics, the listed zones and the
sections beyond the grid; ``analysis.npz`` the grids (``[iy, ix]``) and the sections' arrays.
Both are written atomically, the grids first; analysis.json records the sha256 of analysis.npz,
so that a pair of files that do not belong together is refused on loading. Loading never
unpickles (``allow_pickle=False``) and checks shapes, types and the consistency of the files;
any problem raises :class:`~lyapunav.errors.AnalysisError`, one line naming the file and the key.
Files of format versions 1-2 load with the conventions and outcome rule they used named (the
strict ones, the old rule: :mod:`lyapunav.analysis.conventions`), ``reached`` their goal outcomes.
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import io
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np

from lyapunav.analysis import conventions as rules
from lyapunav.analysis.certificate import Certificate, RandomStartCheck
from lyapunav.analysis.headings import SWEEP_ARRAYS, HeadingSweep
from lyapunav.analysis.horizon import HorizonProfile
from lyapunav.analysis.search import Falsification
from lyapunav.analysis.zones import Zone
from lyapunav.errors import AnalysisError, LyapunavError, located
from lyapunav.files import atomic_path, atomic_write, read_document, read_marker, to_json
from lyapunav.rollout import GOAL, OUTCOMES
from lyapunav.scenario import Scenario
from lyapunav.trajectories import Trajectories
from lyapunav.version import __version__

FORMAT = "lyapunav-analysis"
#: Version 2 added ``goal_step`` and the sections beyond the grid (headings, horizon_profile,
#: certificate, counterexamples); version 3 the conventions, the outcome rule and ``reached``.
#: Files of versions 1 and 2 still load (module docstring).
FORMAT_VERSION = 3
SUPPORTED_VERSIONS = (1, 2, 3)
#: Key of analysis.json holding the sha256 of analysis.npz. An optional key of version 2 (older
#: readers ignore it): files written before it load, checked by their statistics alone.
GRIDS_SHA256 = "grids_sha256"
#: Prefix of the counterexample trajectories in analysis.npz.
COUNTEREXAMPLE = "counterexample_"
JSON_NAME = "analysis.json"
GRIDS_NAME = "analysis.npz"
#: Zones listed in analysis.json (all are in the label grid of analysis.npz).
JSON_ZONES = 1000
#: The grids of analysis.npz (besides the masks and labels written for readers), by the kind
#: of their dtype.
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
#: The per-heading arrays of a heading sweep (``heading_<name>``), by the kind of their dtype.
_SWEEP_DTYPES = {**_GRID_DTYPES, "goal_step": "i", "reached": "b"}


class Saved(Protocol):
    """What the files hold of an analysis (:class:`~lyapunav.analysis.result.LyapunovAnalysis`):
    its grids and sections, and what is derived from them (masks, statistics, zones, verdict)."""

    scenario: Scenario
    parameters: dict[str, Any]
    policy: dict[str, Any]
    x: np.ndarray
    y: np.ndarray
    value_start: np.ndarray
    value_end: np.ndarray
    final_state: np.ndarray
    end_step: np.ndarray
    outcome: np.ndarray
    termination: np.ndarray
    infeasible: np.ndarray
    elapsed_s: float
    goal_step: np.ndarray | None
    reached: np.ndarray | None
    headings: HeadingSweep | None
    profile: HorizonProfile | None
    certificate: RandomStartCheck | None
    counterexamples: Falsification | None

    @property
    def lyapunov(self) -> np.ndarray: ...

    @property
    def lyapunov_increment(self) -> np.ndarray: ...

    @property
    def peak(self) -> np.ndarray: ...

    @property
    def counted(self) -> np.ndarray: ...

    @property
    def violating(self) -> np.ndarray: ...

    @property
    def zone_labels(self) -> np.ndarray: ...

    @property
    def zones(self) -> list[Zone]: ...

    @property
    def max_reward(self) -> float: ...

    @property
    def conventions(self) -> str: ...

    @property
    def outcome_rule(self) -> str: ...

    @property
    def reached_goal(self) -> np.ndarray | None: ...

    @property
    def statistics(self) -> dict[str, Any]: ...

    @property
    def verdict(self) -> str: ...

    @property
    def stable(self) -> bool: ...


Analysis = TypeVar("Analysis", bound=Saved)


# -- writing ---------------------------------------------------------------------------------


def analysis_arrays(result: Saved) -> dict[str, np.ndarray]:
    """The arrays of analysis.npz: the grids, then the sections'."""
    arrays = {name: getattr(result, name) for name in _WRITTEN_GRIDS}
    if result.goal_step is not None:
        arrays["goal_step"] = result.goal_step
    if result.reached_goal is not None:
        arrays["reached"] = result.reached_goal
    for section in (result.headings, result.profile, result.certificate):
        if section is not None:
            arrays.update(section.arrays())
    search = result.counterexamples
    if search is not None and search.trajectories is not None:
        arrays.update(search.trajectories.to_arrays(COUNTEREXAMPLE))
    return arrays


#: The grids of analysis.npz, in the order written.
_WRITTEN_GRIDS = ("x", "y", "lyapunov", "lyapunov_increment", "value_start", "value_end")
_WRITTEN_GRIDS += ("final_state", "end_step", "outcome", "termination", "infeasible", "peak")
_WRITTEN_GRIDS += ("counted", "violating", "zone_labels")


def analysis_document(result: Saved) -> dict[str, Any]:
    """The content of analysis.json (without the grids and their sha256)."""
    zones = result.zones
    headings, profile, certificate = result.headings, result.profile, result.certificate
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "equation": "L = MaxReward - value(s0) > 0, Delta_n L = value(s0) - value(s_n) < 0",
        "parameters": result.parameters,
        "conventions": {
            "name": result.conventions,
            "meaning": rules.CONVENTION_MEANINGS[result.conventions],
        },
        "outcome_rule": {
            "name": result.outcome_rule,
            "meaning": rules.OUTCOME_RULES[result.outcome_rule],
        },
        "grid": {"nx": int(result.x.size), "ny": int(result.y.size), "indexing": "[iy, ix]"},
        "verdict": result.verdict,
        "stable": result.stable,
        "statistics": result.statistics,
        "zones": [zone.to_dict() for zone in zones[:JSON_ZONES]],
        "zones_listed": min(len(zones), JSON_ZONES),
        "headings": None if headings is None else headings.summary(result.x, result.y),
        "horizon_profile": None if profile is None else profile.summary(),
        "certificate": None if certificate is None else certificate.summary(),
        "counterexamples": None
        if result.counterexamples is None
        else result.counterexamples.to_dict(),
        "outcome_codes": list(OUTCOMES),
        "policy": result.policy,
        "scenario": result.scenario.to_dict(),
        "elapsed_s": result.elapsed_s,
        "lyapunav_version": __version__,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }


def save_analysis(result: Saved, folder: str | Path) -> Path:
    """Write ``folder/analysis.npz`` (the grids) then ``folder/analysis.json``, atomically;
    analysis.json records the sha256 of analysis.npz."""
    folder = Path(folder)
    with atomic_path(folder / GRIDS_NAME) as temporary:
        with open(temporary, "wb") as handle:
            np.savez_compressed(handle, **analysis_arrays(result))
        digest = hashlib.sha256(temporary.read_bytes()).hexdigest()
    document = {**analysis_document(result), GRIDS_SHA256: digest}
    atomic_write(folder / JSON_NAME, to_json(document))
    return folder


# -- reading ---------------------------------------------------------------------------------


def is_analysis_folder(folder: str | Path) -> bool:
    """Whether ``folder`` holds a saved analysis (an analysis.json of this format), the result
    that ``lyapunav analyze`` may replace whole."""
    return read_marker(folder, JSON_NAME, FORMAT) is not None


def read_analysis(folder: str | Path, build: type[Analysis]) -> Analysis:
    """Read ``analysis.json`` and ``analysis.npz`` from a folder (or either file's path) into
    a ``build`` (:class:`~lyapunav.analysis.result.LyapunovAnalysis`).

    The grids are read with ``allow_pickle=False``; shapes, types and the consistency of the two
    files (the sha256 of analysis.npz recorded in analysis.json, the verdict and counts
    recomputed from the grids) are checked. Files of format versions 1-2 (module docstring) and
    files without the sha256 load too.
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
    parameters = _parameters(document, json_path)
    shape = (arrays["y"].size, arrays["x"].size)
    goal_step = arrays.get("goal_step")
    if goal_step is not None:
        _check_array(grids_path, "goal_step", goal_step, shape, "i")
    reached = _reached(document, arrays, grids_path, shape)
    result = build(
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
        reached=reached,
    )
    _check_consistent(result, document, json_path)
    sections = _load_sections(result, document, arrays, json_path, grids_path)
    return dataclasses.replace(result, **sections) if sections else result


def _legacy(document: dict[str, Any]) -> bool:
    """Whether the file predates the conventions and the outcome rule (versions 1-2)."""
    return document["format_version"] < 3


def _parameters(document: dict[str, Any], json_path: Path) -> dict[str, Any]:
    """The parameters; those of versions 1-2 with their conventions and outcome rule named."""
    parameters = _require(document, json_path, "parameters", dict)
    _require(parameters, json_path, "max_reward", float | int, "parameters.")
    if _legacy(document):
        return {**parameters, **rules.LEGACY_PARAMETERS}
    named = {"conventions": rules.CONVENTIONS, "outcome_rule": tuple(rules.OUTCOME_RULES)}
    for key, known in named.items():
        if parameters.get(key) not in known:
            problem = f"must be one of {', '.join(known)}, got {parameters.get(key)!r}"
            raise AnalysisError(located(json_path, f"parameters.{key}", problem))
    return parameters


def _reached(document: dict, arrays: dict, grids_path: Path, shape: tuple) -> np.ndarray:
    """The ``reached`` grid; for versions 1-2 the starts whose outcome is goal (old rule)."""
    if _legacy(document):
        return arrays["outcome"] == GOAL
    _check_array(grids_path, "reached", arrays.get("reached"), shape, "b")
    return arrays["reached"]


def _check_array(path: Path, name: str, array: Any, shape: tuple, kind: str) -> None:
    if array is None:
        raise AnalysisError(located(path, name, "missing"))
    if array.shape != shape:
        raise AnalysisError(located(path, name, f"has shape {array.shape}, expected {shape}"))
    if array.dtype.kind != kind and not (kind == "i" and array.dtype.kind == "u"):
        problem = f"has dtype {array.dtype}, expected kind '{kind}'"
        raise AnalysisError(located(path, name, problem))


def _load_sections(
    result: Saved, document: dict, arrays: dict, json_path: Path, grids_path: Path
) -> dict[str, Any]:
    """The sections beyond the grid that the files hold, each checked against the grids."""
    sections: dict[str, Any] = {}
    if "heading_theta" in arrays:
        sections["headings"] = _load_sweep(result, document, arrays, json_path, grids_path)
    if "profile_holding" in arrays:
        sweep = sections.get("headings")
        sections["profile"] = _load_profile(result, sweep, arrays, grids_path)
    if isinstance(document.get("certificate"), dict):
        sections["certificate"] = _load_certificate(document["certificate"], arrays, json_path)
    if isinstance(document.get("counterexamples"), dict):
        sections["counterexamples"] = _load_counterexamples(
            result.scenario, document["counterexamples"], arrays, json_path, grids_path
        )
    return sections


def _load_sweep(
    result: Saved, document: dict, arrays: dict, json_path: Path, grids_path: Path
) -> HeadingSweep:
    """The heading sweep, whose worst case must be the grids of the analysis."""
    theta = arrays["heading_theta"]
    if theta.ndim != 1 or theta.dtype.kind != "f" or theta.size == 0:
        raise AnalysisError(located(grids_path, "heading_theta", "must be a 1-D float array"))
    swept = (theta.size, *result.infeasible.shape)
    values = {}
    for name in SWEEP_ARRAYS:
        array = arrays.get(f"heading_{name}")
        if name == "reached" and _legacy(document):
            array = values["outcome"] == GOAL  # the old rule's goal: a pass within the radius
        expected = (*swept, 3) if name == "final_state" else swept
        _check_array(grids_path, f"heading_{name}", array, expected, _SWEEP_DTYPES[name])
        values[name] = array
    sweep = HeadingSweep(
        theta=theta,
        infeasible=result.infeasible,
        max_reward=result.max_reward,
        conventions=result.conventions,
        **values,
    )
    if not np.array_equal(sweep.composite()["value_end"], result.value_end, equal_nan=True):
        problem = "the grids are not the worst case of the heading sweep"
        raise AnalysisError(located(grids_path, "heading_value_end", problem))
    if not isinstance(document.get("headings"), dict):
        raise AnalysisError(located(json_path, "headings", "missing for the heading sweep"))
    return sweep


def _load_profile(
    result: Saved, sweep: HeadingSweep | None, arrays: dict, grids_path: Path
) -> HorizonProfile:
    """The horizon profile, whose count at n must be the starts that satisfy Eq. 19."""
    horizon = int(result.parameters.get("horizon", 0))
    holding = arrays["profile_holding"]
    _check_array(grids_path, "profile_holding", holding, (horizon,), "i")
    tracked = result.counted if sweep is None else sweep.counted
    last_break = arrays.get("profile_last_break")
    _check_array(grids_path, "profile_last_break", last_break, tracked.shape, "i")
    profile = HorizonProfile(horizon, holding.astype(np.int64), last_break, tracked)
    violating = result.violating if sweep is None else sweep.violating
    expected = int(tracked.sum()) - int(violating.sum())
    if int(holding[-1]) != expected:
        problem = f"ends at {int(holding[-1])}, not the {expected} starts that satisfy Eq. 19"
        raise AnalysisError(located(grids_path, "profile_holding", problem))
    return profile


def _load_certificate(data: dict, arrays: dict, json_path: Path) -> RandomStartCheck:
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


def _load_counterexamples(
    scenario: Scenario, data: dict, arrays: dict, json_path: Path, grids_path: Path
) -> Falsification:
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


def _require(mapping: dict, source: Path, key: str, kind: Any, prefix: str = "") -> Any:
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


def _check_consistent(result: Saved, document: dict, json_path: Path) -> None:
    statistics = document["statistics"]
    keys = ("starts", "counted", "violating", "peak", "infeasible")
    for key in keys if _legacy(document) else (*keys, "reached"):
        if statistics.get(key) != result.statistics[key]:
            problem = (
                f"{statistics.get(key)!r} does not match the grids of {GRIDS_NAME} "
                f"({result.statistics[key]}): the two files do not belong together"
            )
            raise AnalysisError(located(json_path, f"statistics.{key}", problem))
    if document["stable"] != result.stable:
        raise AnalysisError(located(json_path, "stable", f"does not match {GRIDS_NAME}"))


__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "GRIDS_NAME",
    "JSON_NAME",
    "SUPPORTED_VERSIONS",
    "analysis_arrays",
    "analysis_document",
    "is_analysis_folder",
    "read_analysis",
    "save_analysis",
]

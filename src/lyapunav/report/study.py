"""Study folders: the manifest ``study.json`` and the saved results it names.

A *study* is a folder with a manifest, ``study.json``, naming the agents and, for each, its
saved analysis, trajectories and training progress; :mod:`lyapunav.report.build` builds the
reports from these files alone (:func:`load_agents` reads them back). Every path in the manifest
is relative to the study folder and must lie inside it (no absolute path, no ``..`` or symbolic
link leading out), and the agents' names are distinct, since the report finds each agent's
results and figures by name.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lyapunav.analysis.compare import Comparison, compare_analyses
from lyapunav.analysis.result import LyapunovAnalysis, load_analysis
from lyapunav.errors import LyapunavError, located
from lyapunav.files import atomic_path, atomic_write, inside, read_document, read_marker
from lyapunav.scenario import Scenario
from lyapunav.trajectories import Trajectories

STUDY_FORMAT = "lyapunav-study"
STUDY_VERSION = 1
STUDY_NAME = "study.json"
#: The paths of an agent's entry in study.json, each relative to the study folder.
PATH_KEYS = ("analysis", "trajectories", "progress", "agent", "cross_check")


class ReportError(LyapunavError):
    """A study folder cannot be reported on (missing or damaged manifest or results)."""


# -- the study manifest ----------------------------------------------------------------------


@dataclass(frozen=True)
class StudyAgent:
    """One agent of a study: where its results are, relative to the study folder."""

    name: str
    analysis: str  # folder with analysis.json + analysis.npz
    trajectories: str | None = None  # trajectories.npz
    progress: str | None = None  # progress.csv of its training
    agent: str | None = None  # the agent folder, if any
    cross_check: str | None = None  # its grid analysis under the other conventions, if any
    improved_from: str | None = None  # the name of the study's agent it was improved from

    def to_dict(self) -> dict[str, Any]:
        return {key: value for key, value in self.__dict__.items()}


@dataclass(frozen=True)
class StudySection:
    """A section that the command which made the study adds to its report, before the training
    (a sweep's table of trials): its title, paragraphs and one table."""

    anchor: str
    title: str
    text: tuple[str, ...]
    header: tuple[str, ...]
    rows: tuple[tuple[Any, ...], ...]

    def to_dict(self) -> dict[str, Any]:
        return {"anchor": self.anchor, "title": self.title, "text": list(self.text),
                "header": list(self.header), "rows": [list(row) for row in self.rows]}  # fmt: skip


def write_study(
    folder: str | Path,
    agents: list[StudyAgent],
    parameters: dict[str, Any],
    sections: Sequence[StudySection] = (),
) -> Path:
    """Write ``study.json`` (atomically); its agents must be valid as :func:`read_study` reads
    them (distinct names, paths inside the folder)."""
    _check_agents(Path(folder), agents)
    document = {
        "format": STUDY_FORMAT,
        "format_version": STUDY_VERSION,
        "parameters": parameters,
        "agents": [agent.to_dict() for agent in agents],
        "sections": [section.to_dict() for section in sections],
    }
    return atomic_write(Path(folder) / STUDY_NAME, json.dumps(document, indent=2) + "\n")


def read_study(folder: str | Path) -> tuple[list[StudyAgent], dict[str, Any]]:
    """The agents and parameters of a study folder; problems raise :class:`ReportError`."""
    path = Path(folder) / STUDY_NAME
    document = read_document(
        path, STUDY_FORMAT, {STUDY_VERSION}, ReportError, "missing: not a study folder"
    )
    entries = document.get("agents")
    if not isinstance(entries, list) or not entries:
        raise ReportError(located(path, "agents", "must be a non-empty list"))
    agents = []
    for index, entry in enumerate(entries):
        if not isinstance(entry, dict) or not isinstance(entry.get("name"), str):
            raise ReportError(located(path, f"agents[{index}].name", "missing"))
        if not isinstance(entry.get("analysis"), str):
            raise ReportError(located(path, f"agents[{index}].analysis", "missing"))
        known = {key: entry.get(key) for key in StudyAgent.__dataclass_fields__}
        agents.append(StudyAgent(**known))
    _check_agents(Path(folder), agents)
    return agents, document.get("parameters", {})


def read_sections(folder: str | Path) -> list[StudySection]:
    """The sections that the study adds to its report (none in a study without them)."""
    path = Path(folder) / STUDY_NAME
    document = read_document(
        path, STUDY_FORMAT, {STUDY_VERSION}, ReportError, "missing: not a study folder"
    )
    entries = document.get("sections", [])
    if not isinstance(entries, list):
        raise ReportError(located(path, "sections", "must be a list"))
    return [_section(path, index, entry) for index, entry in enumerate(entries)]


def _section(path: Path, index: int, entry: Any) -> StudySection:
    """One entry of study.json's sections, checked: a name's text, a table of its header's width."""
    where = f"sections[{index}]"
    if not isinstance(entry, dict):
        raise ReportError(located(path, where, "must be a table"))
    for key in ("anchor", "title"):
        if not isinstance(entry.get(key), str) or not entry[key]:
            raise ReportError(located(path, f"{where}.{key}", "must be a non-empty string"))
    lists = {key: entry.get(key, []) for key in ("text", "header", "rows")}
    if not all(isinstance(value, list) for value in lists.values()):
        raise ReportError(located(path, where, "text, header and rows must be lists"))
    width = len(lists["header"])
    for number, row in enumerate(lists["rows"]):
        if not isinstance(row, list) or len(row) != width:
            problem = f"must be a list of {width} cells, as the header"
            raise ReportError(located(path, f"{where}.rows[{number}]", problem))
    return StudySection(
        entry["anchor"],
        entry["title"],
        tuple(str(text) for text in lists["text"]),
        tuple(str(name) for name in lists["header"]),
        tuple(tuple(row) for row in lists["rows"]),
    )


def made_by(folder: str | Path, command: str) -> bool:
    """Whether ``folder`` is a study written by the command ``command`` (its study.json says
    so): the earlier result that the command may replace whole."""
    document = read_marker(folder, STUDY_NAME, STUDY_FORMAT)
    parameters = document.get("parameters") if document else None
    return isinstance(parameters, dict) and parameters.get("command") == command


def _check_agents(folder: Path, agents: Sequence[StudyAgent]) -> None:
    """Distinct names (the report finds each agent's results by name) and every path inside the
    study folder (the report reads there and draws figures beside them); else ReportError."""
    source = folder / STUDY_NAME
    names: set[str] = set()
    for index, agent in enumerate(agents):
        if agent.name in names:
            problem = f"{agent.name!r} is the name of an earlier agent; names must be distinct"
            raise ReportError(located(source, f"agents[{index}].name", problem))
        names.add(agent.name)
        for key in PATH_KEYS:
            value = getattr(agent, key)
            if value is not None:
                inside(folder, value, ReportError, source, f"agents[{index}].{key}")
    for index, agent in enumerate(agents):
        if agent.improved_from is not None and (
            agent.improved_from not in names or agent.improved_from == agent.name
        ):
            problem = f"{agent.improved_from!r} is not the name of another agent of the study"
            raise ReportError(located(source, f"agents[{index}].improved_from", problem))


def slug(name: str) -> str:
    """A folder name for an agent name: 'seed-0/last' -> 'seed-0-last'."""
    cleaned = "".join(c if c.isalnum() or c in "-_." else "-" for c in name).strip("-.")
    return cleaned or "agent"


def folder_names(names: Sequence[str]) -> list[str]:
    """A distinct folder name per agent name: its :func:`slug`, with '_' added on a clash."""
    used: list[str] = []
    for name in names:
        stem = slug(name)
        while stem in used:
            stem += "_"
        used.append(stem)
    return used


def save_study(
    folder: str | Path,
    analyses: dict[str, LyapunovAnalysis],
    parameters: dict[str, Any],
    trajectories: dict[str, Trajectories] | None = None,
    progress: dict[str, Path] | None = None,
    agents: dict[str, Path] | None = None,
    cross_checks: dict[str, LyapunovAnalysis] | None = None,
    improved_from: dict[str, str] | None = None,
    sections: Sequence[StudySection] = (),
) -> list[StudyAgent]:
    """Save a study: each analysis (and trajectories, training progress, its grid under the other
    conventions in ``agents/NAME/<conventions>/``) under ``agents/NAME/``, and the manifest
    ``study.json`` (with ``improved_from``, by name, the agent each improved agent started from,
    and the study's own ``sections``);
    :func:`~lyapunav.report.build.write_report` then builds the report from these files alone."""
    folder = Path(folder)
    entries = []
    for stem, (name, result) in zip(folder_names(list(analyses)), analyses.items(), strict=True):
        base = Path("agents") / stem
        result.save(folder / base)
        entry = {"name": name, "analysis": base.as_posix()}
        if trajectories and name in trajectories:
            save_trajectories(trajectories[name], folder / base / "trajectories.npz")
            entry["trajectories"] = (base / "trajectories.npz").as_posix()
        if progress and name in progress:
            atomic_write(folder / base / "progress.csv", Path(progress[name]).read_bytes())
            entry["progress"] = (base / "progress.csv").as_posix()
        if agents and name in agents:
            entry["agent"] = str(agents[name])
        if cross_checks and name in cross_checks:
            other = base / cross_checks[name].conventions
            cross_checks[name].save(folder / other)
            entry["cross_check"] = other.as_posix()
        if improved_from and name in improved_from:
            entry["improved_from"] = improved_from[name]
        entries.append(StudyAgent(**entry))
    write_study(folder, entries, parameters, sections)
    return entries


# -- trajectories on disk ------------------------------------------------------------------


def save_trajectories(trajectories: Trajectories, path: str | Path) -> Path:
    """Write trajectories as ``.npz`` (no pickles), atomically."""
    with atomic_path(path) as temporary, open(temporary, "wb") as handle:
        np.savez_compressed(handle, **trajectories.to_arrays())
    return Path(path)


def load_trajectories(path: str | Path, scenario: Scenario) -> Trajectories:
    """Read trajectories saved by :func:`save_trajectories`."""
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
        return Trajectories.from_arrays(scenario, arrays)
    except FileNotFoundError:
        raise ReportError(located(path, None, "missing")) from None
    except (KeyError, ValueError, IndexError, OSError) as exc:
        raise ReportError(located(path, None, f"not a trajectories file ({exc})")) from None


# -- training progress -----------------------------------------------------------------------


def read_progress(path: str | Path) -> dict[str, np.ndarray]:
    """The columns of a ``progress.csv`` (numbers), keyed by header."""
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            rows = list(csv.DictReader(handle))
    except FileNotFoundError:
        raise ReportError(located(path, None, "missing")) from None
    if not rows:
        return {}
    columns: dict[str, list[float]] = {key: [] for key in rows[0]}
    for row in rows:
        for key in columns:
            try:
                columns[key].append(float(row[key]))
            except (TypeError, ValueError):
                columns[key].append(math.nan)
    return {key: np.asarray(values) for key, values in columns.items()}


# -- the study, loaded -----------------------------------------------------------------------


@dataclass
class ReportAgent:
    """An agent of the study with its loaded results and, once drawn, its figures (stem ->
    path, set by :func:`~lyapunav.report.figures.write_figures`)."""

    entry: StudyAgent
    analysis: LyapunovAnalysis
    trajectories: Trajectories | None
    progress: dict[str, np.ndarray] | None
    figures: dict[str, Path] = field(default_factory=dict)
    cross_check: LyapunovAnalysis | None = None  # the grid under the other conventions


def load_agents(folder: str | Path) -> tuple[list[ReportAgent], dict[str, Any]]:
    """The agents of a study folder with their saved results, and the study's parameters."""
    folder = Path(folder)
    entries, parameters = read_study(folder)
    agents = []
    for entry in entries:
        analysis = load_analysis(folder / entry.analysis)
        trajectories = (
            load_trajectories(folder / entry.trajectories, analysis.scenario)
            if entry.trajectories
            else None
        )
        progress = read_progress(folder / entry.progress) if entry.progress else None
        other = load_analysis(folder / entry.cross_check) if entry.cross_check else None
        agents.append(ReportAgent(entry, analysis, trajectories, progress, cross_check=other))
    return agents, parameters


def compare_agents(agents: Sequence[ReportAgent]) -> Comparison:
    """The comparison of a study's agents, each beside its grid under the other conventions
    where the study has it."""
    return compare_analyses(
        [agent.analysis for agent in agents],
        [agent.entry.name for agent in agents],
        [agent.cross_check for agent in agents],
        [agent.entry.improved_from for agent in agents],
    )

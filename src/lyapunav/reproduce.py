"""The paper's whole experiment in one call (Sec. 3): train, simulate, analyze, compare, report.

Two agents are trained on the ``paper`` scenario from two seeds, in one population run (the
paper's Agents K and J came from two trainings of the same setup); both are simulated from the
same starts (Figures 9 and 14), analyzed on the paper's grid at n = 200 (Figures 10-19), with
the horizon profile, a random-start certificate and a counterexample search beyond it, and
compared (Sec. 3.3), and the report is written. Each agent's grid is also judged under the other
conventions (``paper`` beside ``strict``, or the reverse; SPEC.md), so that the comparison shows
both verdicts side by side and its conclusion names where they disagree: what the paper's check
(Figure 4 literally) passes that collides. The result is a study folder
(:mod:`lyapunav.report.build`) with the training run inside::

    <out>/training/             the training run (lyapunav.guided.runs): run.json, seed-<k>/...
    <out>/agents/seed-<k>/      each agent's analysis, figures and trajectories
    <out>/agents/seed-<k>/paper/  its grid under the other conventions (strict/ under paper)
    <out>/comparison.*, report.html, report.md, study.json, reproduce.json

``out`` must be new or empty, as for ``lyapunav train``: unlike ``analyze`` and ``compare``, a
rerun never replaces an earlier reproduction, since it holds the training run.

``quick`` caps the training at ``QUICK_STEPS`` agent steps per agent (where the preset allows
more), so that the whole run fits in minutes on a 2-core CPU and still yields trained agents (the
``tuned`` preset learns within that budget, see its file); without it the preset's limits apply.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lyapunav.agent import load_agent
from lyapunav.analysis.analyze import analyze
from lyapunav.analysis.conventions import DEFAULT_CONVENTIONS, Conventions, other_conventions
from lyapunav.analysis.options import AnalysisOptions
from lyapunav.errors import LyapunavError
from lyapunav.files import atomic_write, require_empty_folder
from lyapunav.guided.runs import AGENT_KINDS, train
from lyapunav.report.build import write_report
from lyapunav.report.study import save_study
from lyapunav.scenario import Scenario
from lyapunav.training.presets import Preset
from lyapunav.trajectories import simulate, trajectory_starts

#: Agent steps per agent in ``--quick`` mode (the preset's other limits still apply).
QUICK_STEPS = 150_000
#: The starts of the trajectory figures (Figures 9 and 14), per axis of a lattice.
TRAJECTORY_STARTS_PER_AXIS = 4
DEFAULT_SEEDS = (0, 1)
#: What each agent's analysis adds beyond the paper's grid: the
#: horizon profile, a certificate from random starts and a counterexample search.
BEYOND_THE_GRID = {"horizon_profile": True, "random_starts": 20_000, "counterexamples": 10_000}


@dataclass(frozen=True)
class Reproduction:
    """Where a reproduction wrote its results, and how long each stage took."""

    folder: Path
    report_html: Path
    report_md: Path
    timings: dict[str, float]
    names: list[str]


def quick_overrides(preset: str | Path) -> dict[str, Any]:
    """The preset overrides of ``--quick``: at most ``QUICK_STEPS`` agent steps per agent."""

    limit = Preset.resolve(preset).training.max_total_steps
    return {} if 0 < limit <= QUICK_STEPS else {"training.max_total_steps": QUICK_STEPS}


def reproduce(
    out: str | Path,
    *,
    preset: str | Path = "tuned",
    seeds: Sequence[int] = DEFAULT_SEEDS,
    quick: bool = False,
    scenario: Scenario | str | Path | None = "paper",
    grid_step: float = 0.1,
    horizon: int = 200,
    conventions: Conventions = DEFAULT_CONVENTIONS,
    agent: str = "last",
    overrides: dict[str, Any] | None = None,
    beyond_the_grid: dict[str, Any] | None = None,
    progress: Callable | None = None,
    log: Callable[[str], None] = lambda message: None,
) -> Reproduction:
    """Train two (or more) agents, simulate, analyze, compare and report, into ``out``.

    ``agent``: which saved agent of each seed to judge, ``last`` (what MATLAB's training
    returns), ``best`` (by moving-average return) or ``best-stable`` (by the stability tracked
    during training, :mod:`lyapunav.guided.tracking`). ``conventions``: the analysis's,
    ``strict`` or ``paper`` (SPEC.md), checked before the training starts. ``beyond_the_grid``:
    the analysis options beyond the paper's grid (default ``BEYOND_THE_GRID``), also checked first.
    """

    if agent not in AGENT_KINDS:
        raise LyapunavError(f"agent must be one of {', '.join(AGENT_KINDS)}, got {agent!r}")
    seeds = [int(seed) for seed in seeds]
    if len(seeds) < 1 or len(set(seeds)) != len(seeds):
        raise LyapunavError(f"seeds must be distinct, got {seeds}")
    judging = AnalysisOptions(grid_step=grid_step, horizon=horizon, conventions=conventions)
    beyond = dict(BEYOND_THE_GRID if beyond_the_grid is None else beyond_the_grid)
    judging_beyond = AnalysisOptions(**{**judging.model_dump(), **beyond})  # checked up front
    out = Path(out)
    require_empty_folder(out, LyapunavError, "the output folder exists and is not empty")
    chosen = Scenario.resolve(scenario)
    all_overrides = {**(quick_overrides(preset) if quick else {}), **(overrides or {})}
    timings: dict[str, float] = {}

    began = time.perf_counter()
    log(f"training {len(seeds)} agents (preset {preset}, seeds {seeds})")
    run = train(
        preset,
        chosen,
        out=out / "training",
        seeds=seeds,
        overrides=all_overrides or None,
        progress=progress,
    )
    timings["training_s"] = time.perf_counter() - began

    names, analyses, trajectories, progress_files, agent_dirs = [], {}, {}, {}, {}
    cross_checks = {}
    cross = judging.model_copy(update={"conventions": other_conventions(judging.conventions)})
    starts = trajectory_starts(chosen, 0.0, TRAJECTORY_STARTS_PER_AXIS)
    began = time.perf_counter()
    for seed in seeds:
        name = f"seed-{seed}"
        names.append(name)
        folder = run.agent_dir(seed, agent)
        trained = load_agent(folder)
        log(f"simulating and analyzing {name} ({agent}) on the {grid_step:g} m grid, n = {horizon}")
        trajectories[name] = simulate(trained, starts, horizon, chosen)
        options = judging_beyond.model_copy(update={"seed": seed})
        analyses[name] = analyze(trained, chosen, options=options)
        cross_checks[name] = analyze(trained, chosen, options=cross)
        progress_files[name] = run.run_dir / f"seed-{seed}" / "progress.csv"
        agent_dirs[name] = folder.relative_to(out).as_posix()
    timings["analysis_s"] = time.perf_counter() - began

    parameters = {
        "command": "reproduce",
        "preset": str(preset),
        "seeds": seeds,
        "quick": quick,
        "overrides": all_overrides,
        "agent": agent,
        "scenario": chosen.name,
        "analysis": {
            "grid_step": grid_step,
            "horizon": horizon,
            "conventions": conventions,
            "cross_check": cross.conventions,
            **beyond,
        },
    }
    save_study(out, analyses, parameters, trajectories, progress_files, agent_dirs, cross_checks)
    began = time.perf_counter()
    log("writing the report")
    html_path, md_path = write_report(out)
    timings["report_s"] = time.perf_counter() - began
    atomic_write(
        out / "reproduce.json", json.dumps({**parameters, "timings": timings}, indent=2) + "\n"
    )
    return Reproduction(out, html_path, md_path, timings, names)

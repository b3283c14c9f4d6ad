"""The paper's experiment (Sec. 3) and its sequel (the training that Sec. 4 suggests), in one call.

1. **Train** agents of each preset from the same seeds, a preset's seeds in one population run:
   by default the paper's actor (``tuned``: Tables 1-4 with the learn rates, noise and scaling
   that make it learn) and the default preset (``td3``, the one that navigates from most seeds).
2. **Judge** each seed's ``best-stable`` agent (by the stability tracked during training) and its
   ``last`` one (what MATLAB's training returns, as the paper's Agents K and J): simulate from the
   same starts (Figures 9 and 14), analyze on the paper's grid at n = 200 (Figures 10-19) with the
   horizon profile, a random-start certificate and a counterexample search, and judge the grid
   again under the other conventions (``paper`` beside ``strict``, SPEC.md), so that the
   comparison shows what the paper's check (Figure 4 literally) passes that collides.
3. **Improve** the best of them (meeting the navigation objectives first, then the fewest
   violating starts, then the most goal-or-exit starts: the best-stable order) with ``improve``
   (:mod:`lyapunav.guided.improve`): one round in ``quick``, otherwise until it is done (stable
   and reaching the goal from 99% of the starts) or its budget of minutes ends.
4. **Compare** them all (Sec. 3.3), the improved agent judged as the others, with what guided
   training changed (violating starts and goal share, before and after), and write the report.

The result is a study folder (:mod:`lyapunav.report.build`) with the runs inside::

    <out>/training/<preset>/        each preset's training run: run.json, seed-<k>/...
    <out>/improve/                  the guided training: improve.json, round-<r>/, best/
    <out>/agents/<name>/            each agent's analysis and trajectories, and its grid under
                                    the other conventions in paper/ (strict/ under paper)
    <out>/comparison.*, report.html, report.md, study.json, reproduce.json

``out`` must be new or empty, as for ``lyapunav train``: a rerun never replaces an earlier
reproduction, since it holds the training runs. Every option is checked before training starts.

``quick`` caps the training at ``QUICK_STEPS`` agent steps per agent (where the preset allows
more), trains the seeds ``QUICK_SEEDS`` and improves for one round, so that the whole run fits in
minutes on a 2-core CPU; otherwise the presets' budgets apply, the seeds are ``FULL_SEEDS`` and
``improve`` has ``FULL_IMPROVE_MINUTES``.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

from lyapunav.agent import load_agent
from lyapunav.analysis.analyze import analyze
from lyapunav.analysis.conventions import DEFAULT_CONVENTIONS, Conventions, other_conventions
from lyapunav.analysis.options import AnalysisOptions
from lyapunav.analysis.rows import agent_row
from lyapunav.errors import LyapunavError
from lyapunav.files import atomic_write, require_empty_folder
from lyapunav.guided.improve import DEFAULT_STEPS, ImproveResult, improve
from lyapunav.guided.runs import AGENT_KINDS, train
from lyapunav.guided.schedule import Schedule
from lyapunav.guided.tracking import TrackingSpec
from lyapunav.report.build import write_report
from lyapunav.report.study import StudySection, save_study
from lyapunav.reproduce.rounds import guided_parameters, guided_section
from lyapunav.reproduce.stages import PRIOR_RATES, Stage, Stages
from lyapunav.scenario import Scenario
from lyapunav.training.presets import SHIPPED, Preset
from lyapunav.trajectories import simulate, trajectory_starts

#: The presets trained: the paper's actor, and the default preset.
DEFAULT_PRESETS = ("tuned", "td3")
#: The saved agents of each seed that are judged: by the tracked stability, and what MATLAB returns.
JUDGED_KINDS = ("best-stable", "last")
QUICK_SEEDS = (0,)
FULL_SEEDS = (0, 1)
#: Agent steps per agent in ``--quick`` mode (the preset's other limits still apply).
QUICK_STEPS = 150_000
#: Agent steps per retrained agent and round of ``improve`` (its default).
IMPROVE_STEPS = DEFAULT_STEPS
QUICK_IMPROVE_ROUNDS = 1
#: The budget of ``improve`` in the full run, so that the whole fits in an hour on 2 cores; its
#: rounds are limited by the budget (the schedule has no patience with one), not by their number.
FULL_IMPROVE_MINUTES = 40.0
FULL_IMPROVE_ROUNDS = 100
#: The starts of the trajectory figures (Figures 9 and 14), per axis of a lattice.
TRAJECTORY_STARTS_PER_AXIS = 4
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
    improved: str | None = None  # the improved agent's name, if improve ran


@dataclass(frozen=True)
class Judge:
    """How every agent of the study is analyzed: on the grid with the analyses beyond it, and
    on the same grid under the other conventions."""

    scenario: Scenario
    options: AnalysisOptions  # with the analyses beyond the grid
    cross: AnalysisOptions  # the grid under the other conventions

    def __call__(self, agent_dir: Path, seed: int) -> tuple[Any, Any, Any]:
        """The agent's trajectories, analysis and cross-check."""
        agent = load_agent(agent_dir)
        starts = trajectory_starts(self.scenario, 0.0, TRAJECTORY_STARTS_PER_AXIS)
        trajectories = simulate(agent, starts, self.options.horizon, self.scenario)
        options = self.options.model_copy(update={"seed": seed})
        result = analyze(agent, self.scenario, options=options)
        return trajectories, result, analyze(agent, self.scenario, options=self.cross)


def quick_overrides(preset: str | Path) -> dict[str, Any]:
    """The preset overrides of ``--quick``: at most ``QUICK_STEPS`` agent steps per agent."""
    limit = Preset.resolve(preset).training.max_total_steps
    return {} if 0 < limit <= QUICK_STEPS else {"training.max_total_steps": QUICK_STEPS}


def preset_name(preset: str | Path) -> str:
    """The name of a preset in agent names: a shipped preset's, or a file's stem."""
    return str(preset) if str(preset) in SHIPPED else Path(preset).stem


def reproduce(
    out: str | Path,
    *,
    presets: Sequence[str | Path] = DEFAULT_PRESETS,
    seeds: Sequence[int] | None = None,
    quick: bool = False,
    scenario: Scenario | str | Path | None = "paper",
    grid_step: float = 0.1,
    horizon: int = 200,
    conventions: Conventions = DEFAULT_CONVENTIONS,
    kinds: Sequence[str] = JUDGED_KINDS,
    improve_rounds: int | None = None,
    improve_steps: int = IMPROVE_STEPS,
    improve_minutes: float | None = None,
    overrides: dict[str, Any] | None = None,
    tracking: TrackingSpec | None = None,
    beyond_the_grid: dict[str, Any] | None = None,
    progress: Callable | None = None,
    log: Callable[[str], None] = lambda message: None,
) -> Reproduction:
    """Train, judge, improve, compare and report, into ``out`` (the module docstring).

    ``presets``: shipped names or TOML files; ``seeds``: the same for every preset (default
    ``QUICK_SEEDS`` or ``FULL_SEEDS``); ``kinds``: the saved agents of each seed to judge
    (``best-stable``, ``last``, ``best``); ``improve_rounds`` (0: no guided training; default 1
    with ``quick``, else ``FULL_IMPROVE_ROUNDS``), ``improve_steps`` per agent and round and
    ``improve_minutes`` (default ``FULL_IMPROVE_MINUTES`` without ``quick``): the guided
    training; ``overrides``: preset keys for every training and retraining; ``tracking``: the
    stability tracked during the trainings (default :func:`lyapunav.guided.runs.train`'s, every
    50 episodes on the 0.5 m grid), which picks the ``best-stable`` agents; ``conventions``: the
    analysis's, ``strict`` or ``paper`` (SPEC.md); ``beyond_the_grid``: the analysis options
    beyond the paper's grid (default ``BEYOND_THE_GRID``). ``log`` gets a line per stage with
    about how long is left.
    """
    seeds = _checked_seeds((QUICK_SEEDS if quick else FULL_SEEDS) if seeds is None else seeds)
    kinds = _checked_kinds(kinds)
    names = _checked_presets(presets)
    rounds = QUICK_IMPROVE_ROUNDS if quick else FULL_IMPROVE_ROUNDS
    rounds = rounds if improve_rounds is None else _checked_count("improve_rounds", improve_rounds)
    minutes = None if quick else FULL_IMPROVE_MINUTES
    minutes = minutes if improve_minutes is None else improve_minutes
    if rounds:
        _checked_count("improve_steps", improve_steps, least=1)
        Schedule(minutes=minutes)  # checks the budget before anything is trained
    judging = AnalysisOptions(grid_step=grid_step, horizon=horizon, conventions=conventions)
    beyond = dict(BEYOND_THE_GRID if beyond_the_grid is None else beyond_the_grid)
    judge = Judge(
        Scenario.resolve(scenario),
        AnalysisOptions(**{**judging.model_dump(), **beyond}),  # checked up front
        judging.model_copy(update={"conventions": other_conventions(judging.conventions)}),
    )
    training = {name: {**(quick_overrides(preset) if quick else {}), **(overrides or {})}
                for name, preset in zip(names, presets, strict=True)}  # fmt: skip
    out = Path(out)
    require_empty_folder(out, LyapunavError, "the output folder exists and is not empty")
    plan = _plan(names, training, presets, len(seeds), len(kinds), rounds, improve_steps, minutes)
    stages = Stages(plan, log)
    for name, preset in zip(names, presets, strict=True):
        run = partial(train, preset, judge.scenario, out=out / "training" / name, seeds=seeds,
                      overrides=training[name] or None, tracking=tracking,
                      progress=progress)  # fmt: skip
        stages.run(f"training_{name}_s", run)
    study = Study(out)
    stages.run("analysis_s", partial(study.judge_trained, judge, names, seeds, kinds, log))
    if rounds:
        before = study.best()
        guided = partial(improve, study.agent_dirs[before], out=out / "improve", rounds=rounds,
                         steps=improve_steps, minutes=minutes, grid_step=grid_step,
                         horizon=horizon, conventions=conventions, overrides=overrides,
                         progress=progress, log=lambda text: log(f"  {text}"))  # fmt: skip
        result = stages.run("improve_s", guided)
        judged = partial(study.judge_improved, judge, before, improve_steps, result)
        stages.run("analysis_s", judged)
    parameters = {
        "command": "reproduce",
        "presets": [str(preset) for preset in presets],
        "seeds": seeds,
        "quick": quick,
        "overrides": training,
        "kinds": kinds,
        "scenario": judge.scenario.name,
        "analysis": {
            "grid_step": grid_step,
            "horizon": horizon,
            "conventions": conventions,
            "cross_check": judge.cross.conventions,
            **beyond,
        },
        "improve": study.guided,
        "not_saved": study.missing,
    }
    html_path, md_path = stages.run("report_s", partial(study.write, parameters))
    document = {**parameters, "timings": stages.timings}
    atomic_write(out / "reproduce.json", json.dumps(document, indent=2) + "\n")
    improved = next(iter(study.improved_from), None)
    return Reproduction(out, html_path, md_path, stages.timings, list(study.results), improved)


@dataclass
class Study:
    """The agents of a reproduction as they are judged: each one's trajectories, analysis and
    cross-check by name, where it is, its training's progress, the improved agent's origin."""

    out: Path
    results: dict[str, tuple[Any, Any, Any]] = field(default_factory=dict)
    agent_dirs: dict[str, Path] = field(default_factory=dict)
    progress: dict[str, Path] = field(default_factory=dict)
    improved_from: dict[str, str] = field(default_factory=dict)
    sections: list[StudySection] = field(default_factory=list)
    guided: dict[str, Any] | None = None
    missing: list[str] = field(default_factory=list)  # agents their training did not save

    def judge_trained(
        self,
        judge: Judge,
        names: Sequence[str],
        seeds: Sequence[int],
        kinds: Sequence[str],
        log: Callable[[str], None],
    ) -> None:
        """Judge each preset's seeds' agents of each kind, named ``<preset>-<seed>/<kind>``."""
        step, horizon = judge.options.grid_step, judge.options.horizon
        for name in names:
            for seed in seeds:
                run = self.out / "training" / name / f"seed-{seed}"
                for kind in kinds:
                    agent = f"{name}-{seed}/{kind}"
                    if not (run / kind / "agent.json").is_file():  # no snapshot was tracked
                        log(f"  {agent}: not saved by its training (no tracked snapshot)")
                        self.missing.append(agent)
                        continue
                    log(f"  judging {agent} on the {step:g} m grid, n = {horizon}")
                    self.results[agent] = judge(run / kind, seed)
                    self.agent_dirs[agent], self.progress[agent] = run / kind, run / "progress.csv"
        if not self.results:
            raise LyapunavError(f"the trainings in {self.out / 'training'} saved no agent to judge")

    def best(self) -> str:
        """The name of the best judged agent in the best-stable order (meeting the navigation
        objectives first, then the fewest violating starts, then the most goal-or-exit)."""

        def order(name: str) -> tuple[bool, int, float]:
            row = agent_row(name, self.results[name][1])
            return not row.navigates, row.violations, -row.navigation_share

        return min(self.results, key=order)

    def judge_improved(self, judge: Judge, before: str, steps: int, result: ImproveResult) -> None:
        """Judge the improved agent as the others, ``<preset>-<seed>/improved``, and keep what
        guided training did for study.json and the report's section."""
        after = f"{before.split('/')[0]}/improved"
        seed = int(before.split("/")[0].rsplit("-", 1)[1])
        self.results[after] = judge(result.agent_dir, seed)
        self.agent_dirs[after], self.improved_from[after] = result.agent_dir, before
        self.guided = guided_parameters(result, before, after, self.out, steps)
        self.sections.append(guided_section(result, before, self.results[before][1], self.guided))

    def write(self, parameters: dict[str, Any]) -> tuple[Path, Path]:
        """study.json and the saved results of every agent, then the report."""
        folders = {
            name: path.relative_to(self.out).as_posix() for name, path in self.agent_dirs.items()
        }
        save_study(
            self.out,
            {name: result[1] for name, result in self.results.items()},
            parameters,
            {name: result[0] for name, result in self.results.items()},
            self.progress,
            folders,
            {name: result[2] for name, result in self.results.items()},
            self.improved_from,
            self.sections,
        )
        return write_report(self.out)


def _plan(
    names: Sequence[str],
    training: dict[str, dict[str, Any]],
    presets: Sequence[str | Path],
    seeds: int,
    kinds: int,
    rounds: int,
    steps: int,
    minutes: float | None,
) -> list[Stage]:
    """The stages of a reproduction and their work (:mod:`lyapunav.reproduce.stages`)."""
    stages = []
    for name, preset in zip(names, presets, strict=True):
        limit = Preset.resolve(preset).with_overrides(training[name]).training.max_total_steps
        stages.append(Stage(f"training {name}", "train", seeds * (limit or QUICK_STEPS)))
    agents = len(names) * seeds * kinds
    stages.append(Stage(f"judging {agents} agents", "analyze", agents))
    if rounds:
        # a round retrains 2 to 4 agents, about twice the training's time with the judging;
        # with a budget of minutes, improve goes on until the budget unless the agent is done
        # or its rounds end first
        estimate = rounds * 4 * steps * PRIOR_RATES["train"] * 2
        budget = estimate if minutes is None else min(estimate, 60 * minutes)
        stages.append(Stage("guided training (improve)", "improve", budget))
        stages.append(Stage("judging the improved agent", "analyze", 1))
        agents += 1
    stages.append(Stage(f"comparing {agents} agents and writing the report", "report", agents))
    return stages


def _checked_seeds(seeds: Sequence[int]) -> list[int]:
    chosen = [int(seed) for seed in seeds]
    if not chosen or len(set(chosen)) != len(chosen) or min(chosen) < 0:
        raise LyapunavError(f"seeds must be distinct whole numbers >= 0, got {list(seeds)}")
    return chosen


def _checked_kinds(kinds: Sequence[str]) -> list[str]:
    chosen = list(kinds)
    unknown = [kind for kind in chosen if kind not in AGENT_KINDS]
    if not chosen or unknown or len(set(chosen)) != len(chosen):
        raise LyapunavError(
            f"agents must be distinct kinds of {', '.join(AGENT_KINDS)}, got {', '.join(chosen)}"
        )
    return chosen


def _checked_presets(presets: Sequence[str | Path]) -> list[str]:
    """The presets' names in the agents' names, each preset resolved (so checked) first."""
    if not presets:
        raise LyapunavError("presets: at least one is needed")
    for preset in presets:
        Preset.resolve(preset)
    names = [preset_name(preset) for preset in presets]
    if len(set(names)) != len(names):
        raise LyapunavError(f"presets must have distinct names, got {', '.join(names)}")
    return names


def _checked_count(name: str, value: Any, least: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise LyapunavError(f"{name} must be a whole number >= {least}, got {value!r}")
    return value

"""Training runs as the package offers them: the stability tracked during training, and a trained
agent continued with a share of its episodes started in the violation zones and the collision
starts of an analysis.

:func:`train`, :func:`train_from` and :func:`resume` build the run's tracking hook
(:class:`~lyapunav.guided.tracking.StabilityTracking`, every 50 episodes by default) and its start
sampler (the scenario's start distribution, or the focus of an analysis,
:mod:`lyapunav.guided.focus`) and call the training layer (:mod:`lyapunav.training.launch`),
which knows nothing of either. Per seed, a run saves the trainer's ``last`` and ``best`` agents
and the tracking's ``best-stable`` one (:data:`AGENT_KINDS`); run.json records the tracking
(``tracking``) and the focus (``focus``), from which :func:`resume` rebuilds them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lyapunav.agent import Agent, load_agent
from lyapunav.analysis.result import LyapunovAnalysis, load_analysis
from lyapunav.errors import CheckpointError, PresetError, located
from lyapunav.guided.focus import DEFAULT_SHARE, focus_from_analysis, focus_sampler, no_focus
from lyapunav.guided.refocus import resumed_run, tracked_run
from lyapunav.guided.tracking import BEST_STABLE, COLUMNS, StabilityTracking, TrackingSpec
from lyapunav.scenario import Scenario
from lyapunav.training import launch
from lyapunav.training.checkpoints import checkpoint_folder
from lyapunav.training.hooks import ChunkHook
from lyapunav.training.launch import DEFAULT_CHECKPOINT_EVERY, DEFAULT_CHUNK_STEPS
from lyapunav.training.logs import PROGRESS_COLUMNS as TRAINER_COLUMNS
from lyapunav.training.presets import DEFAULT_PRESET, Preset
from lyapunav.training.run import TRAINED_KINDS, ProgressCallback, TrainingRun, TrainResult
from lyapunav.training.starts import StartSampler

#: The agents a run saves per seed: at the end, at the best moving average, at the best stability.
AGENT_KINDS = (*TRAINED_KINDS, BEST_STABLE)
#: The columns of a run's progress.csv: the trainer's, then the tracking's (empty on the rows of
#: untracked episodes).
PROGRESS_COLUMNS = (*TRAINER_COLUMNS, *COLUMNS)


def train(
    preset: Preset | str | Path | None = DEFAULT_PRESET,
    scenario: Scenario | str | Path | None = "paper",
    *,
    out: str | Path,
    seeds: int | Sequence[int] = 1,
    seed: int = 0,
    overrides: dict[str, Any] | None = None,
    chunk_steps: int = DEFAULT_CHUNK_STEPS,
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY,
    tracking: TrackingSpec | None = None,
    tensorboard: bool = True,
    progress: ProgressCallback | None = None,
) -> TrainResult:
    """Train ``seeds`` independent agents (or one per seed of a list) and save each of them.

    ``preset``: a :class:`~lyapunav.training.presets.Preset`, ``"paper"``, ``"tuned"``, ``"wide"``,
    ``"direction"`` or a TOML file; ``overrides``: dotted preset keys
    (``{"actor.learn_rate": 1e-3}``); ``tracking``: how often the stability is analyzed during
    training (default every 50 episodes on a 0.5 m grid, ``TrackingSpec(every=0)`` for never).
    Everything is validated before anything is written; ``out`` must not exist or be empty (or
    hold a run stopped before its first checkpoint, which starts afresh). The preset's
    ``training.max_total_steps = 0`` means no step limit; the other limits are at least 1.
    Returns where the agents are. With the preset's ``training.tracked_focus``, a share of the
    episodes starts where the latest tracked snapshot fails (:mod:`lyapunav.guided.refocus`).
    """
    resolved = Preset.resolve(preset)
    resolved = resolved.with_overrides(overrides) if overrides else resolved
    scenario = Scenario.resolve(scenario)
    starts, hooks = tracked_run(resolved, scenario, tracking)
    return launch.train(
        resolved,
        scenario,
        out=out,
        seeds=seeds,
        seed=seed,
        chunk_steps=chunk_steps,
        checkpoint_every=checkpoint_every,
        starts=starts,
        hooks=hooks,
        tensorboard=tensorboard,
        progress=progress,
    )


def train_from(
    agent: Agent | str | Path,
    *,
    out: str | Path,
    focus: Any = None,
    focus_share: float = DEFAULT_SHARE,
    focus_capacity: int = 1,
    focus_extra: np.ndarray | None = None,
    preset: Preset | str | Path | None = None,
    overrides: dict[str, Any] | None = None,
    seeds: int | Sequence[int] = 1,
    seed: int = 0,
    chunk_steps: int = DEFAULT_CHUNK_STEPS,
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY,
    tracking: TrackingSpec | None = None,
    members: Mapping[int, Mapping[str, Any]] | None = None,
    tensorboard: bool = True,
    progress: ProgressCallback | None = None,
) -> TrainResult:
    """Continue training a trained agent, on its scenario, with its preset (or ``preset``).

    Every seed's agent starts from the agent's actor and critic (targets equal to them, fresh Adam
    states, an empty replay buffer, the preset's initial noise). ``focus``: an analysis
    (:class:`~lyapunav.analysis.result.LyapunovAnalysis` or its folder); a share
    ``focus_share`` of the episodes then starts in the cells of its violation zones and of its
    collision starts (:mod:`lyapunav.guided.focus`), the rest from the scenario's start
    distribution; ``focus_capacity``: room for at least that many focus starts (retrainings
    with the same room share one compiled trainer); ``focus_extra``: further focus starts
    (count, 3) = (x, y, theta), such as the counterexamples of a search, each in a cell of the
    analysis' grid step. The agent's own stability is tracked at
    episode 0, so ``best-stable`` is never worse than the agent. ``members``: per seed, the
    settings in which its agent differs (:func:`lyapunav.training.launch.train_from`). The
    preset's ``training.tracked_focus`` is a fresh run's (:func:`train`): here the starts are
    those of ``focus``, which ``improve`` schedules.
    """
    agent = agent if isinstance(agent, Agent) else load_agent(agent)
    starts, origin = StartSampler(), {}
    if focus is not None:
        analysis, where = _analysis(focus)
        _check_same_scenario(analysis.scenario, agent.scenario, where)
        start_focus = focus_from_analysis(analysis, focus_share, focus_capacity, focus_extra)
        starts = focus_sampler(start_focus)
        origin["focus"] = {
            "analysis": where,
            "share": float(start_focus.share),
            "requested_share": float(focus_share),
            "starts": int(start_focus.count),
            "extra_starts": 0 if focus_extra is None else int(np.shape(focus_extra)[0]),
            "capacity": int(start_focus.points.shape[0]),
            "grid_step": float(analysis.parameters["grid_step"]),
        }
    return launch.train_from(
        agent,
        out=out,
        preset=preset,
        overrides=overrides,
        seeds=seeds,
        seed=seed,
        chunk_steps=chunk_steps,
        checkpoint_every=checkpoint_every,
        starts=starts,
        hooks=[StabilityTracking(tracking)],
        origin=origin,
        members=members,
        tensorboard=tensorboard,
        progress=progress,
    )


def resume(
    run_dir: str | Path,
    *,
    overrides: dict[str, Any] | None = None,
    tensorboard: bool = True,
    progress: ProgressCallback | None = None,
) -> TrainResult:
    """Continue a run from its checkpoint, with the tracking and the focus of its run.json;
    ``overrides`` may raise the limits only (:data:`~lyapunav.training.launch.RESUMABLE_FIELDS`).

    A run that stopped before its first checkpoint (only earlier versions leave one: a run
    writes its checkpoint 0 before run.json) has nothing to continue: it starts afresh from its
    run.json, with a :class:`~lyapunav.training.logs.RunWarning`.
    """
    run = launch.open_run(Path(run_dir), overrides, run_setup)
    if checkpoint_folder(run.run_dir) is None:
        return _restart(run, tensorboard, progress)
    return launch.continue_run(run, tensorboard, progress)


def run_setup(config: dict[str, Any]) -> tuple[StartSampler, list[ChunkHook]]:
    """The start sampler and the tracking of a run from its run.json (a run written before
    tracking existed: tracking off); a focused run's sampler holds an empty focus of the run's
    capacity, the shapes of the checkpoint that holds the focus itself; so does a run whose
    starts follow its tracking (:func:`lyapunav.guided.refocus.resumed_run`)."""
    followed = resumed_run(config)
    if followed is not None:
        return followed
    tracking = StabilityTracking(TrackingSpec.from_dict(config.get("tracking")))
    focus = config.get("focus")
    if focus is None:
        return StartSampler(), [tracking]
    return focus_sampler(no_focus(int(focus.get("capacity", 1)))), [tracking]


def _restart(run: TrainingRun, tensorboard: bool, progress: ProgressCallback | None) -> TrainResult:
    """Train a never-checkpointed run afresh from its configuration, in its folder; a focused
    run focuses on its analysis again, read from its folder."""
    focus = run.origin.get("focus")
    if focus is None:
        return launch.restart(run, tensorboard, progress)
    if not focus.get("analysis"):
        problem = "stopped before its first checkpoint and its --focus analysis has no folder"
        raise CheckpointError(located(run.run_dir, None, f"{problem}; train it again"))
    (tracking,) = [hook.spec for hook in run.hooks if isinstance(hook, StabilityTracking)]
    return train_from(
        launch.initial_agent(run),
        out=run.run_dir,
        focus=focus["analysis"],
        focus_share=float(focus["requested_share"]),
        preset=run.preset,
        seeds=run.seeds,
        chunk_steps=run.chunk_steps,
        checkpoint_every=run.checkpoint_every,
        tracking=tracking,
        tensorboard=tensorboard,
        progress=progress,
    )


def _analysis(focus: Any) -> tuple[Any, str | None]:
    if isinstance(focus, LyapunovAnalysis):
        return focus, None
    return load_analysis(focus), str(focus)


def _check_same_scenario(analysis: Scenario, agent: Scenario, where: str | None) -> None:
    if analysis != agent:  # scenarios compare by content
        problem = f"analyzes scenario '{analysis.name}', not the agent's scenario '{agent.name}'"
        raise PresetError(located(where or "--focus", "scenario", problem))

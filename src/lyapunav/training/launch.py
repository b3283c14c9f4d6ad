"""Starting and continuing training runs: :func:`train` a population from scratch,
:func:`train_from` a trained agent, :func:`resume` a run from its checkpoint.

These take the run's start sampler and between-chunks hooks as they are given
(:mod:`lyapunav.training.starts`, :mod:`lyapunav.training.hooks`); the forms that the package
offers its users, with the stability tracking on and focused starts, build them
(:mod:`lyapunav.guided.runs`). Everything is validated before anything is written. A folder
whose run never got its first checkpoint holds nothing to continue: :func:`resume` and
:func:`train` into it start the run afresh (:class:`~lyapunav.training.logs.RunWarning`).
Resuming repairs a progress.csv whose lines a kill cut short or damaged.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lyapunav.agent import Agent, load_agent
from lyapunav.errors import CheckpointError, LyapunavError, OutputError, PresetError, located
from lyapunav.files import read_document, require_empty_folder, writing
from lyapunav.networks import reads_heading
from lyapunav.scenario import Scenario
from lyapunav.training.checkpoints import CHECKPOINT_DIR, FORMAT_VERSION, checkpoint_folder
from lyapunav.training.ddpg import preset_networks
from lyapunav.training.hooks import ChunkHook
from lyapunav.training.logs import ProgressLogs, RunWarning
from lyapunav.training.presets import DEFAULT_PRESET, Preset
from lyapunav.training.replay import TRANSITION_WIDTH
from lyapunav.training.run import (
    RUN_ENTRIES,
    RUN_FILE,
    RUN_FORMAT,
    ProgressCallback,
    TrainingRun,
    TrainResult,
)
from lyapunav.training.starts import StartSampler

#: Preset fields that may change when a run is resumed: the limits, to train longer.
RESUMABLE_FIELDS = ("training.max_episodes", "training.max_total_steps")
DEFAULT_CHUNK_STEPS = 1000
DEFAULT_CHECKPOINT_EVERY = 100
#: Rebuilds a run's start sampler and hooks from its run.json (the layer that chose them knows
#: their entries); the default: the scenario's start distribution and no hook.
RunSetup = Callable[[dict[str, Any]], tuple[StartSampler, Sequence[ChunkHook]]]


def no_setup(config: dict[str, Any]) -> tuple[StartSampler, Sequence[ChunkHook]]:
    """The scenario's start distribution and no hook, whatever run.json says."""
    del config
    return StartSampler(), ()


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
    starts: StartSampler | None = None,
    hooks: Sequence[ChunkHook] = (),
    tensorboard: bool = True,
    progress: ProgressCallback | None = None,
) -> TrainResult:
    """Train ``seeds`` independent agents (or one per seed of a list) and save each of them.

    ``preset``: a :class:`~lyapunav.training.presets.Preset`, ``"paper"``, ``"tuned"``, ``"wide"``,
    ``"direction"`` or a TOML file; ``overrides``: dotted preset keys
    (``{"actor.learn_rate": 1e-3}``); ``starts``: where episodes start (default: the scenario's
    start distribution); ``hooks``: called between chunks. ``out`` must not exist or be empty (or
    hold a run stopped before its first checkpoint, which starts afresh). The preset's
    ``training.max_total_steps = 0`` means no step limit; the other limits are at least 1.
    Returns where the agents are.
    """
    resolved = _preset(preset, overrides)
    run = TrainingRun(
        Path(out),
        resolved,
        Scenario.resolve(scenario),
        resolve_seeds(seeds, seed),
        chunk_steps,
        checkpoint_every,
        starts,
        hooks,
    )
    _check_options(run.seeds, chunk_steps, checkpoint_every)
    check_memory(len(run.seeds), run.preset)
    _fresh_folder(run.run_dir)
    run.begin(run.init_population())
    return _start(run, tensorboard, progress)


def train_from(
    agent: Agent | str | Path,
    *,
    out: str | Path,
    preset: Preset | str | Path | None = None,
    overrides: dict[str, Any] | None = None,
    seeds: int | Sequence[int] = 1,
    seed: int = 0,
    chunk_steps: int = DEFAULT_CHUNK_STEPS,
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY,
    starts: StartSampler | None = None,
    hooks: Sequence[ChunkHook] = (),
    origin: dict[str, Any] | None = None,
    members: Mapping[int, Mapping[str, Any]] | None = None,
    tensorboard: bool = True,
    progress: ProgressCallback | None = None,
) -> TrainResult:
    """Continue training a trained agent, on its scenario, with its preset (or ``preset``).

    Every seed's agent starts from the agent's actor and critic (targets equal to them, fresh Adam
    states, an empty replay buffer, the preset's initial noise). run.json and the saved agents
    record the agent (``initial_agent``), then the entries of ``origin`` (what the caller
    derived the start sampler from, say). ``members``: per seed, overrides of the fields that
    may differ between the seeds of one program (:data:`~lyapunav.training.run.MEMBER_KEYS`:
    the trust region's weight, where the noise starts), recorded in run.json.
    """
    agent = agent if isinstance(agent, Agent) else load_agent(agent)
    source = agent.path / "agent.json" if agent.path else "--from"
    if preset is None:
        if "preset" not in agent.metadata:
            problem = "has no training preset; give one (--preset)"
            raise PresetError(located(source, "preset", problem))
        preset = Preset.from_dict(agent.metadata["preset"], source=f"{source}: preset")
    resolved = _preset(preset, overrides)
    run = TrainingRun(
        Path(out),
        resolved,
        agent.scenario,
        resolve_seeds(seeds, seed),
        chunk_steps,
        checkpoint_every,
        starts,
        hooks,
        {"initial_agent": _agent_origin(agent), **(origin or {})},
        members,
    )
    check_networks_fit(agent, resolved, source)
    _check_options(run.seeds, chunk_steps, checkpoint_every)
    check_memory(len(run.seeds), run.preset)
    _fresh_folder(run.run_dir)
    state = run.init_population()
    run.begin(run.trainer.start_from(state, agent.actor_params, agent.critic_params), True)
    return _start(run, tensorboard, progress)


def _start(run: TrainingRun, tensorboard: bool, progress: ProgressCallback | None) -> TrainResult:
    """Write checkpoint 0 (the state before training), then run.json, then train: a folder with
    run.json can always be resumed, and gives the weights of a run that was never stopped.
    A setup that cannot be written (a full disk, a read-only folder) leaves nothing behind."""
    created = not run.run_dir.exists()
    try:
        with writing(run.run_dir):
            run.run_dir.mkdir(parents=True, exist_ok=True)
        run.save_checkpoint()
        run.write_config()
    except (OSError, OutputError):
        with contextlib.suppress(OSError):
            _clear_run(run.run_dir)
            if created:
                run.run_dir.rmdir()
        raise
    return _train(run, run.logs(tensorboard), progress)


def resume(
    run_dir: str | Path,
    *,
    overrides: dict[str, Any] | None = None,
    setup: RunSetup = no_setup,
    tensorboard: bool = True,
    progress: ProgressCallback | None = None,
) -> TrainResult:
    """Continue a run from its checkpoint; ``overrides`` may raise the limits only
    (:data:`RESUMABLE_FIELDS`); ``setup`` rebuilds its start sampler and hooks.

    A run that stopped before its first checkpoint (only earlier versions leave one: a run
    writes its checkpoint 0 before run.json) has nothing to continue: it starts afresh from its
    run.json (:func:`restart`).
    """
    run = open_run(Path(run_dir), overrides, setup)
    if checkpoint_folder(run.run_dir) is None:
        return restart(run, tensorboard, progress)
    return continue_run(run, tensorboard, progress)


def open_run(
    run_dir: Path, overrides: dict[str, Any] | None, setup: RunSetup = no_setup
) -> TrainingRun:
    """The run of a folder's run.json, its limits raised by ``overrides``; no state yet.

    The entries of run.json that are neither the run's own nor a hook's settings say where the
    run came from and are kept as they are (:attr:`TrainingRun.origin`).
    """
    missing = "missing"
    if (run_dir / CHECKPOINT_DIR).exists():
        missing = "missing (its setup was cut short, nothing was trained: train into it again)"
    config = read_document(
        run_dir / RUN_FILE, RUN_FORMAT, {FORMAT_VERSION}, CheckpointError, missing
    )
    try:
        preset = Preset.from_dict(config["preset"], source=f"{run_dir / RUN_FILE}: preset")
        scenario = Scenario.from_dict(config["scenario"], source=f"{run_dir / RUN_FILE}: scenario")
        seeds, chunk_steps = config["seeds"], int(config["chunk_steps"])
        checkpoint_every = int(config["checkpoint_every"])
        members = {int(seed): dict(given) for seed, given in config.get("members", {}).items()}
        starts, hooks = setup(config)
        settings = {key for hook in hooks for key in hook.settings()}
        origin = {
            key: value
            for key, value in config.items()
            if key not in RUN_ENTRIES and key not in settings
        }
    except (KeyError, TypeError, ValueError, LyapunavError) as exc:
        problem = f"invalid run configuration ({exc})"
        raise CheckpointError(located(run_dir / RUN_FILE, None, problem)) from None
    for key in overrides or {}:
        if key not in RESUMABLE_FIELDS:
            problem = f"cannot change when resuming (only {', '.join(RESUMABLE_FIELDS)})"
            raise PresetError(located("--resume", key, problem))
    if overrides:
        preset = preset.with_overrides(overrides)
    return TrainingRun(
        run_dir,
        preset,
        scenario,
        seeds,
        chunk_steps,
        checkpoint_every,
        starts,
        hooks,
        origin,
        members,
    )


def continue_run(
    run: TrainingRun, tensorboard: bool = True, progress: ProgressCallback | None = None
) -> TrainResult:
    """Load a run's checkpoint and train on to its limits; the logs continue from it."""
    run.load_checkpoint()
    run.write_config()
    record = run.state.record
    # at checkpoint 0 nothing was trained: every row of the logs is written again
    episodes = np.asarray(record.episodes) if run.chunks else np.full(len(run.seeds), -1)
    logs = run.logs(
        tensorboard,
        resume_steps=np.asarray(record.total_steps).tolist(),
        episodes=episodes.tolist(),
    )
    return _train(run, logs, progress)


def restart(
    run: TrainingRun, tensorboard: bool = True, progress: ProgressCallback | None = None
) -> TrainResult:
    """Train a never-checkpointed run afresh from its configuration, in its folder, with its
    start sampler and hooks (a continued run: from the agent it continued, unchanged since)."""
    options = {
        "out": run.run_dir,
        "preset": run.preset,
        "seeds": run.seeds,
        "chunk_steps": run.chunk_steps,
        "checkpoint_every": run.checkpoint_every,
        "starts": run.starts,
        "hooks": run.hooks,
        "tensorboard": tensorboard,
        "progress": progress,
    }
    if "initial_agent" not in run.origin:
        return train(scenario=run.scenario, **options)
    origin = {key: value for key, value in run.origin.items() if key != "initial_agent"}
    return train_from(initial_agent(run), origin=origin, members=run.members, **options)


def physical_memory() -> int | None:
    """This machine's memory in bytes, where the operating system says (None elsewhere)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def check_memory(seeds: int, preset: Preset, memory: int | None = None) -> None:
    """Refuse a population whose replay buffers (Table 3's experience buffer, float32 rows of
    :data:`~lyapunav.training.replay.TRANSITION_WIDTH`) would not fit in memory: the state is
    held on the device, copied to the host and serialized while a checkpoint is written, three
    copies."""
    memory = physical_memory() if memory is None else memory
    length = preset.agent.experience_buffer_length
    buffers = seeds * length * TRANSITION_WIDTH * 4
    if memory is not None and 3 * buffers > memory:
        problem = (
            f"{seeds:,} agents with agent.experience_buffer_length = {length:,} need about "
            f"{3 * buffers / 2**30:.1f} GiB ({buffers / 2**30:.1f} GiB of replay buffers, held "
            f"three times while a checkpoint is written), more than this machine's "
            f"{memory / 2**30:.1f} GiB; train fewer seeds at once or set a shorter buffer"
        )
        raise PresetError(located("--seeds", None, problem))


def _check_options(seeds: Sequence[int], chunk_steps: int, checkpoint_every: int) -> None:
    if len(seeds) < 1:
        raise PresetError(located("--seeds", None, "must be at least 1"))
    if len(set(seeds)) != len(seeds):
        raise PresetError(located("--seed", None, "seeds must be distinct"))
    if any(seed < 0 or seed >= 2**32 for seed in seeds):
        raise PresetError(located("--seed", None, "must be in 0 .. 2**32 - 1"))
    if chunk_steps < 1:
        raise PresetError(located("--chunk-steps", None, f"must be at least 1 (got {chunk_steps})"))
    if checkpoint_every < 0:
        problem = f"must be 0 (never) or more (got {checkpoint_every})"
        raise PresetError(located("--checkpoint-every", None, problem))


def _fresh_folder(out: Path) -> None:
    """Refuse an ``out`` that holds anything, except a run whose setup never completed (run.json
    or its first checkpoint missing: nothing to continue), which is cleared to start afresh."""
    if _never_checkpointed(out):
        problem = "the run there stopped before its first checkpoint (nothing to continue)"
        warnings.warn(f"{out}: {problem}; it starts afresh", RunWarning, stacklevel=3)
        _clear_run(out)
        return
    if (out / RUN_FILE).exists():
        problem = "holds a training run; continue it with --resume, or choose an empty --out"
    else:
        problem = "already exists and is not empty (choose an empty --out)"
    require_empty_folder(out, PresetError, problem)


def _run_entries(out: Path) -> list[Path] | None:
    """What a run writes in ``out``, or None if ``out`` holds anything else (or nothing)."""
    entries = list(out.iterdir()) if out.is_dir() else []
    ours = [
        entry
        for entry in entries
        if entry.name in (RUN_FILE, CHECKPOINT_DIR)
        or entry.name.startswith(f".{RUN_FILE}.")  # left by a write that a kill cut short
        or (entry.name.startswith("seed-") and entry.is_dir())
    ]
    return ours if entries and len(ours) == len(entries) else None


def _never_checkpointed(out: Path) -> bool:
    if _run_entries(out) is None:
        return False
    try:
        complete = (out / RUN_FILE).exists() and checkpoint_folder(out) is not None
    except CheckpointError:  # a damaged pointer: resume names it
        complete = True
    return not complete


def _clear_run(out: Path) -> None:
    for entry in _run_entries(out) or []:
        if entry.is_dir():
            shutil.rmtree(entry)
        else:
            entry.unlink()


def resolve_seeds(seeds: int | Sequence[int], seed: int = 0) -> list[int]:
    """``seeds`` agents numbered from ``seed``, or an explicit list of seeds."""
    if isinstance(seeds, int):
        if seeds < 1:
            raise PresetError(located("--seeds", None, f"must be at least 1 (got {seeds})"))
        return list(range(seed, seed + seeds))
    return [int(value) for value in seeds]


def check_networks_fit(agent: Agent, preset: Preset, source: object) -> None:
    """A preset can continue an agent only if it trains the agent's networks (input scaling,
    layer sizes, action encoding) on the agent's scenario."""
    if preset_networks(preset, agent.scenario) != agent.networks:
        problem = (
            "the agent's networks (input scaling, layer sizes) differ from the preset's "
            "(inputs.observation_scaling, actor/critic.hidden_units)"
        )
        raise PresetError(located(source, "networks", problem))
    if preset.inputs.heading == "ignored" and reads_heading(
        agent.actor_params, agent.critic_params
    ):
        problem = (
            "inputs.heading = ignored, but the agent reads the heading (train it so from the start)"
        )
        raise PresetError(located(source, "networks", problem))


def _preset(preset: Preset | str | Path | None, overrides: dict[str, Any] | None) -> Preset:
    resolved = Preset.resolve(preset)
    if overrides:
        resolved = resolved.with_overrides(overrides)
    resolved.warn()
    return resolved


def _agent_origin(agent: Agent) -> dict[str, Any]:
    weights = agent.metadata.get("weights", {})
    return {
        "path": None if agent.path is None else str(agent.path),
        "sha256": weights.get("sha256") if isinstance(weights, dict) else None,
        "seed": agent.metadata.get("seed"),
        "steps": agent.metadata.get("steps"),
    }


def initial_agent(run: TrainingRun) -> Agent:
    """The agent a never-checkpointed :func:`train_from` run started from, as it was."""
    origin = run.origin["initial_agent"]
    stopped = "stopped before its first checkpoint"
    if not origin.get("path"):
        raise CheckpointError(located(run.run_dir, None, f"{stopped}; train it again (--from)"))
    agent = load_agent(origin["path"])
    if agent.metadata.get("weights", {}).get("sha256") != origin.get("sha256"):
        problem = f"{stopped}, and the agent it continues has changed since: {origin['path']}"
        raise CheckpointError(located(run.run_dir, None, problem))
    return agent


def _train(run: TrainingRun, logs: ProgressLogs, progress: ProgressCallback | None) -> TrainResult:
    logs.open()
    try:
        run.loop(logs, progress)
    finally:
        logs.close()
    return TrainResult(run.run_dir, run.status())

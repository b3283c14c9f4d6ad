"""A training run: its folder, its trainer and population state, and the loop that trains it
chunk by chunk.

A run trains a population of independent DDPG agents (:mod:`lyapunav.training.ddpg`), one per
seed, in one compiled program. Python runs only between chunks of ``chunk_steps`` agent steps: it
writes the logs, calls the run's hooks (:mod:`lyapunav.training.hooks`), shows progress and writes
checkpoints. A run folder::

    <out>/
      run.json                  the resolved configuration: preset (overrides applied), scenario,
                                seeds, chunking, the hooks' settings, where a continued run came
                                from, package versions
      checkpoint/               the current checkpoint (lyapunav.training.checkpoints)
      seed-<k>/
        progress.csv            one row per finished training episode (lyapunav.training.logs)
        tensorboard/            TensorBoard event files
        last/agent.json, last/agent.safetensors    the agent at the end (what MATLAB returns)
        best/agent.json, best/agent.safetensors    the agent at the best moving-average return
        ...                                        the agents the hooks save

Checkpoints are written before training (checkpoint 0, before run.json, so that every run folder
with a run.json can be resumed), every ``checkpoint_every`` episodes, at the end, and on Ctrl-C or
SIGTERM (after the running chunk, then :class:`TrainingInterrupted` is raised). Resuming from a
checkpoint with the same chunking gives the same weights as a run that was never interrupted.
"""

from __future__ import annotations

import contextlib
import datetime
import functools
import json
import math
import signal
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import numpy as np

from lyapunav.agent import Agent, load_agent, package_versions, save_agent
from lyapunav.errors import PresetError, located
from lyapunav.files import atomic_write, to_json
from lyapunav.scenario import Scenario
from lyapunav.training.checkpoints import FORMAT_VERSION, read_checkpoint, write_checkpoint
from lyapunav.training.ddpg import DDPG, TrainState
from lyapunav.training.hooks import ChunkHook, LogEntry
from lyapunav.training.logs import ProgressLogs, host_logs
from lyapunav.training.population import member
from lyapunav.training.presets import Preset
from lyapunav.training.record import (
    MEMBER_FIELDS,
    STOP_REASONS,
    MemberSettings,
    limits_of,
    member_settings_of,
    stop_reason,
)
from lyapunav.training.starts import StartDraw, StartSampler

RUN_FORMAT = "lyapunav-run"
RUN_FILE = "run.json"
#: The entries of run.json that the run itself writes; the others are the hooks' settings and
#: where a continued run came from (:attr:`TrainingRun.origin`).
RUN_ENTRIES = (
    "format",
    "format_version",
    "preset",
    "scenario",
    "seeds",
    "chunk_steps",
    "checkpoint_every",
    "members",
    "versions",
)
#: The agents the trainer saves per seed: at the end, at the best moving average.
TRAINED_KINDS = ("last", "best")
#: The signals that stop a run after its running chunk, with a checkpoint.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: Preset fields that are data in the state (:class:`lyapunav.training.record.Limits`), not part
#: of the compiled program.
LIMIT_FIELDS = ("max_episodes", "max_total_steps", "stop_training_value")
#: The preset fields that may differ between the seeds of one run (run.json's ``members``):
#: those held as data (:class:`~lyapunav.training.record.MemberSettings`).
MEMBER_KEYS = tuple(".".join(path) for path in MEMBER_FIELDS)


def member_presets(
    preset: Preset, seeds: Sequence[int], members: Mapping[int, Mapping[str, Any]]
) -> dict[int, Preset]:
    """Each seed's preset: ``preset`` with that seed's entry of ``members`` (overrides of
    :data:`MEMBER_KEYS` only) applied."""
    presets = {}
    for seed in members:
        if seed not in seeds:
            problem = f"seed {seed} is not one of the run's seeds {list(seeds)}"
            raise PresetError(located("members", None, problem))
        for key in members[seed]:
            if key not in MEMBER_KEYS:
                problem = f"only {', '.join(MEMBER_KEYS)} may differ between seeds"
                raise PresetError(located(f"members: seed {seed}", key, problem))
    for seed in seeds:
        given = members.get(seed)
        presets[seed] = preset.with_overrides(dict(given)) if given else preset
    return presets


class TrainingInterrupted(KeyboardInterrupt):
    """Training stopped on Ctrl-C or SIGTERM after writing a checkpoint; ``run_dir`` can be
    resumed. ``exit_status``: the shell's convention, 128 + the signal (130 and 143)."""

    def __init__(self, run_dir: Path, signum: int = signal.SIGINT):
        self.signal = signal.Signals(signum)
        super().__init__(f"interrupted by {self.signal.name}; checkpoint written to {run_dir}")
        self.run_dir = run_dir
        self.exit_status = 128 + int(signum)


# -- what the host sees between chunks ------------------------------------------------------


@dataclass(frozen=True)
class AgentStatus:
    """One agent's counters after a chunk, and what the run's hooks report of it (``notes``)."""

    seed: int
    episodes: int
    total_steps: int
    average_return: float
    best_average_return: float
    sigma: float
    stop_reason: str
    notes: Mapping[str, Any] = field(default_factory=dict)

    @property
    def training(self) -> bool:
        return self.stop_reason == STOP_REASONS[0]


@dataclass(frozen=True)
class Progress:
    """What a progress display gets after every chunk."""

    agents: tuple[AgentStatus, ...]
    max_episodes: int
    steps_per_second: float  # agent steps per second, summed over the population
    elapsed: float  # seconds of training in this process and the ones it resumed
    eta: float  # seconds until every agent reaches its episode or step limit (upper bound)

    @property
    def done(self) -> bool:
        return not any(agent.training for agent in self.agents)


@dataclass(frozen=True)
class TrainResult:
    """The outcome of a training run: where its agents are, and their counters."""

    run_dir: Path
    agents: tuple[AgentStatus, ...]

    def agent_dir(self, seed: int, kind: str = "last") -> Path:
        return self.run_dir / f"seed-{seed}" / kind

    def load(self, seed: int | None = None, kind: str = "last") -> Agent:
        return load_agent(self.agent_dir(self.agents[0].seed if seed is None else seed, kind))


ProgressCallback = Callable[[Progress], None]


def trainer_for(
    preset: Preset, scenario: Scenario, starts: StartDraw, trust_region: bool = False
) -> DDPG:
    """A trainer per configuration, kept, so that its compiled chunks are reused in a process.

    Runs that differ only in their limits and their member settings (:data:`MEMBER_FIELDS`: the
    trust region's weight, where the noise starts) share one; the run sets its own in the state.
    The program has the trust region's term when ``trust_region`` or the preset's weight is > 0.
    """
    program = preset.to_dict()
    for name in LIMIT_FIELDS:
        del program["training"][name]
    for *parents, name in MEMBER_FIELDS:
        table = program
        for parent in parents:
            table = table[parent]
        del table[name]
    program["trust_region"] = trust_region or preset.agent.anchor_weight > 0
    return _cached_trainer(
        json.dumps(program, sort_keys=True), json.dumps(scenario.to_dict()), starts
    )


@functools.lru_cache(maxsize=8)
def _cached_trainer(program_json: str, scenario_json: str, starts: StartDraw) -> DDPG:
    scenario = Scenario.from_dict(json.loads(scenario_json))
    program = json.loads(program_json)
    trust_region = program.pop("trust_region")
    preset = Preset.from_dict(program)  # the member settings' defaults: the state holds them
    return DDPG(preset, scenario, starts, trust_region)


# -- the run ------------------------------------------------------------------------------------


class TrainingRun:
    """A run folder with its trainer and population state; :meth:`loop` trains it.

    ``starts``: where episodes start (default: the scenario's start distribution); ``hooks``:
    called between chunks; ``origin``: entries of run.json and of the agents' metadata that say
    where a continued run came from (the agent it continues, ...).
    """

    def __init__(
        self,
        run_dir: Path,
        preset: Preset,
        scenario: Scenario,
        seeds: Sequence[int],
        chunk_steps: int,
        checkpoint_every: int,
        starts: StartSampler | None = None,
        hooks: Sequence[ChunkHook] = (),
        origin: dict[str, Any] | None = None,
        members: Mapping[int, Mapping[str, Any]] | None = None,
    ):
        self.run_dir = run_dir
        self.preset = preset
        #: per seed, the overrides of :data:`MEMBER_KEYS` that its agent trains with
        self.members = {int(seed): dict(given) for seed, given in (members or {}).items()}
        self.scenario = scenario
        self.seeds = [int(seed) for seed in seeds]
        self.chunk_steps = int(chunk_steps)
        self.checkpoint_every = int(checkpoint_every)
        self.starts = StartSampler() if starts is None else starts
        self.hooks = tuple(hooks)
        self.origin = origin or {}
        self.presets = member_presets(preset, self.seeds, self.members)
        #: a run that continues an agent has the trust region's term, with its weight as data
        #: (0 without one): the anchored and the free agents of an improve round share one
        #: program, and one run
        anchored = any(one.agent.anchor_weight > 0 for one in self.presets.values())
        continues = "initial_agent" in self.origin or anchored
        self.trainer = trainer_for(preset, scenario, self.starts.draw, continues)
        self.state: TrainState | None = None
        self.chunks = 0
        self.elapsed = 0.0
        self._interrupted = 0  # the number of the first stopping signal received

    # -- configuration ------------------------------------------------------------------------
    def config(self) -> dict[str, Any]:
        settings = {key: value for hook in self.hooks for key, value in hook.settings().items()}
        return {
            "format": RUN_FORMAT,
            "format_version": FORMAT_VERSION,
            "preset": self.preset.to_dict(),
            "scenario": self.scenario.to_dict(),
            "seeds": self.seeds,
            "chunk_steps": self.chunk_steps,
            "checkpoint_every": self.checkpoint_every,
            **(
                {"members": {str(seed): self.members[seed] for seed in self.members}}
                if self.members
                else {}
            ),
            **settings,
            **self.origin,
            "versions": package_versions(),
        }

    def write_config(self) -> None:
        atomic_write(self.run_dir / RUN_FILE, to_json(self.config()))

    def logs(
        self,
        tensorboard: bool,
        resume_steps: Sequence[int] | None = None,
        episodes: Sequence[int] | None = None,
    ) -> ProgressLogs:
        """The run's progress logs, with the hooks' columns (a resumed run: where it goes on,
        :class:`~lyapunav.training.logs.ProgressLogs`)."""
        columns = [hook.columns for hook in self.hooks]
        window = self.presets[self.seeds[0]].training.score_averaging_window_length
        return ProgressLogs(
            self.run_dir, self.seeds, tensorboard, columns, resume_steps, episodes, window
        )

    # -- state --------------------------------------------------------------------------------
    def init_population(self) -> TrainState:
        """Fresh agents for the run's seeds, with its start sampler and member settings."""
        return self.trainer.init_population(self.seeds, self.starts.state, self.member_settings())

    def member_settings(self) -> MemberSettings:
        """Each seed's :class:`~lyapunav.training.record.MemberSettings`, stacked."""
        settings = [member_settings_of(self.presets[seed].agent) for seed in self.seeds]
        return jax.tree_util.tree_map(lambda *leaves: jax.numpy.stack(leaves), *settings)

    def begin(self, state: TrainState, continues_agent: bool = False) -> None:
        """Set a new run's state: the preset's limits, then what the hooks ask of it."""
        state = self.with_preset_limits(state)
        for hook in self.hooks:
            state = hook.begin(state, continues_agent)
        self.state = state

    def with_preset_limits(self, state: TrainState) -> TrainState:
        """The preset's limits (raised on resume; agents stopped by a limit may train again) and
        member settings."""
        limits = jax.vmap(lambda _: limits_of(self.preset.training))(state.record.episodes)
        settings = self.member_settings()
        record = state.record
        limited = (record.stop_reason == 2) | (record.stop_reason == 3)
        fresh = jax.vmap(stop_reason)(
            record.episodes, record.total_steps, jax.numpy.zeros_like(limited), limits
        )
        reason = jax.numpy.where(limited, fresh, record.stop_reason)
        return state._replace(
            record=record._replace(stop_reason=reason), limits=limits, member=settings
        )

    # -- checkpoints --------------------------------------------------------------------------
    def save_checkpoint(self) -> None:
        """A new checkpoint of the state, the run's counters and what the hooks hold."""
        entries = {
            "chunks": self.chunks,
            "elapsed_seconds": self.elapsed,
            "episodes": np.asarray(self.state.record.episodes).tolist(),
            "total_steps": np.asarray(self.state.record.total_steps).tolist(),
        }
        for hook in self.hooks:
            entries.update(hook.checkpoint(self.seeds))
        entries["written"] = _now()
        write_checkpoint(self.run_dir, self.state, entries)

    def load_checkpoint(self) -> None:
        """Load the current checkpoint; it must exist, match its checksum and this run."""
        template = jax.eval_shape(self.init_population)
        state, document, source = read_checkpoint(self.run_dir, template)
        self.state = self.with_preset_limits(state)
        self.chunks = int(document.get("chunks", 0))
        self.elapsed = float(document.get("elapsed_seconds", 0.0))
        for hook in self.hooks:
            hook.restore(document, self.seeds, source)

    # -- agents -------------------------------------------------------------------------------
    def save_agents(self) -> None:
        state = self.state
        record = jax.tree_util.tree_map(np.asarray, state.record)
        for index, seed in enumerate(self.seeds):
            folder = self.run_dir / f"seed-{seed}"
            metadata = self._agent_metadata(record, index, seed)
            actor = member(state.learner.actor, index)
            critic = member(state.learner.critic, index)
            save_agent(folder / "last", actor, critic, {**metadata, "kind": "last"})
            if np.isfinite(record.best_average_return[index]):
                actor = member(state.best_actor, index)
                critic = member(state.best_critic, index)
            save_agent(folder / "best", actor, critic, {**metadata, "kind": "best"})
            for hook in self.hooks:
                hook.save_agents(state, index, folder, metadata)

    def _agent_metadata(self, record, index: int, seed: int) -> dict[str, Any]:
        return {
            "scenario": self.scenario,
            "networks": self.trainer.networks,
            "preset": self.presets[seed].to_dict(),
            "seed": seed,
            "episodes": int(record.episodes[index]),
            "steps": int(record.total_steps[index]),
            "gradient_steps": int(record.gradient_steps[index]),
            "final_average_return": float(record.average_return[index]),
            "best_average_return": float(record.best_average_return[index]),
            "stop_reason": STOP_REASONS[int(record.stop_reason[index])],
            "run": str(self.run_dir),
            **self.origin,
        }

    # -- the loop -----------------------------------------------------------------------------
    def status(self) -> tuple[AgentStatus, ...]:
        record = jax.tree_util.tree_map(np.asarray, self.state.record)
        sigma = np.asarray(self.state.noise.sigma)
        return tuple(
            AgentStatus(
                seed=seed,
                episodes=int(record.episodes[i]),
                total_steps=int(record.total_steps[i]),
                average_return=float(record.average_return[i]),
                best_average_return=float(record.best_average_return[i]),
                sigma=float(sigma[i]),
                stop_reason=STOP_REASONS[int(record.stop_reason[i])],
                notes={key: note for hook in self.hooks for key, note in hook.notes(i).items()},
            )
            for i, seed in enumerate(self.seeds)
        )

    def _eta(self, agents: tuple[AgentStatus, ...], steps_per_second: float) -> float:
        training = self.preset.training
        remaining = []
        for agent in agents:
            if not agent.training:
                continue
            per_episode = agent.total_steps / max(agent.episodes, 1)
            left = (training.max_episodes - agent.episodes) * max(per_episode, 1.0)
            if training.max_total_steps:
                left = min(left, training.max_total_steps - agent.total_steps)
            remaining.append(left)
        per_agent = steps_per_second / max(len(self.seeds), 1)
        return max(remaining, default=0.0) / per_agent if per_agent > 0 else math.inf

    def _progress(self, steps_per_second: float) -> Progress:
        agents = self.status()
        return Progress(
            agents=agents,
            max_episodes=self.preset.training.max_episodes,
            steps_per_second=steps_per_second,
            elapsed=self.elapsed,
            eta=self._eta(agents, steps_per_second),
        )

    def _all_stopped(self) -> bool:
        return bool(np.all(np.asarray(self.state.record.stop_reason) != 0))

    def call_hooks(self) -> list[dict[int, LogEntry]]:
        """Each hook between chunks, in order; what each of them logs, per member index."""
        found = []
        for hook in self.hooks:
            self.state, entries = hook.after_chunk(self.state, self.trainer)
            found.append(entries)
        return found

    def loop(self, logs: ProgressLogs, progress: ProgressCallback | None = None) -> None:
        """Train chunk by chunk until every agent has stopped; checkpoint as configured."""
        last_checkpoint = int(np.max(np.asarray(self.state.record.episodes)))
        logs.write_start(self.call_hooks(), self.elapsed)  # a continued agent, before training
        if progress:
            progress(self._progress(0.0))
        with self._interrupt_flag():
            while not self._all_stopped():
                started = time.perf_counter()
                totals = np.array(self.state.record.total_steps)  # a copy: run donates the state
                self.state, log = self.trainer.run(self.state, self.chunk_steps)
                host = host_logs(log, np.asarray(self.state.record.episodes))
                seconds = time.perf_counter() - started
                found = self.call_hooks()
                self.elapsed += seconds
                self.chunks += 1
                logs.write(host, totals, self.elapsed, found)
                done_steps = float(host["active"].sum())
                if progress:
                    progress(self._progress(done_steps / seconds if seconds > 0 else 0.0))
                episodes = int(np.max(np.asarray(self.state.record.episodes)))
                if self._interrupted:
                    self.save()
                    raise TrainingInterrupted(self.run_dir, self._interrupted)
                if self.checkpoint_every and episodes - last_checkpoint >= self.checkpoint_every:
                    self.save()
                    last_checkpoint = episodes
            self.save()  # a signal during the last save lets it finish

    def save(self) -> None:
        """The checkpoint and the agents of every seed."""
        self.save_checkpoint()
        self.save_agents()

    @contextlib.contextmanager
    def _interrupt_flag(self) -> Iterator[None]:
        """The first Ctrl-C or SIGTERM (what a cluster scheduler sends before preempting a job)
        finishes the chunk and checkpoints; a second one aborts at once."""

        def handler(signum, frame):
            if self._interrupted:
                raise KeyboardInterrupt
            self._interrupted = signum

        try:
            previous = {number: signal.signal(number, handler) for number in STOP_SIGNALS}
        except ValueError:  # not in the main thread: no graceful stop
            yield
            return
        try:
            yield
        finally:
            for number, handler_before in previous.items():
                signal.signal(number, handler_before)


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")

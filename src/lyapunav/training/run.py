"""Training runs: the run folder, progress logs, checkpoints, resuming and the saved agents.

:func:`train` trains a population of independent DDPG agents (:mod:`lyapunav.training.ddpg`), one
per
seed, in one compiled program, and :func:`resume` continues a run from its checkpoint. Python runs
only between chunks of ``chunk_steps`` agent steps: it writes the logs, shows progress and writes
checkpoints.

A run folder::

    <out>/
      run.json                  the resolved configuration: preset (overrides applied), scenario,
                                seeds, chunking, package versions
      checkpoint/
        current                 the name of the current checkpoint folder, e.g. ``000007``
        000007/
          state.safetensors     everything needed to continue, every seed stacked: weights,
                                targets, Adam states, replay buffers, noise, episodes, PRNG keys,
                                counters, score windows, best weights
          state.json            format, version, checksum, chunks done, elapsed time
      seed-<k>/
        progress.csv            one row per finished training episode
        tensorboard/            TensorBoard event files (scalars as Stable-Baselines3 names them)
        last/agent.json, last/agent.safetensors    the agent at the end (what MATLAB returns)
        best/agent.json, best/agent.safetensors    the agent at the best moving-average return
        best-stable/agent.json, ...                the tracked agent with the fewest violating
                                                   starts (:mod:`lyapunav.guided.tracking`)

Every ``tracking.every`` episodes the stability of the agent is analyzed on a coarse grid and
logged to progress.csv and TensorBoard (:mod:`lyapunav.guided.tracking`). :func:`train_from`
continues a
trained agent, optionally with a share of the episodes started from the violation zones and the
collision starts of an analysis (:mod:`lyapunav.guided.focus`).

Checkpoints are written before training (checkpoint 0, before run.json, so that every run folder
with a run.json can be resumed), every ``checkpoint_every`` episodes, at the end, and on Ctrl-C or
SIGTERM (after the running chunk, then :class:`TrainingInterrupted` is raised). A checkpoint is a
new numbered folder, its two files flushed to the disk, the JSON (written last) holding the
checksum of the tensors; then ``current`` is replaced atomically to name it, and only then are the
older folders removed: a crash or a kill at any instant leaves a whole checkpoint, the previous
or the new one. A ``checkpoint/`` holding ``state.json`` itself (earlier versions) is read too.
Resuming from a checkpoint with the same chunking gives the same weights as a run that was never
interrupted; resuming repairs a progress.csv whose lines a kill cut short or damaged
(:class:`RunWarning`). A folder whose run never got its first checkpoint holds nothing to
continue: :func:`resume` and :func:`train` into it start the run afresh.
"""

from __future__ import annotations

import contextlib
import csv
import datetime
import functools
import hashlib
import json
import math
import os
import shutil
import signal
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import numpy as np
import safetensors.numpy

from lyapunav.agent import Agent, load_agent, package_versions, save_agent
from lyapunav.analysis.result import LyapunovAnalysis, load_analysis
from lyapunav.errors import CheckpointError, LyapunavError, OutputError, PresetError, located
from lyapunav.files import atomic_write, read_document, require_empty_folder, to_json, writing
from lyapunav.guided.focus import DEFAULT_SHARE, focus_from_analysis, no_focus
from lyapunav.guided.tracking import COLUMNS as STABILITY_COLUMNS
from lyapunav.guided.tracking import StabilityMetrics, TrackingSpec, arm, request_now, track
from lyapunav.scenario import Scenario
from lyapunav.training.ddpg import (
    DDPG,
    STOP_REASONS,
    TRANSITION_WIDTH,
    StepLog,
    TrainState,
    episode_end,
    limits_of,
    preset_networks,
    stop_reason,
)
from lyapunav.training.presets import Preset

RUN_FORMAT = "lyapunav-run"
CHECKPOINT_FORMAT = "lyapunav-checkpoint"
FORMAT_VERSION = 1
RUN_FILE = "run.json"
CHECKPOINT_DIR = "checkpoint"
#: The file in ``checkpoint/`` that names the current checkpoint folder.
CHECKPOINT_POINTER = "current"
STATE_TENSORS = "state.safetensors"
STATE_JSON = "state.json"
#: The agents saved per seed: at the end, at the best moving average, at the best stability.
AGENT_KINDS = ("last", "best", "best-stable")
PROGRESS_COLUMNS = (
    "episode",
    "total_steps",
    "episode_steps",
    "return",
    "average_return",
    "sigma",
    "outcome",
    "reached_goal",
    "wall_time",
    *STABILITY_COLUMNS,
)
#: Preset fields that may change when a run is resumed: the limits, to train longer.
RESUMABLE_FIELDS = ("training.max_episodes", "training.max_total_steps")
DEFAULT_CHUNK_STEPS = 1000
DEFAULT_CHECKPOINT_EVERY = 100
#: The signals that stop a run after its running chunk, with a checkpoint.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class TrainingInterrupted(KeyboardInterrupt):
    """Training stopped on Ctrl-C or SIGTERM after writing a checkpoint; ``run_dir`` can be
    resumed. ``exit_status``: the shell's convention, 128 + the signal (130 and 143)."""

    def __init__(self, run_dir: Path, signum: int = signal.SIGINT):
        self.signal = signal.Signals(signum)
        super().__init__(f"interrupted by {self.signal.name}; checkpoint written to {run_dir}")
        self.run_dir = run_dir
        self.exit_status = 128 + int(signum)


class RunWarning(UserWarning):
    """A run folder was repaired (damaged log lines dropped) or a never-checkpointed run was
    started afresh."""


# -- what the host sees between chunks ------------------------------------------------------


@dataclass(frozen=True)
class AgentStatus:
    """One agent's counters after a chunk."""

    seed: int
    episodes: int
    total_steps: int
    average_return: float
    best_average_return: float
    sigma: float
    stop_reason: str
    best_stable: StabilityMetrics | None = None  # the tracked metrics of best-stable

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
    """The outcome of :func:`train` or :func:`resume`."""

    run_dir: Path
    agents: tuple[AgentStatus, ...]

    def agent_dir(self, seed: int, kind: str = "last") -> Path:
        return self.run_dir / f"seed-{seed}" / kind

    def load(self, seed: int | None = None, kind: str = "last") -> Agent:

        return load_agent(self.agent_dir(self.agents[0].seed if seed is None else seed, kind))


ProgressCallback = Callable[[Progress], None]


# -- state <-> tensors --------------------------------------------------------------------------


def _named(tree: Any) -> list[tuple[str, Any]]:
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return [(jax.tree_util.keystr(path, simple=True, separator="/"), leaf) for path, leaf in leaves]


def state_tensors(state: TrainState) -> dict[str, np.ndarray]:
    """The population's state as named numpy arrays; the buffers trimmed to their filled rows."""
    tensors = {name: np.asarray(leaf) for name, leaf in _named(state)}
    filled = int(np.max(np.asarray(state.buffer.size)))
    tensors["buffer/data"] = np.ascontiguousarray(tensors["buffer/data"][:, :filled])
    return tensors


def restore_state(tensors: dict[str, np.ndarray], template: TrainState, source: Path) -> TrainState:
    """The inverse of :func:`state_tensors`, checked against a template of the expected shapes."""
    leaves = []
    for name, expected in _named(template):
        if name not in tensors:
            raise CheckpointError(located(source, None, f"tensor '{name}' missing"))
        array = tensors[name]
        if name == "buffer/data":
            capacity = expected.shape[1]
            if array.ndim != 3 or array.shape[1] > capacity:
                raise CheckpointError(located(source, None, f"tensor '{name}' too large"))
            padding = np.zeros((array.shape[0], capacity - array.shape[1], array.shape[2]))
            array = np.concatenate([array, padding.astype(array.dtype)], axis=1)
        if array.shape != expected.shape or array.dtype != expected.dtype:
            problem = (
                f"tensor '{name}' is {array.dtype}{list(array.shape)}, "
                f"expected {expected.dtype}{list(expected.shape)}"
            )
            raise CheckpointError(located(source, None, problem))
        leaves.append(jax.numpy.asarray(array))
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(template), leaves)


#: Limits are data in the state (:class:`lyapunav.training.ddpg.Limits`), not part of the program.
_LIMITS = ("max_episodes", "max_total_steps", "stop_training_value")


def _trainer(preset: Preset, scenario: Scenario, focused: bool = False) -> DDPG:
    """A trainer per configuration, kept, so that its compiled chunks are reused in a process.

    Runs that differ only in their limits share one; the run sets its own limits in the state.
    """
    program = preset.to_dict()
    for name in _LIMITS:
        del program["training"][name]
    return _cached_trainer(
        json.dumps(program, sort_keys=True), json.dumps(scenario.to_dict()), focused
    )


@functools.lru_cache(maxsize=8)
def _cached_trainer(program_json: str, scenario_json: str, focused: bool) -> DDPG:
    scenario = Scenario.from_dict(json.loads(scenario_json))
    return DDPG(Preset.from_dict(json.loads(program_json)), scenario, focused)


def _agent_params(tree: Any, index: int) -> Any:
    return jax.tree_util.tree_map(lambda leaf: leaf[index], tree)


# -- the run ------------------------------------------------------------------------------------


@dataclass
class _Logs:
    """Per-seed progress.csv and TensorBoard writers, appended between chunks."""

    run_dir: Path
    seeds: Sequence[int]
    tensorboard: bool
    resume_steps: Sequence[int] | None = None
    episodes: Sequence[int] | None = None
    _files: list = field(default_factory=list)
    _writers: list = field(default_factory=list)

    def open(self) -> None:
        for index, seed in enumerate(self.seeds):
            folder = self.run_dir / f"seed-{seed}"
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / "progress.csv"
            if self.episodes is not None:
                _truncate_csv(path, self.episodes[index])
            new = not path.exists()
            handle = path.open("a", newline="", encoding="utf-8")
            if new:
                csv.writer(handle).writerow(PROGRESS_COLUMNS)
            self._files.append(handle)
            if self.tensorboard:
                from tensorboardX import SummaryWriter

                purge = None if self.resume_steps is None else int(self.resume_steps[index])
                self._writers.append(
                    SummaryWriter(str(folder / "tensorboard"), purge_step=purge, flush_secs=30)
                )

    def write(
        self,
        logs: dict[str, np.ndarray],
        totals: np.ndarray,
        wall: float,
        stability: dict[int, StabilityMetrics] | None = None,
    ) -> None:
        """Rows and scalars for a chunk; ``totals`` are the step counters before it;
        ``stability``: the tracked metrics per member, on the row of their episode."""
        steps = np.cumsum(logs["active"], axis=0) + totals[None]
        stability = stability or {}
        for index in range(len(self.seeds)):
            rows = np.flatnonzero(logs["episode_done"][:, index])
            writer = csv.writer(self._files[index])
            tracked = stability.get(index)
            for row in rows:
                cells = _csv_row(logs, row, index, int(steps[row, index]), wall)
                if tracked is not None and int(logs["episodes"][row, index]) == tracked.episode:
                    cells[-len(STABILITY_COLUMNS) :] = tracked.cells()
                writer.writerow(cells)
            self._files[index].flush()
            if self._writers:
                _scalars(self._writers[index], logs, rows, index, steps)
                if tracked is not None:
                    _stability_scalars(self._writers[index], tracked)

    def write_start(self, stability: dict[int, StabilityMetrics], wall: float) -> None:
        """Episode 0: the tracked metrics of the agent a run continues, before any training."""
        for index, tracked in stability.items():
            cells = [0, tracked.total_steps, "", "", "", "", "", "", f"{wall:.2f}"]
            csv.writer(self._files[index]).writerow([*cells, *tracked.cells()])
            self._files[index].flush()
            if self._writers:
                _stability_scalars(self._writers[index], tracked)

    def close(self) -> None:
        for handle in self._files:
            handle.close()
        for writer in self._writers:
            writer.close()


def _truncate_csv(path: Path, episodes: int) -> None:
    """Keep the header and the rows up to episode ``episodes`` (rows after the checkpoint go).

    Lines that are not rows (blank, garbage, a row cut short by a kill) are dropped with a
    :class:`RunWarning` naming them; a damaged header is written anew.
    """
    if not path.exists():
        return
    lines = path.read_text("utf-8", errors="replace").splitlines()
    header = ",".join(PROGRESS_COLUMNS)
    if lines and lines[0].split(",", 1)[0] == PROGRESS_COLUMNS[0]:
        header, first = lines[0], 2
        lines = lines[1:]
    else:
        first = 1
    width = len(header.split(","))
    kept, damaged = [header], []
    for number, line in enumerate(lines, start=first):
        episode = _row_episode(line, width)
        if episode is None:
            damaged.append(number)
        elif episode <= episodes:
            kept.append(line)
    if damaged or first == 1:
        _warn_repaired(path, damaged, header_missing=first == 1)
    atomic_write(path, "".join(f"{line}\r\n" for line in kept))


def _warn_repaired(path: Path, damaged: list[int], header_missing: bool) -> None:
    problems = ["header missing, written anew"] if header_missing else []
    if damaged:
        shown = ", ".join(str(number) for number in damaged[:5]) + ", ..." * (len(damaged) > 5)
        lines = "line" if len(damaged) == 1 else "lines"
        problems.append(f"dropped {lines} {shown} (not a row: blank, garbage or cut short)")
    warnings.warn(f"{path}: repaired: {'; '.join(problems)}", RunWarning, stacklevel=3)


def _row_episode(line: str, width: int) -> int | None:
    """The episode of a progress.csv row, or None if the line is not a whole row."""
    cells = next(csv.reader([line]), [])
    if len(cells) != width:
        return None
    try:
        return int(cells[0]) if int(cells[1]) >= 0 else None
    except ValueError:
        return None


def _csv_row(logs, row: int, index: int, total_steps: int, wall: float) -> list:
    episode_number = int(logs["episodes"][row, index])
    return [
        episode_number,
        total_steps,
        int(logs["episode_steps"][row, index]),
        f"{float(logs['episode_return'][row, index]):.6g}",
        f"{float(logs['average_return'][row, index]):.6g}",
        f"{float(logs['sigma'][row, index]):.6g}",
        episode_end(int(logs["outcome"][row, index])),
        int(logs["reached_goal"][row, index]),
        f"{wall:.2f}",
        *[""] * len(STABILITY_COLUMNS),
    ]


def _scalars(writer, logs, rows, index: int, steps: np.ndarray) -> None:
    for row in rows:
        step = int(steps[row, index])
        writer.add_scalar("rollout/ep_rew", float(logs["episode_return"][row, index]), step)
        writer.add_scalar("rollout/ep_rew_mean", float(logs["average_return"][row, index]), step)
        writer.add_scalar("rollout/ep_len", int(logs["episode_steps"][row, index]), step)
        writer.add_scalar("rollout/goal", int(logs["reached_goal"][row, index]), step)
        writer.add_scalar("train/sigma", float(logs["sigma"][row, index]), step)
    learned = logs["learned"][:, index]
    if learned.any():
        step = int(steps[-1, index])
        for name in ("critic_loss", "actor_loss", "q_value"):
            writer.add_scalar(f"train/{name}", float(logs[name][learned, index].mean()), step)


def _stability_scalars(writer, tracked: StabilityMetrics) -> None:
    for name, value in tracked.values().items():
        if value is not None:
            writer.add_scalar(f"stability/{name}", float(value), tracked.total_steps)


class TrainingRun:
    """A run folder with its trainer and population state; :meth:`loop` trains it."""

    def __init__(
        self,
        run_dir: Path,
        preset: Preset,
        scenario: Scenario,
        seeds: Sequence[int],
        chunk_steps: int,
        checkpoint_every: int,
        tracking: TrackingSpec | None = None,
        origin: dict[str, Any] | None = None,
    ):
        self.run_dir = run_dir
        self.preset = preset
        self.scenario = scenario
        self.seeds = [int(seed) for seed in seeds]
        self.chunk_steps = int(chunk_steps)
        self.checkpoint_every = int(checkpoint_every)
        self.tracking = TrackingSpec() if tracking is None else tracking
        # where a continued run came from: the agent, and the analysis it focuses on
        self.origin = origin or {}
        self.trainer = _trainer(preset, scenario, focused="focus" in self.origin)
        self.state: TrainState | None = None
        self.chunks = 0
        self.elapsed = 0.0
        self.best_stable: dict[int, StabilityMetrics] = {}
        self._interrupted = 0  # the number of the first stopping signal received

    # -- configuration ------------------------------------------------------------------------
    def config(self) -> dict[str, Any]:
        return {
            "format": RUN_FORMAT,
            "format_version": FORMAT_VERSION,
            "preset": self.preset.to_dict(),
            "scenario": self.scenario.to_dict(),
            "seeds": self.seeds,
            "chunk_steps": self.chunk_steps,
            "checkpoint_every": self.checkpoint_every,
            "tracking": self.tracking.to_dict(),
            **self.origin,
            "versions": package_versions(),
        }

    def write_config(self) -> None:
        atomic_write(self.run_dir / RUN_FILE, to_json(self.config()))

    # -- checkpoints --------------------------------------------------------------------------
    def save_checkpoint(self) -> None:
        """Write a new checkpoint folder, then point ``checkpoint/current`` at it, then remove
        the older ones: a crash at any instant leaves the previous or the new checkpoint whole."""
        root = self.run_dir / CHECKPOINT_DIR
        folder = root / f"{_next_checkpoint_number(root):06d}"
        data = safetensors.numpy.save(state_tensors(self.state))
        atomic_write(folder / STATE_TENSORS, data, durable=True)
        atomic_write(folder / STATE_JSON, to_json(self._checkpoint_document(data)), durable=True)
        atomic_write(root / CHECKPOINT_POINTER, f"{folder.name}\n", durable=True)
        _remove_stale_checkpoints(root, folder.name)

    def _checkpoint_document(self, data: bytes) -> dict[str, Any]:
        return {
            "format": CHECKPOINT_FORMAT,
            "format_version": FORMAT_VERSION,
            "tensors": {"file": STATE_TENSORS, "sha256": hashlib.sha256(data).hexdigest()},
            "chunks": self.chunks,
            "elapsed_seconds": self.elapsed,
            "episodes": np.asarray(self.state.record.episodes).tolist(),
            "total_steps": np.asarray(self.state.record.total_steps).tolist(),
            "best_stable": {
                str(self.seeds[index]): metrics.to_dict()
                for index, metrics in self.best_stable.items()
            },
            "written": _now(),
        }

    def load_checkpoint(self) -> None:
        """Load the current checkpoint; it must exist, match its checksum and this run."""
        folder = checkpoint_folder(self.run_dir)
        if folder is None:
            raise CheckpointError(located(self.run_dir / CHECKPOINT_DIR, None, "missing"))
        document = _read_document(folder / STATE_JSON, CHECKPOINT_FORMAT, CheckpointError)
        path = folder / str(document.get("tensors", {}).get("file", STATE_TENSORS))
        try:
            data = path.read_bytes()
        except OSError:
            raise CheckpointError(located(path, None, "missing")) from None
        if hashlib.sha256(data).hexdigest() != document["tensors"].get("sha256"):
            problem = "does not match the sha256 in state.json (changed or half-written)"
            raise CheckpointError(located(path, None, problem))
        try:
            tensors = safetensors.numpy.load(data)
        except Exception as exc:  # a damaged file
            problem = f"not a valid safetensors file ({exc})"
            raise CheckpointError(located(path, None, problem)) from None
        capacity = int(self.origin.get("focus", {}).get("capacity", 1))
        template = jax.eval_shape(
            lambda: self.trainer.init_population(self.seeds, no_focus(capacity))
        )
        self.state = restore_state(tensors, template, path)
        self.state = self._with_preset_limits(self.state)
        self.chunks = int(document.get("chunks", 0))
        self.elapsed = float(document.get("elapsed_seconds", 0.0))
        try:
            best = document.get("best_stable", {})
            self.best_stable = {
                self.seeds.index(int(seed)): StabilityMetrics.from_dict(metrics)
                for seed, metrics in best.items()
            }
        except (KeyError, TypeError, ValueError) as exc:
            problem = f"invalid best_stable entry ({exc})"
            raise CheckpointError(located(folder / STATE_JSON, None, problem)) from None

    def _with_preset_limits(self, state: TrainState) -> TrainState:
        """The preset's limits (raised on resume): agents stopped by a limit may train again."""
        limits = jax.vmap(lambda _: limits_of(self.preset.training))(state.record.episodes)
        record = state.record
        limited = (record.stop_reason == 2) | (record.stop_reason == 3)
        fresh = jax.vmap(stop_reason)(
            record.episodes, record.total_steps, jax.numpy.zeros_like(limited), limits
        )
        reason = jax.numpy.where(limited, fresh, record.stop_reason)
        return state._replace(record=record._replace(stop_reason=reason), limits=limits)

    # -- agents -------------------------------------------------------------------------------
    def save_agents(self) -> None:
        state = self.state
        record = jax.tree_util.tree_map(np.asarray, state.record)
        for index, seed in enumerate(self.seeds):
            folder = self.run_dir / f"seed-{seed}"
            metadata = self._agent_metadata(record, index, seed)
            actor = _agent_params(state.learner.actor, index)
            critic = _agent_params(state.learner.critic, index)
            save_agent(folder / "last", actor, critic, {**metadata, "kind": "last"})
            if np.isfinite(record.best_average_return[index]):
                actor = _agent_params(state.best_actor, index)
                critic = _agent_params(state.best_critic, index)
            save_agent(folder / "best", actor, critic, {**metadata, "kind": "best"})
            if index in self.best_stable:
                actor = _agent_params(state.tracking.best_actor, index)
                critic = _agent_params(state.tracking.best_critic, index)
                tracked = self.best_stable[index]
                stability = {**tracked.to_dict(), **self.tracking.to_dict()}
                kind = {
                    "kind": "best-stable",
                    "episodes": tracked.episode,  # the weights are those of this episode's end
                    "steps": tracked.total_steps,
                    "stability": stability,
                }
                save_agent(folder / "best-stable", actor, critic, {**metadata, **kind})

    def _agent_metadata(self, record, index: int, seed: int) -> dict[str, Any]:
        return {
            "scenario": self.scenario,
            "networks": self.trainer.networks,
            "preset": self.preset.to_dict(),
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
                best_stable=self.best_stable.get(i),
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

    def track(self) -> dict[int, StabilityMetrics]:
        """Analyze the snapshots the last chunk took (:func:`lyapunav.guided.tracking.track`)."""
        tracking, metrics, improved = track(
            self.state.tracking, self.trainer.networks, self.scenario, self.tracking
        )
        self.state = self.state._replace(tracking=tracking)
        for index in improved:
            self.best_stable[index] = metrics[index]
        return metrics

    def loop(self, logs: _Logs, progress: ProgressCallback | None = None) -> None:
        """Train chunk by chunk until every agent has stopped; checkpoint as configured."""
        last_checkpoint = int(np.max(np.asarray(self.state.record.episodes)))
        if self.tracking.enabled:
            logs.write_start(self.track(), self.elapsed)  # a continued agent, before training
        if progress:
            progress(self._progress(0.0))
        with self._interrupt_flag():
            while not self._all_stopped():
                started = time.perf_counter()
                totals = np.array(self.state.record.total_steps)  # a copy: run donates the state
                self.state, log = self.trainer.run(self.state, self.chunk_steps)
                host = _host_logs(log, np.asarray(self.state.record.episodes))
                seconds = time.perf_counter() - started
                stability = self.track() if self.tracking.enabled else {}
                self.elapsed += seconds
                self.chunks += 1
                logs.write(host, totals, self.elapsed, stability)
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
        """The checkpoint and the last and best agents of every seed."""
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


# -- checkpoint folders -------------------------------------------------------------------------


def checkpoint_folder(run_dir: str | Path) -> Path | None:
    """The folder of a run's current checkpoint (``checkpoint/<n>/``), or None if it has none.

    A ``checkpoint/`` without the pointer but with ``state.json`` is the one-folder layout of
    earlier versions, read as it is.
    """
    root = Path(run_dir) / CHECKPOINT_DIR
    pointer = root / CHECKPOINT_POINTER
    try:
        name = pointer.read_text("utf-8").strip()
    except FileNotFoundError:
        return root if (root / STATE_JSON).exists() else None
    except (OSError, UnicodeDecodeError) as exc:
        raise CheckpointError(located(pointer, None, f"cannot read ({exc})")) from None
    if not name.isdigit() or not (root / name).is_dir():
        raise CheckpointError(located(pointer, None, f"names no checkpoint folder ({name!r})"))
    return root / name


def _next_checkpoint_number(root: Path) -> int:
    """One more than any checkpoint folder there, complete or left half-written by a crash."""
    numbers = [int(p.name) for p in root.iterdir() if p.name.isdigit()] if root.is_dir() else []
    return max(numbers, default=0) + 1


def _remove_stale_checkpoints(root: Path, current: str) -> None:
    """Remove every checkpoint but ``current``: older folders, half-written ones, temporary
    files and the files of the one-folder layout."""
    for entry in root.iterdir():
        if entry.name == current or entry.name == CHECKPOINT_POINTER:
            continue
        if entry.name.isdigit() and entry.is_dir():
            shutil.rmtree(entry)
        elif entry.name in (STATE_JSON, STATE_TENSORS) or entry.name.startswith("."):
            entry.unlink()


def _host_logs(log: StepLog, episodes_after: np.ndarray) -> dict[str, np.ndarray]:
    """A chunk's step logs as numpy, with the episode number of every finished episode."""
    host = {name: np.asarray(value) for name, value in log._asdict().items()}
    done = host["episode_done"].astype(np.int64)
    # Episode numbers count up to the counter after the chunk.
    host["episodes"] = episodes_after[None] - np.cumsum(done[::-1], axis=0)[::-1] + done
    return host


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def _read_document(path: Path, expected_format: str, error: type[LyapunavError]) -> dict[str, Any]:
    return read_document(path, expected_format, {FORMAT_VERSION}, error)


# -- the API ------------------------------------------------------------------------------------


def physical_memory() -> int | None:
    """This machine's memory in bytes, where the operating system says (None elsewhere)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def check_memory(seeds: int, preset: Preset, memory: int | None = None) -> None:
    """Refuse a population whose replay buffers (Table 3's experience buffer, float32 rows of
    :data:`~lyapunav.training.ddpg.TRANSITION_WIDTH`) would not fit in memory: the state is held on
    the
    device, copied to the host and serialized while a checkpoint is written, three copies."""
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


def train(
    preset: Preset | str | Path | None = "tuned",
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
        tracking,
    )
    _check_options(run.seeds, chunk_steps, checkpoint_every)
    check_memory(len(run.seeds), run.preset)
    _fresh_folder(run.run_dir)
    state = run._with_preset_limits(run.trainer.init_population(run.seeds))
    run.state = state._replace(tracking=arm(state.tracking, run.tracking, state.record.episodes))
    return _start(run, tensorboard, progress)


def train_from(
    agent: Agent | str | Path,
    *,
    out: str | Path,
    focus: Any = None,
    focus_share: float = DEFAULT_SHARE,
    preset: Preset | str | Path | None = None,
    overrides: dict[str, Any] | None = None,
    seeds: int | Sequence[int] = 1,
    seed: int = 0,
    chunk_steps: int = DEFAULT_CHUNK_STEPS,
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY,
    tracking: TrackingSpec | None = None,
    tensorboard: bool = True,
    progress: ProgressCallback | None = None,
) -> TrainResult:
    """Continue training a trained agent, on its scenario, with its preset (or ``preset``).

    Every seed's agent starts from the agent's actor and critic (targets equal to them, fresh Adam
    states, an empty replay buffer, the preset's initial noise). ``focus``: an analysis
    (:class:`~lyapunav.analysis.lyapunov.LyapunovAnalysis` or its folder); a share ``focus_share``
    of the
    episodes then starts in the cells of its violation zones and of its collision starts
    (:mod:`lyapunav.guided.focus`), the rest from the scenario's start distribution. The agent's own
    stability is tracked at episode 0, so ``best-stable`` is never worse than the agent.
    """

    agent = agent if isinstance(agent, Agent) else load_agent(agent)
    source = agent.path / "agent.json" if agent.path else "--from"
    if preset is None:
        if "preset" not in agent.metadata:
            problem = "has no training preset; give one (--preset)"
            raise PresetError(located(source, "preset", problem))
        preset = Preset.from_dict(agent.metadata["preset"], source=f"{source}: preset")
    resolved = _preset(preset, overrides)
    origin: dict[str, Any] = {"initial_agent": _agent_origin(agent)}
    start_focus = None
    if focus is not None:
        analysis, where = _analysis(focus)
        _check_same_scenario(analysis.scenario, agent.scenario, where)
        start_focus = focus_from_analysis(analysis, focus_share)
        origin["focus"] = {
            "analysis": where,
            "share": float(start_focus.share),
            "requested_share": float(focus_share),
            "starts": int(start_focus.count),
            "capacity": int(start_focus.points.shape[0]),
            "grid_step": float(analysis.parameters["grid_step"]),
        }
    run = TrainingRun(
        Path(out),
        resolved,
        agent.scenario,
        resolve_seeds(seeds, seed),
        chunk_steps,
        checkpoint_every,
        tracking,
        origin,
    )
    check_networks_fit(agent, resolved, source)
    _check_options(run.seeds, chunk_steps, checkpoint_every)
    check_memory(len(run.seeds), run.preset)
    _fresh_folder(run.run_dir)
    state = run.trainer.init_population(run.seeds, start_focus)
    state = run._with_preset_limits(
        run.trainer.start_from(state, agent.actor_params, agent.critic_params)
    )
    tracking_state = arm(state.tracking, run.tracking, state.record.episodes)
    if run.tracking.enabled:
        tracking_state = request_now(
            tracking_state, state.record.episodes, state.record.total_steps
        )
    run.state = state._replace(tracking=tracking_state)
    return _start(run, tensorboard, progress)


def check_networks_fit(agent: Agent, preset: Preset, source: object) -> None:
    """A preset can continue an agent only if it trains the agent's networks (input scaling,
    layer sizes, action encoding) on the agent's scenario."""
    if preset_networks(preset, agent.scenario) != agent.networks:
        problem = (
            "the agent's networks (input scaling, layer sizes) differ from the preset's "
            "(inputs.observation_scaling, actor/critic.hidden_units)"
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


def _analysis(focus: Any) -> tuple[Any, str | None]:

    if isinstance(focus, LyapunovAnalysis):
        return focus, None
    return load_analysis(focus), str(focus)


def _check_same_scenario(analysis: Scenario, agent: Scenario, where: str | None) -> None:
    if analysis != agent:  # scenarios compare by content
        problem = f"analyzes scenario '{analysis.name}', not the agent's scenario '{agent.name}'"
        raise PresetError(located(where or "--focus", "scenario", problem))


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
    return _train(run, _Logs(run.run_dir, run.seeds, tensorboard), progress)


def resume(
    run_dir: str | Path,
    *,
    overrides: dict[str, Any] | None = None,
    tensorboard: bool = True,
    progress: ProgressCallback | None = None,
) -> TrainResult:
    """Continue a run from its checkpoint; ``overrides`` may raise the limits only
    (:data:`RESUMABLE_FIELDS`).

    A run that stopped before its first checkpoint (only earlier versions leave one: a run
    writes its checkpoint 0 before run.json) has nothing to continue: it starts afresh from its
    run.json, with a :class:`RunWarning`.
    """
    run = _open_run(Path(run_dir), overrides)
    if checkpoint_folder(run.run_dir) is None:
        return _restart(run, tensorboard, progress)
    run.load_checkpoint()
    run.write_config()
    record = run.state.record
    # at checkpoint 0 nothing was trained: every row of the logs is written again
    episodes = np.asarray(record.episodes) if run.chunks else np.full(len(run.seeds), -1)
    logs = _Logs(
        run.run_dir,
        run.seeds,
        tensorboard,
        resume_steps=np.asarray(record.total_steps).tolist(),
        episodes=episodes.tolist(),
    )
    return _train(run, logs, progress)


def _open_run(run_dir: Path, overrides: dict[str, Any] | None) -> TrainingRun:
    """The run of a folder's run.json, its limits raised by ``overrides``; no state yet."""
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
        tracking = TrackingSpec.from_dict(config.get("tracking"))
        origin = {key: config[key] for key in ("initial_agent", "focus") if key in config}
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
        run_dir, preset, scenario, seeds, chunk_steps, checkpoint_every, tracking, origin
    )


def _restart(run: TrainingRun, tensorboard: bool, progress: ProgressCallback | None) -> TrainResult:
    """Train a never-checkpointed run afresh from its configuration, in its folder."""
    options = {
        "out": run.run_dir,
        "preset": run.preset,
        "seeds": run.seeds,
        "chunk_steps": run.chunk_steps,
        "checkpoint_every": run.checkpoint_every,
        "tracking": run.tracking,
        "tensorboard": tensorboard,
        "progress": progress,
    }
    if not run.origin:
        return train(scenario=run.scenario, **options)
    agent = _initial_agent(run)
    focus = run.origin.get("focus")
    if focus is not None and not focus.get("analysis"):
        problem = "stopped before its first checkpoint and its --focus analysis has no folder"
        raise CheckpointError(located(run.run_dir, None, f"{problem}; train it again"))
    return train_from(
        agent,
        focus=None if focus is None else focus["analysis"],
        focus_share=DEFAULT_SHARE if focus is None else float(focus["requested_share"]),
        **options,
    )


def _initial_agent(run: TrainingRun) -> Agent:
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


def _train(run: TrainingRun, logs: _Logs, progress: ProgressCallback | None) -> TrainResult:
    logs.open()
    try:
        run.loop(logs, progress)
    finally:
        logs.close()
    return TrainResult(run.run_dir, run.status())

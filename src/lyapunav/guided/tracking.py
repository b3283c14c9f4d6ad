"""Stability tracking during training and the ``best-stable`` agent.

The tracking is a between-chunks hook of the training run (:class:`StabilityTracking`,
:mod:`lyapunav.training.hooks`). Every ``every`` episodes it has the training program keep a
snapshot of the weights at an episode's end (:mod:`lyapunav.training.snapshots`): at the first
episode end at least ``every`` episodes after the previous snapshot, once the host has analyzed
that one (so a chunk holding many short episodes delays the next snapshot rather than skipping
one), and not before the first gradient step (the weights are the start's until then). Between
chunks it runs the Lyapunov analysis of the snapshot on a coarse grid (default 0.5 m, n = 200;
:func:`lyapunov.analyze`, the very function a separate analysis runs, on the weights where they
lie, on the device) and logs what it found, in progress.csv and as TensorBoard scalars
(``stability/<name>``):

- ``violating_share``: the counted starts that break Eq. 19, over the counted starts;
- ``worst_delta_l``: the largest Delta_n L over the counted starts;
- ``goal_share``, ``exit_share``, ``collision_share``: the navigation outcomes over the feasible
  starts (SPEC.md, Lyapunov analysis).

The ``best-stable`` agent is the tracked snapshot with the fewest violating starts among those that
meet the navigation objectives (goal or exit from at least 90% of the feasible starts of the
tracking grid, as the comparison counts them) if any snapshot does, else among all; ties are
broken by the most starts that reach the goal or exit, and an earlier snapshot wins a full tie
(:func:`better`). A snapshot that hovers short of the target from many starts can break Eq. 19
at fewer starts than one that navigates, and is of no use (measured: seed 6 of the ``direction``
preset on the paper's map, whose fewest-violating snapshot reached the goal from 53% of the
starts, its last agent from 89%). It is saved per
seed as ``best-stable/`` and is the anchor of the trust region (``agent.anchor_weight``). MATLAB
returns only the last agent, and the paper shows why that is not enough: neither of its agents was
both stable and navigating. A run that continues an agent has that agent analyzed at episode 0,
so that ``best-stable`` is never worse than it.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from lyapunav.agent import save_agent
from lyapunav.analysis.analyze import analyze
from lyapunav.analysis.rows import NAVIGATION_THRESHOLD
from lyapunav.errors import CheckpointError, PresetError, located
from lyapunav.guided.screen import Screen
from lyapunav.policies import NonFiniteActionError
from lyapunav.scenario import Scenario
from lyapunav.training.ddpg import DDPG, TrainState
from lyapunav.training.hooks import ChunkHook, LogEntry
from lyapunav.training.population import member
from lyapunav.training.run import AgentStatus
from lyapunav.training.snapshots import (
    NO_SNAPSHOT,
    Snapshots,
    request_snapshots,
    snapshot_now,
)
from lyapunav.trajectories import MAX_HORIZON

DEFAULT_EVERY = 50
DEFAULT_GRID_STEP = 0.5
DEFAULT_HORIZON = 200
#: The columns the tracking adds to progress.csv (empty on the rows of untracked episodes).
COLUMNS = ("violating_share", "worst_delta_l", "goal_share", "exit_share", "collision_share")
#: The agent the tracking saves per seed, next to the trainer's ``last`` and ``best``.
BEST_STABLE = "best-stable"


@dataclass(frozen=True)
class TrackingSpec:
    """How often and how finely the stability is tracked; ``every = 0`` switches it off;
    ``headings``: the start headings of a heading sweep (None: theta0 = 0 only); ``screen``:
    skip the analysis of snapshots that cannot be better (:mod:`lyapunav.guided.screen`)."""

    every: int = DEFAULT_EVERY
    grid_step: float = DEFAULT_GRID_STEP
    horizon: int = DEFAULT_HORIZON
    headings: tuple[float, ...] | None = None
    screen: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.every, bool) or not isinstance(self.every, int) or self.every < 0:
            problem = f"must be 0 (off) or a positive number of episodes (got {self.every!r})"
            raise PresetError(located("--track-every", None, problem))
        step = self.grid_step
        if isinstance(step, bool) or not isinstance(step, int | float) or not 0 < step < math.inf:
            problem = f"must be a positive number of m (got {step!r})"
            raise PresetError(located("--track-grid-step", None, problem))
        horizon = self.horizon
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            problem = f"must be a positive number of steps (got {horizon!r})"
            raise PresetError(located("--track-horizon", None, problem))
        if horizon > MAX_HORIZON:
            problem = f"must be at most {MAX_HORIZON:,} steps (got {horizon:,})"
            raise PresetError(located("--track-horizon", None, problem))

    @property
    def enabled(self) -> bool:
        return self.every > 0

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["headings"] = None if self.headings is None else list(self.headings)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> TrackingSpec:
        if data is None:  # a run written before tracking existed
            return cls(every=0)
        headings = data.get("headings")  # absent in runs written before the sweep
        return cls(
            int(data["every"]),
            float(data["grid_step"]),
            int(data["horizon"]),
            None if headings is None else tuple(float(value) for value in headings),
            bool(data.get("screen", False)),  # absent in runs written before the screen
        )


@dataclass(frozen=True)
class StabilityMetrics:
    """What one tracked snapshot reached on the tracking grid."""

    episode: int
    total_steps: int
    counted: int
    violating: int
    feasible: int
    goal: int
    exit: int
    collision: int
    worst_delta_l: float | None

    @property
    def navigating(self) -> int:
        """Feasible starts that reach the goal or exit without collision."""
        return self.goal + self.exit

    @property
    def violating_share(self) -> float | None:
        return self.violating / self.counted if self.counted else None

    def share(self, count: int) -> float | None:
        return count / self.feasible if self.feasible else None

    def values(self) -> dict[str, float | None]:
        """The logged metrics (:data:`COLUMNS`)."""
        return {
            "violating_share": self.violating_share,
            "worst_delta_l": self.worst_delta_l,
            "goal_share": self.share(self.goal),
            "exit_share": self.share(self.exit),
            "collision_share": self.share(self.collision),
        }

    def cells(self) -> list[str]:
        """The progress.csv cells of :data:`COLUMNS`."""
        return ["" if value is None else f"{value:.6g}" for value in self.values().values()]

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), **self.values(), "navigating": self.navigating}

    def log_entry(self) -> LogEntry:
        """Its progress.csv cells and TensorBoard scalars (``stability/<column>``)."""
        scalars = {
            f"stability/{name}": float(value)
            for name, value in self.values().items()
            if value is not None
        }
        return LogEntry(self.episode, self.total_steps, tuple(self.cells()), scalars)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StabilityMetrics:
        fields = cls.__dataclass_fields__
        return cls(**{name: data[name] for name in fields})

    @classmethod
    def of(cls, analysis: Any, episode: int, total_steps: int) -> StabilityMetrics:
        """The metrics of an analysis (:class:`~lyapunav.analysis.result.LyapunovAnalysis`);
        with a heading sweep, the violating positions (at some heading) and the navigation
        outcomes of every feasible (position, heading) start."""
        statistics = analysis.statistics
        outcomes = statistics["outcomes_all_feasible"]
        if getattr(analysis, "headings", None) is not None:
            outcomes = analysis.headings.outcomes()
        return cls(
            episode=int(episode),
            total_steps=int(total_steps),
            counted=int(statistics["counted"]),
            violating=int(statistics["violating"]),
            feasible=int(sum(outcomes.values())),
            goal=int(outcomes["goal"]),
            exit=int(outcomes["exit"]),
            collision=int(outcomes["collision"]),
            worst_delta_l=statistics["lyapunov_increment"]["max"]["value"],
        )


def required_navigating(feasible: int) -> int:
    """The fewest goal-or-exit starts, of ``feasible``, that meet the navigation objectives: a
    share of at least :data:`~lyapunav.analysis.rows.NAVIGATION_THRESHOLD`, as the comparison
    computes it (``count / feasible``), found exactly. No feasible start: never met."""
    if feasible <= 0:
        return 1
    required = math.ceil(NAVIGATION_THRESHOLD * feasible)
    while required > 0 and (required - 1) / feasible >= NAVIGATION_THRESHOLD:
        required -= 1
    while required / feasible < NAVIGATION_THRESHOLD:
        required += 1
    return required


def better(
    violating: ArrayLike,
    navigating: ArrayLike,
    best_violating: ArrayLike,
    best_navigating: ArrayLike,
    required: ArrayLike,
) -> jax.Array:
    """The best-stable order: one that meets the navigation objectives (at least ``required``
    goal-or-exit starts, :func:`required_navigating`) before one that does not, then fewer
    violating starts, then more goal-or-exit starts."""
    meets = jnp.asarray(navigating) >= required
    best_meets = jnp.asarray(best_navigating) >= required
    fewer = jnp.asarray(violating) < best_violating
    tie = (jnp.asarray(violating) == best_violating) & (jnp.asarray(navigating) > best_navigating)
    return (meets & ~best_meets) | ((meets == best_meets) & (fewer | tie))


def rank(metrics: StabilityMetrics) -> tuple[bool, int, int]:
    """The best-stable order on the host, as a sort key (smaller is better; :func:`better`)."""
    meets = metrics.navigating >= required_navigating(metrics.feasible)
    return not meets, metrics.violating, -metrics.navigating


class TrackedActor:
    """One population member's snapshot as a compiled policy: the weights stay on the device."""

    def __init__(self, networks: Any, scenario: Scenario, actor: Any, critic: Any):
        self.actor_apply = networks.actor_apply
        self.critic_apply = networks.critic_apply
        self.actor_params = actor
        self.critic_params = critic
        self.scenario = scenario


def analyze_snapshot(policy: Any, scenario: Scenario, spec: TrackingSpec) -> Any:
    """The tracking analysis: :func:`lyapunov.analyze` on the tracking grid (with its sweep)."""
    headings = None if spec.headings is None else list(spec.headings)
    return analyze(
        policy,
        scenario,
        grid_step=spec.grid_step,
        horizon=spec.horizon,
        headings=headings,
        progress=False,
    )


def _snapshot_analysis(policy, scenario, spec, episode) -> Any:
    """The analysis of a snapshot, or None (with a warning) when its actor returned NaN or inf
    (a diverged update): such a snapshot has no outcome to count, so it is skipped (not a
    best-stable candidate, empty cells in progress.csv) and the training goes on."""
    try:
        return analyze_snapshot(policy, scenario, spec)
    except NonFiniteActionError as exc:
        warnings.warn(
            f"stability tracking skipped the snapshot of episode {int(episode)}: {exc}",
            RuntimeWarning,
            stacklevel=4,
        )
        return None


def screened_out(
    screen: Screen | None, policy: Any, best_violating: int, best_navigating: int
) -> bool:
    """Whether the screen proves the snapshot no better than the member's best
    (:mod:`lyapunav.guided.screen`): the best meets the navigation objectives and the snapshot
    breaks Eq. 19 at more of the suspects than the best does over the grid."""
    if screen is None or screen.required is None or best_navigating < screen.required:
        return False
    if best_violating == NO_SNAPSHOT or screen.count <= best_violating:
        return False
    try:
        return screen.lower_bound(policy) > best_violating
    except NonFiniteActionError:
        return False  # the full analysis warns and skips it


@jax.jit
def _update(snapshots: Snapshots, done, violating, navigating, required, next_episode) -> Snapshots:
    """Consume the analyzed snapshots (``done``) and keep the better ones as best-stable."""
    improved = done & better(
        violating, navigating, snapshots.best_violating, snapshots.best_navigating, required
    )

    def pick(new, old):
        shape = (-1,) + (1,) * (new.ndim - 1)
        return jnp.where(improved.reshape(shape), new, old)

    return snapshots._replace(
        next_episode=jnp.where(done, next_episode, snapshots.next_episode),
        episode=jnp.where(done, -1, snapshots.episode),
        best_actor=jax.tree_util.tree_map(pick, snapshots.actor, snapshots.best_actor),
        best_critic=jax.tree_util.tree_map(pick, snapshots.critic, snapshots.best_critic),
        best_violating=jnp.where(improved, violating, snapshots.best_violating),
        best_navigating=jnp.where(improved, navigating, snapshots.best_navigating),
        best_episode=jnp.where(improved, snapshots.episode, snapshots.best_episode),
    )


def track(
    snapshots: Snapshots,
    networks: Any,
    scenario: Scenario,
    spec: TrackingSpec,
    screen: Screen | None = None,
) -> tuple[Snapshots, dict[int, StabilityMetrics], set[int], dict[int, Any]]:
    """Analyze the waiting snapshots of a population; returns the updated snapshots, the
    metrics per member index, the members whose best-stable agent improved, and the analyses
    per member index. With a ``screen``, a snapshot it proves no better than its member's best
    is consumed unanalyzed."""
    waiting = np.asarray(snapshots.episode)
    members = [int(index) for index in np.flatnonzero(waiting >= 0)]
    if not members:
        return snapshots, {}, set(), {}
    steps = np.asarray(snapshots.total_steps)
    best_violating = np.asarray(snapshots.best_violating)
    best_navigating = np.asarray(snapshots.best_navigating)
    size = waiting.shape[0]
    done = np.zeros(size, bool)
    violating = np.full(size, NO_SNAPSHOT, np.int32)
    navigating = np.full(size, -1, np.int32)
    metrics, analyses = {}, {}
    feasible = 0  # the same for every snapshot: the tracking grid's
    for index in members:
        policy = TrackedActor(
            networks, scenario, member(snapshots.actor, index), member(snapshots.critic, index)
        )
        done[index] = True  # a skipped snapshot is consumed too, never better than any
        if screened_out(screen, policy, int(best_violating[index]), int(best_navigating[index])):
            continue
        analysis = _snapshot_analysis(policy, scenario, spec, waiting[index])
        if analysis is not None:
            found = StabilityMetrics.of(analysis, waiting[index], steps[index])
            metrics[index], analyses[index] = found, analysis
            violating[index] = found.violating
            navigating[index] = found.navigating
            feasible = found.feasible
            if screen is not None:
                screen.learn(analysis, required_navigating(feasible))
    required = np.int32(required_navigating(feasible))
    before = np.asarray(snapshots.best_episode)
    next_episode = np.where(done, waiting + spec.every, NO_SNAPSHOT).astype(np.int32)
    updated = _update(snapshots, done, violating, navigating, required, next_episode)
    improved = {int(i) for i in np.flatnonzero(np.asarray(updated.best_episode) != before)}
    return updated, metrics, improved, analyses


class StabilityTracking(ChunkHook):
    """The stability tracking as a between-chunks hook of a training run (the module docstring);
    it keeps the metrics of each member's best-stable agent on the host."""

    columns = COLUMNS

    def __init__(self, spec: TrackingSpec | None = None):
        self.spec = TrackingSpec() if spec is None else spec
        self.best_stable: dict[int, StabilityMetrics] = {}
        self.screen: Screen | None = None  # built on the first chunk, on the run's map

    def settings(self) -> dict[str, Any]:
        return {"tracking": self.spec.to_dict()}

    def begin(self, state: TrainState, continues_agent: bool) -> TrainState:
        """Ask for the first snapshots ``every`` episodes on (none when off); a continued agent
        is itself a snapshot, analyzed before any training."""
        episodes = np.asarray(state.record.episodes)
        enabled = self.spec.enabled
        next_episode = (
            episodes + self.spec.every if enabled else np.full_like(episodes, NO_SNAPSHOT)
        )
        snapshots = request_snapshots(state.snapshots, next_episode)
        if continues_agent and enabled:
            snapshots = snapshot_now(snapshots, episodes, state.record.total_steps)
        return state._replace(snapshots=snapshots)

    def after_chunk(
        self, state: TrainState, trainer: DDPG
    ) -> tuple[TrainState, dict[int, LogEntry]]:
        """Analyze the waiting snapshots (:func:`track`) and keep the better ones."""
        if not self.spec.enabled:
            return state, {}
        if self.spec.screen and self.screen is None:
            self.screen = Screen.of(trainer.scenario, self.spec)
        snapshots, metrics, improved, analyses = track(
            state.snapshots, trainer.networks, trainer.scenario, self.spec, self.screen
        )
        for index in improved:
            self.best_stable[index] = metrics[index]
        entries = {index: found.log_entry() for index, found in metrics.items()}
        return self.analyzed(state._replace(snapshots=snapshots), analyses), entries

    def analyzed(self, state: TrainState, analyses: Mapping[int, Any]) -> TrainState:
        """What a subclass does with the analyses of the snapshots, per member index (this one:
        nothing; :class:`lyapunav.guided.refocus.TrackedFocus` directs the starts with them)."""
        del analyses
        return state

    def checkpoint(self, seeds: Sequence[int]) -> dict[str, Any]:
        best = {str(seeds[index]): metrics.to_dict() for index, metrics in self.best_stable.items()}
        return {"best_stable": best}

    def restore(self, document: Mapping[str, Any], seeds: Sequence[int], source: Path) -> None:
        try:
            self.best_stable = {
                list(seeds).index(int(seed)): StabilityMetrics.from_dict(metrics)
                for seed, metrics in document.get("best_stable", {}).items()
            }
        except (KeyError, TypeError, ValueError) as exc:
            problem = f"invalid best_stable entry ({exc})"
            raise CheckpointError(located(source, None, problem)) from None

    def save_agents(
        self, state: TrainState, index: int, folder: Path, metadata: dict[str, Any]
    ) -> None:
        """``best-stable/``: the kept snapshot, with the counters of its episode's end and its
        metrics and the tracking's settings (``stability``)."""
        if index not in self.best_stable:
            return
        actor = member(state.snapshots.best_actor, index)
        critic = member(state.snapshots.best_critic, index)
        tracked = self.best_stable[index]
        kind = {
            "kind": BEST_STABLE,
            "episodes": tracked.episode,  # the weights are those of this episode's end
            "steps": tracked.total_steps,
            "stability": {**tracked.to_dict(), **self.spec.to_dict()},
        }
        save_agent(folder / BEST_STABLE, actor, critic, {**metadata, **kind})

    def notes(self, index: int) -> dict[str, Any]:
        return {"best_stable": self.best_stable.get(index)}


def best_stable(status: AgentStatus) -> StabilityMetrics | None:
    """The tracked metrics of an agent's best-stable snapshot, if the tracking kept one."""
    return status.notes.get("best_stable")

"""DDPG with the semantics of MATLAB's Reinforcement Learning Toolbox (Tables 3-4, SPEC.md),
compiled into one program that trains a population of independent agents at once.

One *agent step* (:meth:`DDPG.step`) is, as in MATLAB's ``train``:

1. action = clip(actor(observation) + OU noise, -pi, pi) (wrapped into [-pi, pi) instead for the
   ``direction`` encoding, :meth:`DDPG.noisy_action`); the noise's sigma then decays
   (Table 3, :func:`ou_noise_step`);
2. one environment step (Eqs. 4-13, :class:`lyapunav.env.navigation.NavigationFunctional`);
3. the transition enters the ring buffer (Table 3's experience buffer, :func:`buffer_add`);
4. once the buffer holds a mini-batch (and ``warm_start_steps`` transitions), one gradient step
   on a uniformly sampled mini-batch: critic, then actor, then the soft target update
   (:meth:`DDPG.update`);
5. episode bookkeeping: at an episode's end (collision, leaving the area, or
   ``max_steps_per_episode`` steps) its return enters the score-averaging window, the stop
   criterion is checked (Table 4) and a new episode starts from the scenario's start
   distribution, or for a share of the episodes from the focus starts of an analysis
   (:mod:`lyapunav.guided.focus`), with the noise back at its mean; at the first episode end at or
   after
   ``Tracking.next_episode`` the weights are kept as a snapshot for the stability tracking that
   runs between chunks (:mod:`lyapunav.guided.tracking`).

:meth:`DDPG.run` scans that step over a chunk of steps, vmapped over the population; Python only
runs between chunks. An agent that has stopped (stop value, episode or step limit) keeps its state
unchanged while the others continue. ``run`` donates its input state (the replay buffers are
updated in place): use the state it returns.

**Decisions** (where MATLAB's documentation leaves a choice open):

- the critic's loss is 0.5 mean((y - Q)^2), y = r + gamma (1 - terminal) Q'(s', pi'(s')); the
  actor's loss is -mean(Q(s, pi(s))) with the critic just updated; truncation (the step limit)
  is not terminal, so its target bootstraps (Gymnasium's convention);
- the gradient of each network is: loss gradient + L2 factor * weights (weights only, not biases),
  then each tensor clipped to L2 norm <= threshold, then Adam (beta 0.9, 0.999, eps 1e-8);
- mini-batches are drawn uniformly with replacement from the filled part of the buffer;
- the moving average is over the last min(episodes, window) returns (MATLAB's running average);
  the ``best`` agent is the one at the highest moving average over a full window;
- the OU noise returns to its mean at each episode start (or, with ``noise.episode_start =
  "stationary"``, to a draw from its stationary distribution); its sigma decays over all of
  training;
- the buffer stores the action taken (noise added, clipped) and the reward as the critic learns
  it, ``reward_scale`` * r clipped at ``reward_clip`` (1 and none in the paper); the returns that
  are reported and stopped on are the scenario's own (Eq. 13).
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import math
import mmap
import os
import pkgutil
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from lyapunav.dynamics import wrap_angle
from lyapunav.env.navigation import EnvState, NavigationFunctional, sample_start
from lyapunav.guided.focus import StartFocus, no_focus, training_start
from lyapunav.networks import (
    ACTION_BOUND,
    ACTOR_HIDDEN,
    CRITIC_HIDDEN,
    Networks,
    Params,
    input_scaling,
    weight_mask,
)
from lyapunav.rollout import COLLISION, EXIT, NONE, OUTCOMES
from lyapunav.scenario import Scenario
from lyapunav.training.presets import NetworkTrainingSpec, NoiseSpec, Preset, TrainingSpec

#: XLA:CPU settings for these tiny networks: one thread per operation and XLA's own dot emitter
#: run a training step about 25% faster than Eigen's thread pool and the YNNPACK fusions
#: (measured on 2 cores, benchmarks/train_throughput.py). Results differ in the last bits.
CPU_XLA_FLAGS = ("--xla_cpu_multi_thread_eigen=false", "--xla_cpu_experimental_ynn_fusion_type=")
#: JAX plugins that give JAX another backend than the CPU.
ACCELERATOR_PLUGINS = ("cuda", "rocm", "tpu", "metal")


def use_fast_cpu_settings() -> bool:
    """Set ``XLA_FLAGS`` to those of :data:`CPU_XLA_FLAGS` that the installed jaxlib knows, when
    JAX will compute on the CPU and ``XLA_FLAGS`` is not set already.

    It must run before JAX's first computation in the process (``lyapunav train`` does). XLA
    aborts the process on a flag it does not know, so each flag is looked up in jaxlib's binaries
    first; with an accelerator plugin installed (and ``JAX_PLATFORMS`` not ``cpu``) nothing is set.
    Returns whether flags were set.
    """
    if "XLA_FLAGS" in os.environ or not _computes_on_cpu():
        return False
    known = known_xla_flags(CPU_XLA_FLAGS)
    if not known:
        return False
    os.environ["XLA_FLAGS"] = " ".join(known)
    return True


def _computes_on_cpu() -> bool:
    """Whether JAX's default backend will be the CPU, decided without initializing JAX."""
    platforms = os.environ.get("JAX_PLATFORMS", os.environ.get("JAX_PLATFORM_NAME", ""))
    if platforms:
        return platforms.split(",")[0].strip().lower() == "cpu"
    plugins = {entry.name.lower() for entry in importlib.metadata.entry_points(group="jax_plugins")}
    plugins |= {name.lower() for name in _plugin_modules()}
    return not any(kind in plugin for plugin in plugins for kind in ACCELERATOR_PLUGINS)


def _plugin_modules() -> list[str]:
    """The modules of the ``jax_plugins`` namespace package (how JAX's CUDA wheels register)."""
    try:
        namespace = importlib.import_module("jax_plugins")
    except ImportError:
        return []
    return [module.name for module in pkgutil.iter_modules(getattr(namespace, "__path__", []))]


def known_xla_flags(flags: Sequence[str]) -> list[str]:
    """The ``--name=value`` flags whose name occurs in the installed jaxlib's shared libraries."""
    names = {flag: flag.lstrip("-").split("=", 1)[0].encode() for flag in flags}
    found: set[bytes] = set()
    folder = Path(importlib.util.find_spec("jaxlib").origin).parent
    for library in sorted(folder.glob("*.so")) + sorted(folder.glob("*.pyd")):
        with (
            library.open("rb") as handle,
            mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) as data,
        ):
            found |= {name for name in names.values() if name not in found and data.find(name) >= 0}
    return [flag for flag, name in names.items() if name in found]


# -- the transition row of the replay buffer: observation (4), action, reward, next (4), terminal
OBSERVATION = slice(0, 4)
ACTION = 4
REWARD = 5
NEXT_OBSERVATION = slice(6, 10)
TERMINAL = 10
TRANSITION_WIDTH = 11

#: Why an agent stopped training (``Record.stop_reason``); 0 while it trains.
STOP_REASONS = {
    0: "training",
    1: "stop value reached",
    2: "episode limit",
    3: "step limit",
}


class Learner(NamedTuple):
    """The networks, their targets and their optimizer states."""

    actor: Params
    critic: Params
    target_actor: Params
    target_critic: Params
    actor_optimizer: optax.OptState
    critic_optimizer: optax.OptState


class ReplayBuffer(NamedTuple):
    """A ring buffer of transitions (Table 3: experience buffer length), preallocated."""

    data: jnp.ndarray  # (capacity, TRANSITION_WIDTH) float32
    position: jnp.ndarray  # int32, where the next transition goes
    size: jnp.ndarray  # int32, how many rows hold transitions


class OUNoise(NamedTuple):
    """The state of the Ornstein-Uhlenbeck noise: its value and its current sigma."""

    value: jnp.ndarray
    sigma: jnp.ndarray


class Episode(NamedTuple):
    """The running episode."""

    env: EnvState
    observation: jnp.ndarray  # (4,)
    total_reward: jnp.ndarray  # the return so far (the scenario's reward, Eq. 13)
    reached_goal: jnp.ndarray  # bool: came within the goal radius of the target


class Record(NamedTuple):
    """Counters and the score-averaging window (Table 4)."""

    total_steps: jnp.ndarray  # int32, environment steps
    episodes: jnp.ndarray  # int32, finished episodes
    gradient_steps: jnp.ndarray  # int32
    recent_returns: jnp.ndarray  # (window,) float32, ring of the last returns
    average_return: jnp.ndarray  # moving average of the last min(episodes, window) returns
    best_average_return: jnp.ndarray  # highest moving average over a full window; -inf if none
    stop_reason: jnp.ndarray  # int32, STOP_REASONS


class Limits(NamedTuple):
    """When an agent stops (Table 4): data, not compiled constants, so that a run can be
    resumed with higher limits and agents of one population can have their own."""

    max_episodes: jnp.ndarray  # int32
    max_total_steps: jnp.ndarray  # int32, 0: no limit
    stop_value: jnp.ndarray  # float32, Table 4's stop training value


#: ``Tracking.next_episode`` when no snapshot is wanted (tracking off, or one waits for the host).
NO_SNAPSHOT = np.iinfo(np.int32).max


class Tracking(NamedTuple):
    """Stability tracking: the snapshot the host analyzes between chunks, and the
    ``best-stable`` agent the host keeps (the program only takes snapshots)."""

    next_episode: jnp.ndarray  # int32: snapshot at the first episode end with episodes >= this
    actor: Params  # the snapshot: the weights at the end of episode ``episode``
    critic: Params
    episode: jnp.ndarray  # int32, -1: no snapshot waiting
    total_steps: jnp.ndarray  # int32, the step counter at the snapshot
    best_actor: Params  # best-stable: the fewest violating starts, then the most goal-or-exit
    best_critic: Params
    best_violating: jnp.ndarray  # int32 violating starts of best-stable (NO_SNAPSHOT: none yet)
    best_navigating: jnp.ndarray  # int32 goal-or-exit starts of best-stable
    best_episode: jnp.ndarray  # int32, -1: none yet


class TrainState(NamedTuple):
    """Everything one agent's training needs to continue (one leading axis per population)."""

    learner: Learner
    best_actor: Params
    best_critic: Params
    buffer: ReplayBuffer
    noise: OUNoise
    episode: Episode
    record: Record
    limits: Limits
    focus: StartFocus
    tracking: Tracking
    key: jnp.ndarray  # uint32 (2,), raw PRNG key data


class StepLog(NamedTuple):
    """What one agent step reports to the host (stacked over a chunk by :meth:`DDPG.run`)."""

    active: jnp.ndarray  # bool: the agent was training during this step
    episode_done: jnp.ndarray  # bool
    episode_return: jnp.ndarray  # the finished episode's return (when episode_done)
    episode_steps: jnp.ndarray  # int32, its length
    outcome: jnp.ndarray  # int32: NONE, EXIT or COLLISION of rollout.OUTCOMES (episode_end)
    reached_goal: jnp.ndarray  # bool
    average_return: jnp.ndarray
    sigma: jnp.ndarray
    learned: jnp.ndarray  # bool: a gradient step was taken
    critic_loss: jnp.ndarray
    actor_loss: jnp.ndarray
    q_value: jnp.ndarray  # mean Q(s, pi(s)) of the mini-batch


# -- the semantics, each a small pure function -----------------------------------------------


def ou_noise_step(noise: OUNoise, key: jax.Array, spec: NoiseSpec, sample_time: float) -> OUNoise:
    """One step of MATLAB's Ornstein-Uhlenbeck action noise (Table 3).

    x <- x + mean_attraction (mean - x) Ts + sigma sqrt(Ts) N(0, 1) with the current sigma (MATLAB's
    "Variance" is this standard deviation), then sigma <- max(sigma (1 - decay_rate), sigma_min).
    """
    gaussian = jax.random.normal(key, noise.value.shape, noise.value.dtype)
    value = (
        noise.value
        + spec.mean_attraction_constant * (spec.mean - noise.value) * sample_time
        + noise.sigma * math.sqrt(sample_time) * gaussian
    )
    sigma = jnp.maximum(noise.sigma * (1.0 - spec.variance_decay_rate), spec.variance_min)
    return OUNoise(value, sigma)


def ou_stationary_std(spec: NoiseSpec, sigma, sample_time: float):
    """The standard deviation of the OU noise's stationary distribution at a constant sigma:
    x <- a x + sigma sqrt(Ts) N(0, 1), a = 1 - theta Ts, has variance sigma^2 Ts / (1 - a^2)."""
    decay = 1.0 - spec.mean_attraction_constant * sample_time
    return sigma * math.sqrt(sample_time / (1.0 - decay * decay))


def episode_start_noise(noise: OUNoise, key: jax.Array, spec: NoiseSpec, sample_time: float):
    """The noise's value at an episode start (``noise.episode_start``): its mean, as in MATLAB,
    or a draw from its stationary distribution at the current sigma."""
    if spec.episode_start == "mean":
        return jnp.full_like(noise.value, spec.mean)
    # folded, so that the reset key's own draw (the episode's start state) is not reused
    gaussian = jax.random.normal(jax.random.fold_in(key, 1), noise.value.shape, noise.value.dtype)
    return spec.mean + ou_stationary_std(spec, noise.sigma, sample_time) * gaussian


def clip_by_tensor_norm(threshold: float) -> optax.GradientTransformation:
    """MATLAB's gradient threshold method "l2norm": each parameter tensor's gradient is rescaled
    on its own to an L2 norm of at most ``threshold`` (Tables 1-2, gradient threshold)."""

    def clip(gradient):
        norm = jnp.sqrt(jnp.sum(gradient * gradient))
        scale = jnp.where(norm > threshold, threshold / jnp.maximum(norm, 1e-30), 1.0)
        return gradient * scale

    def update(updates, state, params=None):
        del params
        return jax.tree_util.tree_map(clip, updates), state

    return optax.GradientTransformation(lambda params: optax.EmptyState(), update)


def regularize_and_clip(spec: NetworkTrainingSpec) -> optax.GradientTransformation:
    """gradient + l2_regularization_factor * w (weights, not biases: MATLAB's L2 regularization,
    coupled), then each tensor clipped to the gradient threshold (Tables 1-2)."""
    return optax.chain(
        optax.add_decayed_weights(spec.l2_regularization_factor, mask=weight_mask),
        clip_by_tensor_norm(spec.gradient_threshold),
    )


def optimizer(spec: NetworkTrainingSpec) -> optax.GradientTransformation:
    """A network's optimizer (Tables 1-2): :func:`regularize_and_clip`, then Adam (MATLAB's
    defaults: gradient decay 0.9, squared gradient decay 0.999, epsilon 1e-8) with the learn rate.
    """
    return optax.chain(
        regularize_and_clip(spec),
        optax.scale_by_adam(b1=0.9, b2=0.999, eps=1e-8),
        optax.scale(-spec.learn_rate),
    )


def soft_update(target: Params, online: Params, smooth_factor: float) -> Params:
    """target <- tau online + (1 - tau) target (Table 3, target smooth factor)."""
    return optax.incremental_update(online, target, smooth_factor)


def empty_buffer(capacity: int) -> ReplayBuffer:
    data = jnp.zeros((capacity, TRANSITION_WIDTH), jnp.float32)
    return ReplayBuffer(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def buffer_add(buffer: ReplayBuffer, row: jnp.ndarray, write: jnp.ndarray) -> ReplayBuffer:
    """Add one transition at the ring position when ``write``; else leave the buffer as it is.

    Only one row is touched either way, so that an agent that has stopped costs no copy.
    """
    capacity = buffer.data.shape[0]
    old = jax.lax.dynamic_index_in_dim(buffer.data, buffer.position, keepdims=False)
    row = jnp.where(write, row, old)
    data = jax.lax.dynamic_update_index_in_dim(buffer.data, row, buffer.position, 0)
    position = jnp.where(write, (buffer.position + 1) % capacity, buffer.position)
    size = jnp.where(write, jnp.minimum(buffer.size + 1, capacity), buffer.size)
    return ReplayBuffer(data, position.astype(jnp.int32), size.astype(jnp.int32))


def buffer_sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> jnp.ndarray:
    """A mini-batch of rows drawn uniformly, with replacement, from the filled part."""
    indices = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jnp.take(buffer.data, indices, axis=0)


def moving_average(recent_returns: jnp.ndarray, episodes: jnp.ndarray) -> jnp.ndarray:
    """Mean of the last min(episodes, window) returns held in the ring ``recent_returns``."""
    window = recent_returns.shape[0]
    count = jnp.minimum(episodes, window)
    filled = jnp.arange(window) < count
    return jnp.sum(jnp.where(filled, recent_returns, 0.0)) / jnp.maximum(count, 1)


def limits_of(training: TrainingSpec) -> Limits:
    """One agent's limits from a preset's training options (Table 4)."""
    return Limits(
        jnp.asarray(training.max_episodes, jnp.int32),
        jnp.asarray(training.max_total_steps, jnp.int32),
        jnp.asarray(training.stop_training_value, jnp.float32),
    )


def episode_end(outcome: int) -> str:
    """How a finished episode ended, as progress.csv names it: ``collision`` or ``exit``
    (:data:`~lyapunav.rollout.OUTCOMES`), or ``truncated``: still running (``NONE``) when it
    reached the step limit (Table 4), the only other way an episode ends."""
    return "truncated" if outcome == NONE else OUTCOMES[outcome]


def stop_reason(episodes, total_steps, criterion_met, limits: Limits) -> jnp.ndarray:
    """Why an agent stops (:data:`STOP_REASONS`), 0 while it trains: the stop criterion first,
    then the episode limit (Table 4), then the step limit."""
    step_limit = (limits.max_total_steps > 0) & (total_steps >= limits.max_total_steps)
    return jnp.select(
        [criterion_met, episodes >= limits.max_episodes, step_limit], [1, 2, 3], 0
    ).astype(jnp.int32)


def _where(condition: jnp.ndarray, new, old):
    return jax.tree_util.tree_map(lambda a, b: jnp.where(condition, a, b), new, old)


def fresh_tracking(actor: Params, critic: Params) -> Tracking:
    """No snapshot and no best-stable agent yet; tracking off until the host arms it."""
    return Tracking(
        next_episode=jnp.asarray(NO_SNAPSHOT, jnp.int32),
        actor=actor,
        critic=critic,
        episode=jnp.asarray(-1, jnp.int32),
        total_steps=jnp.asarray(0, jnp.int32),
        best_actor=actor,
        best_critic=critic,
        best_violating=jnp.asarray(NO_SNAPSHOT, jnp.int32),
        best_navigating=jnp.asarray(-1, jnp.int32),
        best_episode=jnp.asarray(-1, jnp.int32),
    )


def take_snapshot(tracking: Tracking, learner: Learner, record: Record, done) -> Tracking:
    """Keep the weights at the first episode end at or after ``next_episode`` once learning has
    started (before the first gradient step the weights are still those the run started with)."""
    take = done & (record.episodes >= tracking.next_episode) & (record.gradient_steps > 0)
    return tracking._replace(
        next_episode=jnp.where(take, NO_SNAPSHOT, tracking.next_episode),
        actor=_where(take, learner.actor, tracking.actor),
        critic=_where(take, learner.critic, tracking.critic),
        episode=jnp.where(take, record.episodes, tracking.episode),
        total_steps=jnp.where(take, record.total_steps, tracking.total_steps),
    )


def _stacked(tree, size: int):
    return jax.tree_util.tree_map(
        lambda leaf: jnp.broadcast_to(leaf, (size, *jnp.shape(leaf))), tree
    )


# -- the trainer -------------------------------------------------------------------------------


def preset_networks(preset: Preset, scenario: Scenario) -> Networks:
    """The actor and critic a preset trains on a scenario (Tables 1-2, the preset's widths,
    input scaling and action encoding)."""
    return Networks(
        input_scaling(scenario, preset.inputs.observation_scaling),
        preset.actor.hidden_units or ACTOR_HIDDEN,
        preset.critic.hidden_units or CRITIC_HIDDEN,
        preset.inputs.action_encoding,
    )


class DDPG:
    """The compiled DDPG trainer for one preset and one scenario.

    ``init_population(seeds)`` makes the batched :class:`TrainState` of independent agents;
    ``run(state, steps)`` advances each of them by ``steps`` agent steps (a compiled scan).
    """

    def __init__(
        self, preset: Preset, scenario: Scenario | str | None = None, focused: bool = False
    ):
        self.preset = preset
        self.scenario = Scenario.resolve(scenario)
        self.networks = preset_networks(preset, self.scenario)
        self.scaling = self.networks.scaling
        self.env = NavigationFunctional(self.scenario, preset.training.max_steps_per_episode)
        #: whether episodes may start from a focus (:mod:`lyapunav.guided.focus`); without, the
        #: program
        #: draws from the scenario's start distribution only, and ``state.focus`` is ignored
        self.focused = bool(focused)
        self.actor_optimizer = optimizer(preset.actor)
        self.critic_optimizer = optimizer(preset.critic)
        self._init_population = jax.jit(jax.vmap(self.init))
        self.run = jax.jit(self._run, static_argnums=1, donate_argnums=0)
        self._start_from = jax.jit(self._start_from_impl)

    # -- state --------------------------------------------------------------------------------
    def init(self, seed: jnp.ndarray, focus: StartFocus | None = None) -> TrainState:
        """A fresh agent for ``seed``: Glorot networks, targets equal to them, an empty buffer;
        its episodes start from the scenario's start distribution unless ``focus`` says else."""
        focus = no_focus() if focus is None else focus
        network_key, reset_key, key = jax.random.split(jax.random.key(seed), 3)
        actor, critic = self.networks.init(network_key)
        learner = self.learner(actor, critic)
        env_state, observation = self.env.reset_to(self.training_start(focus, reset_key))
        window = self.preset.training.score_averaging_window_length
        zero = jnp.zeros((), jnp.int32)
        limits = self.limits()
        return TrainState(
            learner=learner,
            best_actor=actor,
            best_critic=critic,
            buffer=empty_buffer(self.preset.agent.experience_buffer_length),
            noise=self._first_noise(reset_key),
            episode=Episode(env_state, observation, jnp.zeros(()), jnp.zeros((), bool)),
            record=Record(
                total_steps=zero,
                episodes=zero,
                gradient_steps=zero,
                recent_returns=jnp.zeros((window,), jnp.float32),
                average_return=jnp.zeros((), jnp.float32),
                best_average_return=jnp.asarray(-jnp.inf, jnp.float32),
                stop_reason=stop_reason(zero, zero, jnp.asarray(False), limits),
            ),
            limits=limits,
            focus=focus,
            tracking=fresh_tracking(actor, critic),
            key=jax.random.key_data(key),
        )

    def _first_noise(self, key: jax.Array) -> OUNoise:
        """The noise of the first episode: the preset's sigma, the value of an episode start."""
        spec, sample_time = self.preset.agent.noise, self.preset.agent.sample_time
        sigma = jnp.asarray(spec.variance, jnp.float32)
        mean = OUNoise(jnp.asarray(spec.mean, jnp.float32), sigma)
        return OUNoise(episode_start_noise(mean, key, spec, sample_time), sigma)

    def training_start(self, focus: StartFocus, key: jax.Array) -> jnp.ndarray:
        """A new episode's start: :func:`lyapunav.guided.focus.training_start` for a focused
        trainer,
        else the scenario's distribution (the same draw for the same key)."""
        if self.focused:
            return training_start(self.scenario, focus, key)
        return sample_start(self.scenario, key)

    def learner(self, actor: Params, critic: Params) -> Learner:
        """Networks with targets equal to them and fresh optimizer states."""
        return Learner(
            actor,
            critic,
            actor,
            critic,
            self.actor_optimizer.init(actor),
            self.critic_optimizer.init(critic),
        )

    def limits(self) -> Limits:
        """The preset's limits for one agent (Table 4)."""
        return limits_of(self.preset.training)

    def init_population(self, seeds: Sequence[int], focus: StartFocus | None = None) -> TrainState:
        """Independent agents, one per seed, stacked along a leading axis (``focus`` for all)."""
        focus = no_focus() if focus is None else focus
        seeds = jnp.asarray(np.asarray(seeds, np.uint32))
        return self._init_population(seeds, _stacked(focus, seeds.shape[0]))

    def start_from(self, state: TrainState, actor: Params, critic: Params) -> TrainState:
        """The population continuing one trained agent: every member starts from ``actor`` and
        ``critic`` (targets equal to them, fresh optimizer states) and keeps its own noise,
        buffer and episodes. Compiled, so that each copy of the weights is its own buffer (the
        training chunk donates the state)."""
        return self._start_from(state, actor, critic)

    def _start_from_impl(self, state: TrainState, actor: Params, critic: Params) -> TrainState:
        size = state.record.episodes.shape[0]
        actor, critic = _stacked(actor, size), _stacked(critic, size)
        learner = jax.vmap(self.learner)(actor, critic)
        tracking = jax.vmap(fresh_tracking)(actor, critic)
        return state._replace(
            learner=learner, best_actor=actor, best_critic=critic, tracking=tracking
        )

    # -- one gradient step --------------------------------------------------------------------
    def update(
        self, learner: Learner, batch: jnp.ndarray, anchor: Params | None = None
    ) -> tuple[Learner, jnp.ndarray]:
        """One DDPG gradient step on a mini-batch: critic, actor, then soft target update.

        With ``agent.anchor_weight`` w > 0 the actor's loss gains w mean((pi(s) - pi_a(s))^2),
        pi_a the ``anchor`` actor (a trust region around it; the difference is the angle between
        the directions for the ``direction`` encoding). Returns the new learner and
        (critic loss, actor loss, mean Q(s, pi(s))).
        """
        agent = self.preset.agent
        actor_apply, critic_apply = self.networks.actor_apply, self.networks.critic_apply
        observation, action = batch[:, OBSERVATION], batch[:, ACTION]
        reward, terminal = batch[:, REWARD], batch[:, TERMINAL]
        next_observation = batch[:, NEXT_OBSERVATION]
        next_value = critic_apply(
            learner.target_critic,
            next_observation,
            actor_apply(learner.target_actor, next_observation),
        )
        target = reward + agent.discount_factor * (1.0 - terminal) * next_value

        def critic_loss(critic):
            return 0.5 * jnp.mean((critic_apply(critic, observation, action) - target) ** 2)

        critic_value, gradient = jax.value_and_grad(critic_loss)(learner.critic)
        step, critic_optimizer = self.critic_optimizer.update(
            gradient, learner.critic_optimizer, learner.critic
        )
        critic = optax.apply_updates(learner.critic, step)

        anchored = agent.anchor_weight > 0 and anchor is not None
        anchor_action = actor_apply(anchor, observation) if anchored else None

        def actor_loss(actor):
            action = actor_apply(actor, observation)
            q_value = jnp.mean(critic_apply(critic, observation, action))
            loss = -q_value
            if anchored:
                gap = self.action_difference(action, anchor_action)
                loss = loss + agent.anchor_weight * jnp.mean(gap**2)
            return loss, q_value

        (actor_value, q_value), gradient = jax.value_and_grad(actor_loss, has_aux=True)(
            learner.actor
        )
        step, actor_optimizer = self.actor_optimizer.update(
            gradient, learner.actor_optimizer, learner.actor
        )
        actor = optax.apply_updates(learner.actor, step)
        tau = agent.target_smooth_factor
        new = Learner(
            actor,
            critic,
            soft_update(learner.target_actor, actor, tau),
            soft_update(learner.target_critic, critic, tau),
            actor_optimizer,
            critic_optimizer,
        )
        return new, jnp.stack([critic_value, actor_value, q_value])

    # -- one agent step -----------------------------------------------------------------------
    def stored_reward(self, reward: jnp.ndarray) -> jnp.ndarray:
        """The reward as the critic sees it: scaled, then clipped (``agent.reward_*``)."""
        agent = self.preset.agent
        scaled = reward * agent.reward_scale
        return jnp.minimum(scaled, agent.reward_clip) if agent.reward_clip > 0 else scaled

    def _criterion(self, done, episode_return, average, episodes, value) -> jnp.ndarray:
        """Table 4's stop criterion, checked at episode ends."""
        met = {
            "AverageReward": average >= value,
            "EpisodeReward": episode_return >= value,
            "EpisodeCount": episodes >= value,
            "None": jnp.asarray(False),
        }[self.preset.training.stop_training_criteria]
        return done & met

    def _finish_episode(
        self, record: Record, limits: Limits, done, episode_return
    ) -> tuple[Record, jnp.ndarray]:
        window = record.recent_returns.shape[0]
        slot = record.episodes % window
        recent = jnp.where(
            done, record.recent_returns.at[slot].set(episode_return), record.recent_returns
        )
        episodes = record.episodes + done.astype(jnp.int32)
        average = jnp.where(done, moving_average(recent, episodes), record.average_return)
        improved = done & (episodes >= window) & (average > record.best_average_return)
        total_steps = record.total_steps + 1
        met = self._criterion(done, episode_return, average, episodes, limits.stop_value)
        new = Record(
            total_steps=total_steps,
            episodes=episodes,
            gradient_steps=record.gradient_steps,
            recent_returns=recent,
            average_return=average,
            best_average_return=jnp.where(improved, average, record.best_average_return),
            stop_reason=stop_reason(episodes, total_steps, met, limits),
        )
        return new, improved

    def noisy_action(self, greedy: jnp.ndarray, noise: jnp.ndarray) -> jnp.ndarray:
        """The action taken: greedy + noise clipped to [-pi, pi] (Table 3), or, for the
        ``direction`` encoding, wrapped into [-pi, pi) (the same direction)."""
        if self.preset.inputs.action_encoding == "direction":
            return wrap_angle(greedy + noise)
        return jnp.clip(greedy + noise, -ACTION_BOUND, ACTION_BOUND)

    def action_difference(self, action: jnp.ndarray, other: jnp.ndarray) -> jnp.ndarray:
        """action - other; for the ``direction`` encoding the angle between the two directions,
        in [-pi, pi)."""
        if self.preset.inputs.action_encoding == "direction":
            return wrap_angle(action - other)
        return action - other

    def step(self, state: TrainState) -> tuple[TrainState, StepLog]:
        """One agent step of one agent (see the module docstring); a no-op once it has stopped."""
        agent = self.preset.agent
        key, noise_key, batch_key, reset_key = jax.random.split(
            jax.random.wrap_key_data(state.key), 4
        )
        active = state.record.stop_reason == 0
        episode = state.episode
        learner = state.learner

        noise = ou_noise_step(state.noise, noise_key, agent.noise, agent.sample_time)
        greedy = self.networks.actor_apply(learner.actor, episode.observation)
        action = self.noisy_action(greedy, noise.value)
        result = self.env.step(episode.env, action)
        transition = jnp.concatenate(
            [
                episode.observation,
                jnp.stack([action, self.stored_reward(result.reward)]),
                result.observation,
                result.terminated.astype(jnp.float32)[None],
            ]
        )
        buffer = buffer_add(state.buffer, transition, active)

        warm_start = min(agent.warm_start_steps, agent.experience_buffer_length)
        learn = active & (buffer.size >= max(agent.mini_batch_size, warm_start))
        updated, losses = self.update(
            learner,
            buffer_sample(buffer, batch_key, agent.mini_batch_size),
            state.tracking.best_actor if agent.anchor_weight > 0 else None,
        )
        learner = _where(learn, updated, learner)

        done = result.terminated | result.truncated
        episode_return = episode.total_reward + result.reward
        reached_goal = episode.reached_goal | result.info.goal
        record, improved = self._finish_episode(state.record, state.limits, done, episode_return)
        record = record._replace(gradient_steps=record.gradient_steps + learn.astype(jnp.int32))

        start_env, start_observation = self.env.reset_to(
            self.training_start(state.focus, reset_key)
        )
        next_episode = _where(
            done,
            Episode(start_env, start_observation, jnp.zeros(()), jnp.zeros((), bool)),
            Episode(result.state, result.observation, episode_return, reached_goal),
        )
        start_noise = episode_start_noise(noise, reset_key, agent.noise, agent.sample_time)
        noise = noise._replace(value=jnp.where(done, start_noise, noise.value))
        new_state = TrainState(
            learner=learner,
            best_actor=_where(improved, learner.actor, state.best_actor),
            best_critic=_where(improved, learner.critic, state.best_critic),
            buffer=buffer,
            noise=noise,
            episode=next_episode,
            record=record,
            limits=state.limits,
            focus=state.focus,
            tracking=take_snapshot(state.tracking, learner, record, active & done),
            key=jax.random.key_data(key),
        )
        small = _where(active, new_state._replace(buffer=state.buffer), state)
        outcome = jnp.select([result.info.collision, result.info.exit], [COLLISION, EXIT], NONE)
        log = StepLog(
            active=active,
            episode_done=active & done,
            episode_return=episode_return,
            episode_steps=result.state.steps,
            outcome=outcome.astype(jnp.int32),
            reached_goal=reached_goal,
            average_return=record.average_return,
            sigma=noise.sigma,
            learned=learn,
            critic_loss=losses[0],
            actor_loss=losses[1],
            q_value=losses[2],
        )
        return small._replace(buffer=buffer), log

    # -- a chunk of steps for the population --------------------------------------------------
    def _run(self, state: TrainState, steps: int) -> tuple[TrainState, StepLog]:
        def body(carry, _):
            return jax.vmap(self.step)(carry)

        return jax.lax.scan(body, state, None, length=steps)

"""DDPG with the semantics of MATLAB's Reinforcement Learning Toolbox (Tables 3-4, SPEC.md),
compiled into one program that trains a population of independent agents at once.

One *agent step* (:meth:`DDPG.step`) is, as in MATLAB's ``train``:

1. action = clip(actor(observation) + OU noise, -pi, pi) (wrapped into [-pi, pi) instead for the
   ``direction`` encoding, :meth:`DDPG.noisy_action`); the noise's sigma then decays
   (Table 3, :func:`~lyapunav.training.noise.ou_noise_step`);
2. one environment step (Eqs. 4-13, :class:`lyapunav.env.navigation.NavigationFunctional`);
3. the transition enters the ring buffer (Table 3's experience buffer,
   :func:`~lyapunav.training.replay.buffer_add`);
4. once the buffer holds a mini-batch (and ``warm_start_steps`` transitions), one gradient step
   on a uniformly sampled mini-batch: critic, then actor, then the soft target update
   (:meth:`DDPG.update`);
5. episode bookkeeping: at an episode's end (collision, leaving the area, or
   ``max_steps_per_episode`` steps) its return enters the score-averaging window, the stop
   criterion is checked (Table 4) and a new episode starts where the trainer's start sampler
   draws it (:mod:`lyapunav.training.starts`; by default the scenario's start distribution),
   with the noise back at its mean; at the first episode end at or after the episode the host
   asked for, the weights are kept as a snapshot for the host to look at between chunks
   (:mod:`lyapunav.training.snapshots`).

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
  it, ``reward_scale`` * r clipped at ``reward_clip`` (1 and none in the paper), less the
  clearance shaping near the obstacles (``clearance_*``, off in every preset); the returns that
  are reported and stopped on are the scenario's own (Eq. 13).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lyapunav.dynamics import wrap_angle
from lyapunav.env.navigation import EnvState, NavigationFunctional
from lyapunav.networks import (
    ACTION_BOUND,
    ACTOR_HIDDEN,
    CRITIC_HIDDEN,
    Networks,
    Params,
    input_scaling,
)
from lyapunav.rollout import COLLISION, EXIT, NONE
from lyapunav.scenario import Scenario
from lyapunav.training.noise import OUNoise, episode_start_noise, ou_noise_step
from lyapunav.training.optimizers import optimizer
from lyapunav.training.population import stacked, tree_where
from lyapunav.training.presets import Preset
from lyapunav.training.record import (
    Limits,
    MemberSettings,
    Record,
    limits_of,
    member_settings_of,
    moving_average,
    stop_reason,
)
from lyapunav.training.replay import (
    ReplayBuffer,
    buffer_add,
    buffer_sample,
    empty_buffer,
)
from lyapunav.training.snapshots import Snapshots, fresh_snapshots, take_snapshot
from lyapunav.training.starts import StartDraw, scenario_start
from lyapunav.training.update import GradientStep, Learner

#: The PRNG stream (folded into an agent's key) of its twin critic's initial weights.
TWIN_CRITIC_STREAM = 1


class Episode(NamedTuple):
    """The running episode."""

    env: EnvState
    observation: jnp.ndarray  # (4,)
    total_reward: jnp.ndarray  # the return so far (the scenario's reward, Eq. 13)
    reached_goal: jnp.ndarray  # bool: came within the goal radius of the target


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
    member: MemberSettings  # the trust region's weight, where the noise starts (data)
    starts: Any  # the start sampler's state (lyapunav.training.starts)
    snapshots: Snapshots  # the weights kept for the host (lyapunav.training.snapshots)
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
        self,
        preset: Preset,
        scenario: Scenario | str | None = None,
        starts: StartDraw = scenario_start,
        trust_region: bool | None = None,
    ):
        self.preset = preset
        #: whether the program has the trust region's term (default: ``agent.anchor_weight`` >
        #: 0); its weight is data (:class:`~lyapunav.training.record.MemberSettings`), so agents
        #: with and without it (weight 0) run one program
        self.trust_region = preset.agent.anchor_weight > 0 if trust_region is None else trust_region
        self.scenario = Scenario.resolve(scenario)
        self.networks = preset_networks(preset, self.scenario)
        self.scaling = self.networks.scaling
        self.env = NavigationFunctional(self.scenario, preset.training.max_steps_per_episode)
        #: where episodes start: ``starts(start_scenario, state.starts, key)``
        #: (lyapunav.training.starts), with the start distribution the preset chooses
        self.draw_start = starts
        self.start_scenario = (
            self.scenario.with_starts_over_area()
            if preset.training.starts == "area"
            else self.scenario
        )
        #: whether the networks read the heading (``inputs.heading``; else its weights stay 0)
        self.heading = preset.inputs.heading == "observed"
        self.actor_optimizer = optimizer(preset.actor, self.heading)
        self.critic_optimizer = optimizer(preset.critic, self.heading)
        #: one gradient step (lyapunav.training.update: DDPG, with TD3's options)
        self.gradient_step = GradientStep(
            preset.agent,
            self.networks,
            self.actor_optimizer,
            self.critic_optimizer,
            self.noisy_action,
            self.action_difference,
        )
        #: ``update(learner, batch, anchor=None, key=None, update_actor=True)``: one gradient step
        #: on a mini-batch (critic, actor, soft target update; the anchor's trust region with
        #: ``agent.anchor_weight``), returning the new learner and (critic loss, actor loss,
        #: mean Q(s, pi(s)))
        self.update = self.gradient_step
        self._init_population = jax.jit(jax.vmap(self.init))
        self._fresh_networks = jax.jit(jax.vmap(self.fresh_networks))
        self.run = jax.jit(self._run, static_argnums=1, donate_argnums=0)
        self._start_from = jax.jit(self._start_from_impl)

    # -- state --------------------------------------------------------------------------------
    def fresh_networks(self, seed: jnp.ndarray) -> tuple[Params, Params]:
        """The Glorot-initialized actor and critic of a fresh agent for ``seed``.

        A program of its own, which depends only on the networks: the trainers of every preset
        with the same networks share it (most of the compile time of :meth:`init_population`).
        """
        network_key, _, _ = jax.random.split(jax.random.key(seed), 3)
        return self.networks.init(network_key, self.heading)

    def fresh_twin_critic(self, key: jax.Array) -> Params:
        """With ``agent.twin_critics``, a Glorot-initialized second critic (from its own stream
        of ``key``); else none (``()``)."""
        if not self.preset.agent.twin_critics:
            return ()
        return self.networks.init(jax.random.fold_in(key, TWIN_CRITIC_STREAM), self.heading)[1]

    def init(
        self,
        seed: jnp.ndarray,
        starts: Any = (),
        networks: tuple[Params, Params] | None = None,
        member: MemberSettings | None = None,
    ) -> TrainState:
        """A fresh agent for ``seed``: Glorot networks (``networks``, from
        :meth:`fresh_networks`, if given), targets equal to them, an empty buffer; its episodes
        start where the start sampler draws them with the state ``starts``; ``member``: its
        settings that are data (default: the trainer's preset's)."""
        _, reset_key, key = jax.random.split(jax.random.key(seed), 3)
        member = member_settings_of(self.preset.agent) if member is None else member
        actor, critic = self.fresh_networks(seed) if networks is None else networks
        learner = self.learner(actor, critic, self.fresh_twin_critic(jax.random.key(seed)))
        env_state, observation = self.env.reset_to(self.training_start(starts, reset_key))
        window = self.preset.training.score_averaging_window_length
        zero = jnp.zeros((), jnp.int32)
        limits = self.limits()
        return TrainState(
            learner=learner,
            best_actor=actor,
            best_critic=critic,
            buffer=empty_buffer(self.preset.agent.experience_buffer_length),
            noise=self._first_noise(reset_key, member.stationary_noise_start),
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
            member=member,
            starts=starts,
            snapshots=fresh_snapshots(actor, critic),
            key=jax.random.key_data(key),
        )

    def _first_noise(self, key: jax.Array, stationary: jnp.ndarray) -> OUNoise:
        """The noise of the first episode: the preset's sigma, the value of an episode start."""
        spec, sample_time = self.preset.agent.noise, self.preset.agent.sample_time
        sigma = jnp.asarray(spec.variance, jnp.float32)
        mean = OUNoise(jnp.asarray(spec.mean, jnp.float32), sigma)
        return OUNoise(episode_start_noise(mean, key, spec, sample_time, stationary), sigma)

    def training_start(self, starts: Any, key: jax.Array) -> jnp.ndarray:
        """A new episode's start, drawn by the start sampler with its state ``starts``: over
        the area for a share ``training.area_share`` of the episodes when the preset's starts
        are ``area``, else (and for the others) from the scenario's start distribution."""
        share = self.preset.training.area_share
        if self.start_scenario is self.scenario or share >= 1.0:
            return self.draw_start(self.start_scenario, starts, key)
        area_key, scenario_key, choice_key = jax.random.split(key, 3)
        over_area = self.draw_start(self.start_scenario, starts, area_key)
        from_scenario = self.draw_start(self.scenario, starts, scenario_key)
        return jnp.where(jax.random.uniform(choice_key) < share, over_area, from_scenario)

    def learner(self, actor: Params, critic: Params, twin_critic: Params = ()) -> Learner:
        """Networks with targets equal to them and fresh optimizer states (and the twin critic's,
        with ``agent.twin_critics``)."""
        return self.gradient_step.learner(actor, critic, twin_critic)

    def limits(self) -> Limits:
        """The preset's limits for one agent (Table 4)."""
        return limits_of(self.preset.training)

    def init_population(
        self, seeds: Sequence[int], starts: Any = (), member: MemberSettings | None = None
    ) -> TrainState:
        """Independent agents, one per seed, stacked along a leading axis; ``starts``: the start
        sampler's state, the same for all; ``member``: the settings that are data (default: the
        preset's), the same for all or one per seed (a leading axis)."""
        seeds = jnp.asarray(np.asarray(seeds, np.uint32))
        networks = self._fresh_networks(seeds)
        size = seeds.shape[0]
        member = member_settings_of(self.preset.agent) if member is None else member
        if jnp.ndim(member.anchor_weight) == 0:
            member = stacked(member, size)
        return self._init_population(seeds, stacked(starts, size), networks, member)

    def start_from(self, state: TrainState, actor: Params, critic: Params) -> TrainState:
        """The population continuing one trained agent: every member starts from ``actor`` and
        ``critic`` (targets equal to them, fresh optimizer states) and keeps its own noise,
        buffer and episodes; with ``agent.twin_critics`` the twin critic starts fresh (an agent
        keeps one critic). Compiled, so that each copy of the weights is its own buffer (the
        training chunk donates the state)."""
        return self._start_from(state, actor, critic)

    def _start_from_impl(self, state: TrainState, actor: Params, critic: Params) -> TrainState:
        size = state.record.episodes.shape[0]
        actor, critic = stacked(actor, size), stacked(critic, size)
        twin = jax.vmap(lambda key: self.fresh_twin_critic(jax.random.wrap_key_data(key)))(
            state.key
        )
        learner = jax.vmap(self.learner)(actor, critic, twin)
        snapshots = jax.vmap(fresh_snapshots)(actor, critic)
        return state._replace(
            learner=learner, best_actor=actor, best_critic=critic, snapshots=snapshots
        )

    # -- one agent step -----------------------------------------------------------------------
    def stored_reward(self, reward: jnp.ndarray, obstacle_distance: jnp.ndarray) -> jnp.ndarray:
        """The reward as the critic sees it: scaled, then clipped (``agent.reward_*``), less the
        clearance shaping at the state reached (``agent.clearance_*``)."""
        agent = self.preset.agent
        scaled = reward * agent.reward_scale
        stored = jnp.minimum(scaled, agent.reward_clip) if agent.reward_clip > 0 else scaled
        if agent.clearance_penalty == 0 or agent.clearance_margin == 0:
            return stored
        clearance = obstacle_distance - self.scenario.collision_distance
        closeness = jnp.clip(1.0 - clearance / agent.clearance_margin, 0.0, 1.0)
        return stored - agent.clearance_penalty * closeness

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

    def fit(
        self, learner: Learner, buffer: Any, state: TrainState, key: jax.Array, learn: jnp.ndarray
    ) -> tuple[Learner, jnp.ndarray]:
        """``agent.gradient_steps`` gradient steps where ``learn``, each on its own mini-batch
        (the first drawn with ``key`` itself); the losses are the last step's."""
        agent = self.preset.agent
        anchor = (state.snapshots.best_actor, state.member.anchor_weight)
        anchor = anchor if self.trust_region else None
        delay = agent.policy_delay
        losses = jnp.zeros(3)
        for index in range(agent.gradient_steps):
            batch_key = key if index == 0 else jax.random.fold_in(key, 1 + index)
            count = state.record.gradient_steps + index
            updated, losses = self.update(
                learner,
                buffer_sample(buffer, batch_key, agent.mini_batch_size),
                anchor,
                jax.random.fold_in(batch_key, 1) if agent.target_policy_noise > 0 else None,
                count % delay == 0 if delay > 1 else True,
            )
            learner = tree_where(learn, updated, learner)
        return learner, losses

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
                jnp.stack(
                    [action, self.stored_reward(result.reward, result.info.obstacle_distance)]
                ),
                result.observation,
                result.terminated.astype(jnp.float32)[None],
            ]
        )
        buffer = buffer_add(state.buffer, transition, active)

        warm_start = min(agent.warm_start_steps, agent.experience_buffer_length)
        learn = active & (buffer.size >= max(agent.mini_batch_size, warm_start))
        learner, losses = self.fit(learner, buffer, state, batch_key, learn)

        done = result.terminated | result.truncated
        episode_return = episode.total_reward + result.reward
        reached_goal = episode.reached_goal | result.info.goal
        record, improved = self._finish_episode(state.record, state.limits, done, episode_return)
        learned = agent.gradient_steps * learn.astype(jnp.int32)
        record = record._replace(gradient_steps=record.gradient_steps + learned)

        start_env, start_observation = self.env.reset_to(
            self.training_start(state.starts, reset_key)
        )
        next_episode = tree_where(
            done,
            Episode(start_env, start_observation, jnp.zeros(()), jnp.zeros((), bool)),
            Episode(result.state, result.observation, episode_return, reached_goal),
        )
        start_noise = episode_start_noise(
            noise, reset_key, agent.noise, agent.sample_time, state.member.stationary_noise_start
        )
        noise = noise._replace(value=jnp.where(done, start_noise, noise.value))
        new_state = TrainState(
            learner=learner,
            best_actor=tree_where(improved, learner.actor, state.best_actor),
            best_critic=tree_where(improved, learner.critic, state.best_critic),
            buffer=buffer,
            noise=noise,
            episode=next_episode,
            record=record,
            limits=state.limits,
            member=state.member,
            starts=state.starts,
            snapshots=take_snapshot(
                state.snapshots, learner.actor, learner.critic, record, active & done
            ),
            key=jax.random.key_data(key),
        )
        small = tree_where(active, new_state._replace(buffer=state.buffer), state)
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

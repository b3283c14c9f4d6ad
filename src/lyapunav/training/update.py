"""One gradient step of the learner: DDPG's (Table 3, :mod:`lyapunav.training.ddpg`), with
TD3's three changes to it as preset options.

DDPG: the critic's loss is 0.5 mean((y - Q(s, a))^2) with y = r + gamma (1 - terminal)
Q'(s', pi'(s')); the actor's loss is -mean(Q(s, pi(s))) with the critic just updated (plus the
trust region of ``agent.anchor_weight``); then both targets move by the soft update (tau).

TD3 (Fujimoto, van Hoof and Meger, "Addressing Function Approximation Error in Actor-Critic
Methods", ICML 2018), each off in the paper's DDPG and in every shipped preset but where set:

- ``agent.twin_critics``: clipped double Q-learning. A second critic Q2, with its own target and
  optimizer, learns from the same target y = r + gamma (1 - terminal) min(Q1', Q2')(s', a'), which
  counters the critic's overestimation. The actor follows Q1, and the agent keeps Q1 (what is
  saved, and what ``--value critic`` reads).
- ``agent.target_policy_noise`` sigma > 0: target policy smoothing, a' = pi'(s') + clip(eps, -c,
  c), eps ~ N(0, sigma^2) per transition, c = ``agent.target_noise_clip``, then clipped to
  [-pi, pi] (wrapped, for the ``direction`` encoding: the same direction), as the taken actions.
- ``agent.policy_delay`` d > 1: the actor and both targets are updated on every d-th gradient
  step only; the critics on every step.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from lyapunav.networks import Networks
from lyapunav.training.optimizers import soft_update
from lyapunav.training.population import tree_where
from lyapunav.training.presets import AgentSpec
from lyapunav.training.replay import ACTION, NEXT_OBSERVATION, OBSERVATION, REWARD, TERMINAL

Params = Any
#: The trust region's anchor: (the actor to stay near, the weight of the distance to it).
Anchor = tuple[Params, jnp.ndarray | float]


class Learner(NamedTuple):
    """The networks, their targets and their optimizer states; the twin critic's three are
    empty (``()``) unless ``agent.twin_critics``."""

    actor: Params
    critic: Params
    target_actor: Params
    target_critic: Params
    actor_optimizer: optax.OptState
    critic_optimizer: optax.OptState
    twin_critic: Params = ()
    target_twin_critic: Params = ()
    twin_critic_optimizer: optax.OptState = ()


@dataclass(frozen=True)
class GradientStep:
    """The gradient step of one preset's agent options on its networks (module docstring).

    ``bounded(action, noise)``: an action plus noise, brought within the action bounds as the
    taken actions are; ``difference(action, other)``: the trust region's action difference.
    """

    agent: AgentSpec
    networks: Networks
    actor_optimizer: optax.GradientTransformation
    critic_optimizer: optax.GradientTransformation
    bounded: Callable[[jnp.ndarray, jnp.ndarray], jnp.ndarray]
    difference: Callable[[jnp.ndarray, jnp.ndarray], jnp.ndarray]

    def learner(self, actor: Params, critic: Params, twin_critic: Params = ()) -> Learner:
        """Networks with targets equal to them and fresh optimizer states."""
        twin = self.agent.twin_critics
        return Learner(
            actor,
            critic,
            actor,
            critic,
            self.actor_optimizer.init(actor),
            self.critic_optimizer.init(critic),
            twin_critic if twin else (),
            twin_critic if twin else (),
            self.critic_optimizer.init(twin_critic) if twin else (),
        )

    def critic_target(
        self, learner: Learner, batch: jnp.ndarray, key: jax.Array | None
    ) -> jnp.ndarray:
        """y = r + gamma (1 - terminal) Q'(s', a'), a' the target actor's action (smoothed) and
        Q' the smaller target critic with twin critics."""
        agent, apply = self.agent, self.networks.critic_apply
        next_observation = batch[:, NEXT_OBSERVATION]
        next_action = self.networks.actor_apply(learner.target_actor, next_observation)
        if agent.target_policy_noise > 0:
            noise = agent.target_policy_noise * jax.random.normal(key, next_action.shape)
            clip = agent.target_noise_clip
            next_action = self.bounded(next_action, jnp.clip(noise, -clip, clip))
        next_value = apply(learner.target_critic, next_observation, next_action)
        if agent.twin_critics:
            twin_value = apply(learner.target_twin_critic, next_observation, next_action)
            next_value = jnp.minimum(next_value, twin_value)
        terminal = batch[:, TERMINAL]
        return batch[:, REWARD] + agent.discount_factor * (1.0 - terminal) * next_value

    def fit_critic(
        self, critic: Params, state: optax.OptState, batch: jnp.ndarray, target: jnp.ndarray
    ) -> tuple[Params, optax.OptState, jnp.ndarray]:
        """One optimizer step of a critic towards the target; returns it, its state, the loss."""
        observation, action = batch[:, OBSERVATION], batch[:, ACTION]

        def loss(params):
            prediction = self.networks.critic_apply(params, observation, action)
            return 0.5 * jnp.mean((prediction - target) ** 2)

        value, gradient = jax.value_and_grad(loss)(critic)
        step, state = self.critic_optimizer.update(gradient, state, critic)
        return optax.apply_updates(critic, step), state, value

    def fit_actor(
        self, learner: Learner, critic: Params, batch: jnp.ndarray, anchor: Anchor | None
    ) -> tuple[Params, optax.OptState, jnp.ndarray, jnp.ndarray]:
        """One optimizer step of the actor on -mean(Q1(s, pi(s))), plus, with an ``anchor``
        (its actor, its weight w), the trust region w mean(d(pi(s), pi_anchor(s))^2)."""
        actor_apply = self.networks.actor_apply
        observation = batch[:, OBSERVATION]
        anchor_action = None if anchor is None else actor_apply(anchor[0], observation)

        def loss(actor):
            action = actor_apply(actor, observation)
            q_value = jnp.mean(self.networks.critic_apply(critic, observation, action))
            total = -q_value
            if anchor is not None:
                gap = self.difference(action, anchor_action)
                total = total + anchor[1] * jnp.mean(gap**2)
            return total, q_value

        (value, q_value), gradient = jax.value_and_grad(loss, has_aux=True)(learner.actor)
        step, state = self.actor_optimizer.update(gradient, learner.actor_optimizer, learner.actor)
        return optax.apply_updates(learner.actor, step), state, value, q_value

    def __call__(
        self,
        learner: Learner,
        batch: jnp.ndarray,
        anchor: Anchor | None = None,
        key: jax.Array | None = None,
        update_actor: jnp.ndarray | bool = True,
    ) -> tuple[Learner, jnp.ndarray]:
        """One gradient step on a mini-batch: the critic(s), then the actor and the soft target
        update (those only where ``update_actor``: ``agent.policy_delay``). ``key``: the target
        policy smoothing's noise (needed when it is on). Returns the new learner and (critic
        loss, actor loss, mean Q(s, pi(s)))."""
        target = self.critic_target(learner, batch, key)
        critic, critic_state, critic_loss = self.fit_critic(
            learner.critic, learner.critic_optimizer, batch, target
        )
        twin, twin_state = learner.twin_critic, learner.twin_critic_optimizer
        if self.agent.twin_critics:
            twin, twin_state, _ = self.fit_critic(twin, twin_state, batch, target)
        actor, actor_state, actor_loss, q_value = self.fit_actor(learner, critic, batch, anchor)
        tau = self.agent.target_smooth_factor
        moved = (
            actor,
            actor_state,
            soft_update(learner.target_actor, actor, tau),
            soft_update(learner.target_critic, critic, tau),
            soft_update(learner.target_twin_critic, twin, tau),
        )
        if update_actor is not True:
            kept = (
                learner.actor,
                learner.actor_optimizer,
                learner.target_actor,
                learner.target_critic,
                learner.target_twin_critic,
            )
            moved = tree_where(update_actor, moved, kept)
        actor, actor_state, target_actor, target_critic, target_twin = moved
        new = Learner(
            actor,
            critic,
            target_actor,
            target_critic,
            actor_state,
            critic_state,
            twin,
            target_twin,
            twin_state,
        )
        return new, jnp.stack([critic_loss, actor_loss, q_value])

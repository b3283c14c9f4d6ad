"""An agent's training record (Table 4): its counters, the score-averaging window, its limits
and why it stopped; and the preset settings that are data, not part of the compiled program.

The limits are data in the training state, not compiled constants, so that a run can be resumed
with higher limits and the agents of one population can have their own. So are the trust
region's weight and where each episode's noise starts (:class:`MemberSettings`): the anchored
and the free agents of an ``improve`` round run one compiled program.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax.typing import ArrayLike

from lyapunav.training.presets import AgentSpec, TrainingSpec

#: Why an agent stopped training (``Record.stop_reason``); 0 while it trains.
STOP_REASONS = {
    0: "training",
    1: "stop value reached",
    2: "episode limit",
    3: "step limit",
}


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


class MemberSettings(NamedTuple):
    """Preset settings of one agent that are data in its training state (:data:`MEMBER_FIELDS`)."""

    anchor_weight: jnp.ndarray  # float32, agent.anchor_weight (the trust region's weight)
    stationary_noise_start: jnp.ndarray  # bool, agent.noise.episode_start == "stationary"


#: The preset fields that :class:`MemberSettings` holds (with the limits, :data:`LIMIT_FIELDS`
#: of :mod:`lyapunav.training.run`, not part of the compiled program).
MEMBER_FIELDS = (("agent", "anchor_weight"), ("agent", "noise", "episode_start"))


def member_settings_of(agent: AgentSpec) -> MemberSettings:
    """One agent's :class:`MemberSettings` from a preset's agent options."""
    return MemberSettings(
        jnp.asarray(agent.anchor_weight, jnp.float32),
        jnp.asarray(agent.noise.episode_start == "stationary"),
    )


def stop_reason(
    episodes: ArrayLike, total_steps: ArrayLike, criterion_met: ArrayLike, limits: Limits
) -> jnp.ndarray:
    """Why an agent stops (:data:`STOP_REASONS`), 0 while it trains: the stop criterion first,
    then the episode limit (Table 4), then the step limit."""
    step_limit = (limits.max_total_steps > 0) & (total_steps >= limits.max_total_steps)
    return jnp.select(
        [criterion_met, episodes >= limits.max_episodes, step_limit], [1, 2, 3], 0
    ).astype(jnp.int32)

"""Helpers shared by several test modules."""

from __future__ import annotations

import jax.numpy as jnp

from lyapunav.policies import SteerToTarget

#: A small, fast training configuration for ``lyapunav train`` (the command-line form of
#: test_train_run.SMALL, so that they share one compiled trainer).
SMALL_TRAINING = [
    "--set",
    "agent.experience_buffer_length=1000",
    "--set",
    "agent.mini_batch_size=16",
    "--max-steps-per-episode",
    "60",
    "--chunk-steps",
    "100",
]


class BrokenInBand:
    """Steers at the target, but returns ``bad`` (NaN or inf) where 6 < x < 8: finite at the
    probes of check_actions (the target and the area's corner), broken along the way."""

    def __init__(self, scenario, bad: float):
        self.steer = SteerToTarget(scenario)
        self.actor_params = {**self.steer.actor_params, "bad": jnp.float32(bad)}

    def actor_apply(self, params, observation):
        bearing = self.steer.actor_apply(params, observation)
        in_band = (observation[..., 0] > 6.0) & (observation[..., 0] < 8.0)
        return jnp.where(in_band, params["bad"], bearing)

"""Helpers shared by several test modules."""

from __future__ import annotations

import jax.numpy as jnp

from lyapunav.policies import SteerToTarget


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

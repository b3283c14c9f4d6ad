"""MATLAB's Ornstein-Uhlenbeck action noise (Table 3): one step, its stationary spread, and its
value at an episode start."""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from lyapunav.training.presets import NoiseSpec


class OUNoise(NamedTuple):
    """The state of the Ornstein-Uhlenbeck noise: its value and its current sigma."""

    value: jnp.ndarray
    sigma: jnp.ndarray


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


def ou_stationary_std(spec: NoiseSpec, sigma: ArrayLike, sample_time: float) -> ArrayLike:
    """The standard deviation of the OU noise's stationary distribution at a constant sigma:
    x <- a x + sigma sqrt(Ts) N(0, 1), a = 1 - theta Ts, has variance sigma^2 Ts / (1 - a^2)."""
    decay = 1.0 - spec.mean_attraction_constant * sample_time
    return sigma * math.sqrt(sample_time / (1.0 - decay * decay))


def episode_start_noise(
    noise: OUNoise,
    key: jax.Array,
    spec: NoiseSpec,
    sample_time: float,
    stationary: ArrayLike | None = None,
) -> jax.Array:
    """The noise's value at an episode start (``noise.episode_start``): its mean, as in MATLAB,
    or a draw from its stationary distribution at the current sigma. ``stationary`` (a boolean,
    data): which of the two, in place of the spec's, so that agents of one compiled program can
    differ in it."""
    mean = jnp.full_like(noise.value, spec.mean)
    if stationary is None and spec.episode_start == "mean":
        return mean
    # folded, so that the reset key's own draw (the episode's start state) is not reused
    gaussian = jax.random.normal(jax.random.fold_in(key, 1), noise.value.shape, noise.value.dtype)
    drawn = spec.mean + ou_stationary_std(spec, noise.sigma, sample_time) * gaussian
    return drawn if stationary is None else jnp.where(stationary, drawn, mean)

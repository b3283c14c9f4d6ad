"""The optimizers of the actor and the critic (Tables 1-2, MATLAB's semantics) and the soft update
of their targets (Table 3)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from lyapunav.networks import Params, weight_mask, without_heading
from lyapunav.training.presets import NetworkTrainingSpec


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


def ignore_heading() -> optax.GradientTransformation:
    """The gradient of the heading input's weights set to zero (``inputs.heading = "ignored"``):
    weights that start at zero stay exactly zero (Adam's moments stay 0, and so its step)."""

    def update(updates, state, params=None):
        del params
        return without_heading(updates), state

    return optax.GradientTransformation(lambda params: optax.EmptyState(), update)


def optimizer(spec: NetworkTrainingSpec, heading: bool = True) -> optax.GradientTransformation:
    """A network's optimizer (Tables 1-2): :func:`regularize_and_clip`, then Adam (MATLAB's
    defaults: gradient decay 0.9, squared gradient decay 0.999, epsilon 1e-8) with the learn rate;
    without ``heading``, :func:`ignore_heading` first.
    """
    return optax.chain(
        *(() if heading else (ignore_heading(),)),
        regularize_and_clip(spec),
        optax.scale_by_adam(b1=0.9, b2=0.999, eps=1e-8),
        optax.scale(-spec.learn_rate),
    )


def soft_update(target: Params, online: Params, smooth_factor: float) -> Params:
    """target <- tau online + (1 - tau) target (Table 3, target smooth factor)."""
    return optax.incremental_update(online, target, smooth_factor)

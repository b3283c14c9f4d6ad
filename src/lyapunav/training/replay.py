"""The experience buffer of DDPG (Table 3): a preallocated ring of transitions, sampled uniformly.

A transition is one row of :data:`TRANSITION_WIDTH` float32 numbers: the observation (4), the
action taken, the reward as the critic learns it, the next observation (4) and whether the step
was terminal.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

# -- the transition row: observation (4), action, reward, next observation (4), terminal
OBSERVATION = slice(0, 4)
ACTION = 4
REWARD = 5
NEXT_OBSERVATION = slice(6, 10)
TERMINAL = 10
TRANSITION_WIDTH = 11


class ReplayBuffer(NamedTuple):
    """A ring buffer of transitions (Table 3: experience buffer length), preallocated."""

    data: jnp.ndarray  # (capacity, TRANSITION_WIDTH) float32
    position: jnp.ndarray  # int32, where the next transition goes
    size: jnp.ndarray  # int32, how many rows hold transitions


def empty_buffer(capacity: int) -> ReplayBuffer:
    """An empty buffer of ``capacity`` rows (Table 3: experience buffer length)."""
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

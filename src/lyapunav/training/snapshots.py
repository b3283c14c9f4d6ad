"""Weight snapshots for the host: the program keeps the weights at the first episode end at or
after an episode the host asks for, and the host looks at them between chunks.

This is how a run's between-chunks hooks (:mod:`lyapunav.training.hooks`) see an agent during
training without leaving the compiled program: the program only takes the snapshot; the host
decides what it is worth, may keep it (the ``best_*`` weights) and asks for the next one. The
kept actor is also the anchor of the trust region (``agent.anchor_weight``); until the host keeps
a snapshot it is the actor the run started from.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from lyapunav.networks import Params
from lyapunav.training.population import tree_where
from lyapunav.training.record import Record

#: ``Snapshots.next_episode`` when no snapshot is wanted (none asked for, or one waits for the
#: host); also the "none yet" value of ``best_violating``.
NO_SNAPSHOT = np.iinfo(np.int32).max


class Snapshots(NamedTuple):
    """One agent's snapshot and the weights the host keeps (the program only takes snapshots).

    The two counts of the kept weights are the host's measure of them, which the program carries
    for the checkpoint (the stability tracking: its violating and goal-or-exit starts).
    """

    next_episode: jnp.ndarray  # int32: snapshot at the first episode end with episodes >= this
    actor: Params  # the snapshot: the weights at the end of episode ``episode``
    critic: Params
    episode: jnp.ndarray  # int32, -1: no snapshot waiting
    total_steps: jnp.ndarray  # int32, the step counter at the snapshot
    best_actor: Params  # the kept weights: the start's until the host keeps a snapshot
    best_critic: Params
    best_violating: jnp.ndarray  # int32, the host's first count of them (NO_SNAPSHOT: none yet)
    best_navigating: jnp.ndarray  # int32, the host's second count of them (-1: none yet)
    best_episode: jnp.ndarray  # int32, the episode of the kept weights, -1: none yet


def fresh_snapshots(actor: Params, critic: Params) -> Snapshots:
    """No snapshot asked for or waiting; ``actor`` and ``critic`` (the start's) kept."""
    return Snapshots(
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


def take_snapshot(
    snapshots: Snapshots, actor: Params, critic: Params, record: Record, done: ArrayLike
) -> Snapshots:
    """Keep the weights at the first episode end at or after ``next_episode`` once learning has
    started (before the first gradient step the weights are still those the run started with)."""
    take = done & (record.episodes >= snapshots.next_episode) & (record.gradient_steps > 0)
    return snapshots._replace(
        next_episode=jnp.where(take, NO_SNAPSHOT, snapshots.next_episode),
        actor=tree_where(take, actor, snapshots.actor),
        critic=tree_where(take, critic, snapshots.critic),
        episode=jnp.where(take, record.episodes, snapshots.episode),
        total_steps=jnp.where(take, record.total_steps, snapshots.total_steps),
    )


def request_snapshots(snapshots: Snapshots, next_episode: ArrayLike) -> Snapshots:
    """Ask a population for its next snapshots at ``next_episode`` (per agent; NO_SNAPSHOT:
    none)."""
    return snapshots._replace(next_episode=jnp.asarray(next_episode, jnp.int32))


def snapshot_now(snapshots: Snapshots, episodes: ArrayLike, total_steps: ArrayLike) -> Snapshots:
    """The weights in the snapshot slot as a waiting snapshot, taken at ``episodes`` and
    ``total_steps``: after :meth:`~lyapunav.training.ddpg.DDPG.start_from`, the agent that a run
    continues, for the host to look at before any training."""
    return snapshots._replace(
        episode=jnp.asarray(episodes, jnp.int32),
        total_steps=jnp.asarray(total_steps, jnp.int32),
    )

"""The collision checks of the closed loop (:mod:`lyapunav.rollout`), in blocks of steps.

A check is a minimum over every obstacle point (Eq. 11), per step and start: as costly as the
actor on the paper's map. The obstacle distance is 1-Lipschitz, so every block of steps (at most
``CHECK_BLOCK``) only the starts that could come within the collision distance during the block
are checked, exactly, at every step of it (:class:`CollisionChecks`): the same terminations as
checking every start at every step (tested against the functional environment).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from lyapunav import dynamics
from lyapunav.scenario import Scenario

#: Starts x obstacle points per compiled batch at most: the distances of Eq. 11 are held in
#: memory (about 16 bytes a pair), so large maps run in smaller batches.
DISTANCE_PAIRS = 1 << 24
#: Slack (m) kept between a skipped check and the collision distance, far above float32 rounding.
CLEARANCE_SLACK = 1e-3
#: Steps between two selections of the starts whose collisions must be checked (at most).
CHECK_BLOCK = 8
#: Sizes, as fractions of the batch, of the gathered batches of collision checks.
CHECK_FRACTIONS = (1 / 64, 1 / 16, 1 / 4, 1 / 2)


def block_length(steps: int) -> int:
    """Steps per block of collision checks for a rollout of ``steps`` steps: the largest length
    from ``CHECK_BLOCK`` down to half of it that divides ``steps``, else ``CHECK_BLOCK``.

    The blocks run in one scan, and a shorter last block would be a second compiled copy of
    every branch of the block (n = 60 compiled in 3.2 s, n = 64 in 2.5 s, on 2 cores); the
    terminations do not depend on the length (the checks are exact for any block).
    """
    for length in range(CHECK_BLOCK, CHECK_BLOCK // 2 - 1, -1):
        if steps % length == 0:
            return length
    return CHECK_BLOCK


def distance_batch(scenario: Scenario, wanted: int) -> int:
    """The largest batch, at most ``wanted``, whose obstacle distances fit DISTANCE_PAIRS."""
    return max(1, min(wanted, DISTANCE_PAIRS // max(1, len(scenario.obstacles))))


def check_sizes(count: int) -> tuple[int, ...]:
    """Batch sizes of the collision checks: none, a few partial sizes, then every start."""
    sizes = {max(1, int(count * fraction)) for fraction in CHECK_FRACTIONS}
    return (0, *sorted(size for size in sizes if size < count), count)


class CollisionChecks:
    """The collision checks of one block of steps: which starts, how many.

    The obstacle distance is 1-Lipschitz: at a position p it is at least D - |p - q|, where D
    is the distance measured last, at q. A start whose bound exceeds collision_distance + slack +
    block_length * V dt cannot collide within the block (Eqs. 4-5 move the vehicle by V dt per
    step). At the start of a block the others are moved to the front slots (a stable partition
    of the whole carry), and the smallest batch size that holds them all is checked, as one
    contiguous slice, at every step of the block; the rest are not checked.
    """

    def __init__(self, scenario: Scenario, count: int):
        self.scenario = scenario
        self.sizes = check_sizes(count)
        self.reach = scenario.speed * scenario.dt

    def select(
        self, loop: Any, block_length: int, also: jax.Array | None = None
    ) -> tuple[Any, jax.Array]:
        """The carry with the starts due for checks first (those that could collide within the
        block, and those in ``also``), and the batch size (its index)."""
        margin = self.scenario.collision_distance + CLEARANCE_SLACK + block_length * self.reach
        travelled = jnp.linalg.norm(loop.state[:, :2] - loop.checked_xy, axis=-1)
        due = loop.running & (loop.checked_distance - travelled < margin)
        if also is not None:
            due = due | also
        due_count = jnp.cumsum(due, dtype=jnp.int32)
        total = due_count[-1]
        others = jnp.arange(1, due.shape[0] + 1, dtype=jnp.int32) - due_count
        slot = jnp.where(due, due_count - 1, total + others - 1)
        source = jnp.zeros_like(slot).at[slot].set(jnp.arange(due.shape[0], dtype=jnp.int32))
        return loop.permuted(source), jnp.searchsorted(jnp.asarray(self.sizes), total)

    def run(self, size: int, moved: jax.Array, loop: Any) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(collided, checked_xy, checked_distance) at the moved positions, exact in the first
        ``size`` slots (the starts due for checks), unchanged after them.

        Collided is dist_obs < collision distance (Sec. 2.2, as :func:`dynamics.collided`), from
        the one obstacle distance computed (asking dynamics twice would compute it twice).
        """
        count = moved.shape[0]
        if size == 0:
            return jnp.zeros(count, bool), loop.checked_xy, loop.checked_distance
        batch = moved[:size, :2]
        distance = dynamics.obstacle_distance(self.scenario, batch).astype(jnp.float32)
        return (
            jnp.zeros(count, bool).at[:size].set(self.collided(distance)),
            loop.checked_xy.at[:size].set(batch),
            loop.checked_distance.at[:size].set(distance),
        )

    def collided(self, distance: jax.Array) -> jax.Array:
        return distance < self.scenario.collision_distance


__all__ = [
    "CHECK_BLOCK",
    "CHECK_FRACTIONS",
    "CLEARANCE_SLACK",
    "DISTANCE_PAIRS",
    "CollisionChecks",
    "block_length",
    "check_sizes",
    "distance_batch",
]

"""Closed-loop rollouts from many starts at once: s(t+1) = f(s(t), pi(s(t))) (Eq. 18).

One ``jax.lax.scan`` over the steps, every start in the same batch, every equation from
:mod:`lyapunav.dynamics`. Each rollout is frozen where it terminates (SPEC.md, Decision: a rollout
that collides or leaves the area before n steps stays at its final state), and gets a navigation
outcome (SPEC.md): ``goal`` if it came within the goal radius of the target at a step before its
rollout ended, else by how it ended, ``exit`` (left the area without collision), ``collision``, or
``none`` (still running at the last step).

**Decision (goal).** The states that count for ``goal`` are the states the vehicle was in while
running: s_0, ..., s_{k-1} for a rollout that terminated at step k, s_0, ..., s_n for one still
running at step n. A state reached by the terminating step (a collision or an exit) does not count.
A start already in collision or outside the area terminates at step 0 (``collision`` or ``exit``).

**Collision checks.** A check costs a minimum over every obstacle point (Eq. 11), per step and
start: as much as the actor itself on the paper's map. The obstacle distance is 1-Lipschitz, so a
vehicle whose distance D was measured at q is still at least D - |p - q| away at p. Every
``_CHECK_BLOCK`` steps the starts that could come within the collision distance during the next
block (each step moves the vehicle by V dt, Eqs. 4-5) are moved to the front of the batch and
checked exactly, as one slice, at every step of the block with :func:`dynamics.obstacle_distance`;
the others cannot collide and are not checked. The terminations are the same as checking every start
at every step (tested against :class:`~lyapunav.env.NavigationFunctional`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lyapunav import dynamics
from lyapunav.errors import AnalysisError
from lyapunav.policies import ACTION_BOUND, check_actions, compiled, resolve_scenario
from lyapunav.scenario import Scenario

#: Navigation outcomes (SPEC.md), by code: the arrays store the index into this tuple.
OUTCOMES = ("none", "goal", "exit", "collision")
NONE, GOAL, EXIT, COLLISION = range(len(OUTCOMES))

#: Slack (m) kept between a skipped check and the collision distance, far above float32 rounding.
_CLEARANCE_SLACK = 1e-3
#: Steps between two selections of the starts whose collisions must be checked.
_CHECK_BLOCK = 8
#: Sizes, as fractions of the batch, of the gathered batches of collision checks.
_CHECK_FRACTIONS = (1 / 64, 1 / 16, 1 / 4, 1 / 2)


class LoopSummary(NamedTuple):
    """What a closed-loop rollout leaves, per start (arrays with the starts' leading axis)."""

    final_state: jax.Array  # (N, 3): s_n, or the state where the rollout terminated
    end_step: jax.Array  # (N,) int32: step at which it terminated; n if still running
    termination: jax.Array  # (N,) int8: NONE (still running), EXIT or COLLISION
    reached_goal: jax.Array  # (N,) bool: within the goal radius while running
    path: jax.Array | None  # (n, N, 3): s_1..s_n (frozen after termination), if recorded


class _Loop(NamedTuple):
    """The carry of the scan; the starts are kept in the order of ``slot_start``."""

    state: jax.Array  # (N, 3)
    checked_xy: jax.Array  # (N, 2) the position of the last exact obstacle distance
    checked_distance: jax.Array  # (N,) that distance (Eq. 11), m
    reached: jax.Array  # (N,) bool
    end_step: jax.Array  # (N,) int32
    termination: jax.Array  # (N,) int8: NONE while running
    slot_start: jax.Array  # (N,) int32: the index, among the starts given, of each slot

    @property
    def running(self) -> jax.Array:
        return self.termination == NONE

    def permuted(self, source: jax.Array) -> _Loop:
        """Slot i takes what slot ``source[i]`` held."""
        return _Loop(*(jnp.take(array, source, axis=0) for array in self))

    def in_start_order(self) -> _Loop:
        """Back to the order of the starts given."""
        return self.permuted(jnp.argsort(self.slot_start))


def policy_action(actor_apply, actor_params, scenario: Scenario, state: jax.Array) -> jax.Array:
    """a = pi(s) (Eq. 16) on the observation of s, clipped to the action space [-pi, pi]."""
    action = actor_apply(actor_params, dynamics.observe(scenario, state))
    return jnp.clip(jnp.asarray(action, jnp.float32), -ACTION_BOUND, ACTION_BOUND)


def _check_sizes(count: int) -> tuple[int, ...]:
    """Batch sizes of the collision checks: none, a few partial sizes, then every start."""
    sizes = {max(1, int(count * fraction)) for fraction in _CHECK_FRACTIONS}
    return (0, *sorted(size for size in sizes if size < count), count)


class _Checks:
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
        self.sizes = _check_sizes(count)
        self.reach = scenario.speed * scenario.dt

    def select(self, loop: _Loop, block_length: int) -> tuple[_Loop, jax.Array]:
        """The carry with the starts due for checks first, and the batch size (its index)."""
        margin = self.scenario.collision_distance + _CLEARANCE_SLACK + block_length * self.reach
        travelled = jnp.linalg.norm(loop.state[:, :2] - loop.checked_xy, axis=-1)
        due = loop.running & (loop.checked_distance - travelled < margin)
        due_count = jnp.cumsum(due, dtype=jnp.int32)
        total = due_count[-1]
        others = jnp.arange(1, due.shape[0] + 1, dtype=jnp.int32) - due_count
        slot = jnp.where(due, due_count - 1, total + others - 1)
        source = jnp.zeros_like(slot).at[slot].set(jnp.arange(due.shape[0], dtype=jnp.int32))
        return loop.permuted(source), jnp.searchsorted(jnp.asarray(self.sizes), total)

    def run(self, size: int, moved, loop: _Loop):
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


def _start(scenario: Scenario, starts: jax.Array, steps: int) -> _Loop:
    """Starts already in collision or outside the area terminate at step 0."""
    collision = dynamics.collided(scenario, starts)
    outside = dynamics.outside(scenario, starts)
    termination = jnp.where(collision, COLLISION, jnp.where(outside, EXIT, NONE))
    running = termination == NONE
    return _Loop(
        state=starts,
        checked_xy=starts[:, :2],
        checked_distance=dynamics.obstacle_distance(scenario, starts).astype(jnp.float32),
        reached=jnp.zeros(starts.shape[0], bool),
        end_step=jnp.where(running, steps, 0).astype(jnp.int32),
        termination=termination.astype(jnp.int8),
        slot_start=jnp.arange(starts.shape[0], dtype=jnp.int32),
    )


def closed_loop(
    scenario: Scenario,
    actor_apply,
    actor_params: Any,
    starts: jax.Array,
    steps: int,
    record: bool = False,
) -> LoopSummary:
    """Run Eq. 18 for ``steps`` steps from starts (N, 3); pure and traceable (jit it around).

    Each step: observation, action (Eq. 16), motion (Eqs. 4-10), then the termination of
    Sec. 2.2 (collision first, then leaving the area) at the state reached. ``record`` keeps
    the states of every step (for :func:`simulate`); the grid analysis needs only the summary.
    """
    starts = jnp.asarray(starts, jnp.float32)
    checks = _Checks(scenario, starts.shape[0])

    def advance(loop: _Loop, step_index, size: int):
        reached = loop.reached | (loop.running & dynamics.reached_goal(scenario, loop.state))
        action = policy_action(actor_apply, actor_params, scenario, loop.state)
        moved = dynamics.step(scenario, loop.state, action)
        hit, checked_xy, checked_distance = checks.run(size, moved, loop)
        exited = dynamics.outside(scenario, moved) & ~hit
        stop = loop.running & (hit | exited)
        termination = jnp.where(stop, jnp.where(hit, COLLISION, EXIT), loop.termination)
        loop = loop._replace(
            state=jnp.where(loop.running[:, None], moved, loop.state),
            checked_xy=checked_xy,
            checked_distance=checked_distance,
            reached=reached,
            end_step=jnp.where(stop, step_index, loop.end_step),
            termination=termination.astype(jnp.int8),
        )
        return loop, (loop.state if record else None)

    def block(loop: _Loop, step_indices):
        loop, tier = checks.select(loop, step_indices.shape[0])

        def steps_checking(size: int):
            return lambda loop: jax.lax.scan(lambda c, k: advance(c, k, size), loop, step_indices)

        # One compiled copy of the block per batch size: no control flow inside the steps.
        branches = [steps_checking(size) for size in checks.sizes]
        loop, path = jax.lax.switch(tier, branches, loop)
        if record:  # back to the order of the starts
            path = jnp.zeros_like(path).at[:, loop.slot_start].set(path)
        return loop, path

    step_indices = jnp.arange(1, steps + 1, dtype=jnp.int32)
    blocks, rest = divmod(steps, _CHECK_BLOCK)
    loop, paths = _start(scenario, starts, steps), []
    if blocks:
        loop, path = jax.lax.scan(
            block, loop, step_indices[: blocks * _CHECK_BLOCK].reshape(blocks, _CHECK_BLOCK)
        )
        paths.append(None if path is None else path.reshape(-1, *starts.shape))
    if rest:
        loop, path = block(loop, step_indices[blocks * _CHECK_BLOCK :])
        paths.append(path)
    loop = loop.in_start_order()
    reached = loop.reached | (loop.running & dynamics.reached_goal(scenario, loop.state))
    path = jnp.concatenate(paths) if record else None
    return LoopSummary(loop.state, loop.end_step, loop.termination, reached, path)


def outcome_codes(termination, reached_goal):
    """The navigation outcome code per start: GOAL if reached, else how the rollout ended."""
    return np.where(np.asarray(reached_goal), GOAL, np.asarray(termination)).astype(np.int8)


@functools.partial(jax.jit, static_argnames=("scenario", "actor_apply", "steps"))
def _trajectories(actor_params, starts, *, scenario, actor_apply, steps):
    return closed_loop(scenario, actor_apply, actor_params, starts, steps, record=True)


@dataclass(frozen=True, eq=False)
class Trajectories:
    """Closed-loop trajectories from N starts (:func:`simulate`).

    ``states`` (N, steps+1, 3): s_0..s_n, frozen from ``end_step`` on when the rollout
    terminated; ``outcome`` (N,) str, one of :data:`OUTCOMES`; ``end_step`` (N,) int.
    """

    scenario: Scenario
    states: np.ndarray
    outcome: np.ndarray
    end_step: np.ndarray
    termination: np.ndarray
    reached_goal: np.ndarray

    @property
    def starts(self) -> np.ndarray:
        return self.states[:, 0]

    @property
    def final_states(self) -> np.ndarray:
        return self.states[:, -1]

    @property
    def steps(self) -> int:
        return self.states.shape[1] - 1

    def rewards(self) -> np.ndarray:
        """reward(s_k) (Eq. 13) along every trajectory, (N, steps+1)."""
        return np.asarray(dynamics.reward(self.scenario, self.states[..., :2]), np.float64)

    def lyapunov(self, max_reward: float | None = None) -> np.ndarray:
        """L(s_k) = MaxReward - reward(s_k) (Eq. 19) along every trajectory, (N, steps+1)."""
        peak = self.scenario.max_reward if max_reward is None else max_reward
        return peak - self.rewards()

    def lyapunov_increment(self) -> np.ndarray:
        """Delta_n L = reward(s_0) - reward(s_n) (Eq. 19) per trajectory, (N,)."""
        rewards = self.rewards()
        return rewards[:, 0] - rewards[:, -1]


def checked_starts(starts) -> np.ndarray:
    """Starts as an (N, 3) float32 array of finite (x, y, theta); (3,) is one start."""
    array = np.asarray(starts, dtype=np.float64)
    if array.ndim == 1:
        array = array[None]
    if array.ndim != 2 or array.shape[1] != 3 or array.shape[0] == 0:
        raise AnalysisError(f"starts must have shape (N, 3) as (x, y, theta), got {array.shape}")
    if not np.isfinite(array).all():
        raise AnalysisError("starts must be finite numbers")
    return array.astype(np.float32)


def checked_steps(steps, name: str = "steps") -> int:
    """A positive whole number of steps."""
    if isinstance(steps, bool) or not float(steps).is_integer() or steps <= 0:
        raise AnalysisError(f"{name} must be a positive whole number of steps, got {steps!r}")
    return int(steps)


def trajectory_starts(scenario: Scenario, theta0: float = 0.0, per_axis: int = 4) -> np.ndarray:
    """Starts spread over the area for figures like 9 and 14: a ``per_axis`` x ``per_axis``
    lattice inside the area (its edges left out), without those in collision."""
    x_min, x_max, y_min, y_max = scenario.area
    xs = np.linspace(x_min, x_max, per_axis + 2)[1:-1]
    ys = np.linspace(y_min, y_max, per_axis + 2)[1:-1]
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2).round(2)
    free = grid[scenario.is_free(grid)]
    return np.concatenate([free, np.full((len(free), 1), theta0)], axis=1).astype(np.float32)


def simulate(
    policy: Any, starts, steps: int, scenario: Scenario | str | None = None
) -> Trajectories:
    """Closed-loop trajectories of a policy from (N, 3) starts over ``steps`` steps (Eq. 18).

    ``policy``: an agent, a :class:`~lyapunav.policies.CompiledPolicy` or any object with
    ``act``; ``scenario``: a Scenario, ``"paper"``, a file, or None for the policy's own (an
    agent's training scenario) or the paper's. Figures 9 and 14 draw such trajectories.
    """
    steps = checked_steps(steps)
    starts = checked_starts(starts)
    scenario = resolve_scenario(policy, scenario)
    runner = compiled(policy)
    check_actions(runner, scenario)
    summary = _trajectories(
        runner.actor_params,
        jnp.asarray(starts),
        scenario=scenario,
        actor_apply=runner.actor_apply,
        steps=steps,
    )
    path = np.moveaxis(np.asarray(summary.path), 0, 1)
    states = np.concatenate([starts[:, None], path], axis=1)
    codes = outcome_codes(summary.termination, summary.reached_goal)
    return Trajectories(
        scenario=scenario,
        states=states,
        outcome=np.asarray(OUTCOMES)[codes],
        end_step=np.asarray(summary.end_step),
        termination=np.asarray(summary.termination),
        reached_goal=np.asarray(summary.reached_goal),
    )


__all__ = [
    "COLLISION",
    "EXIT",
    "GOAL",
    "NONE",
    "OUTCOMES",
    "LoopSummary",
    "Trajectories",
    "closed_loop",
    "outcome_codes",
    "policy_action",
    "simulate",
    "trajectory_starts",
]

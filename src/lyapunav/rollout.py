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
at every step (tested against :class:`~lyapunav.env.navigation.NavigationFunctional`).

**Horizon profile.** Given a :class:`Profile`, the same scan also follows the sign of
Delta_j L = value(s_0) - value(s_j) (Eq. 19) at every step j = 1..n, per start, with running
reductions only (no (n, N) array): the last step at which Delta_j L >= 0, and per step the number
of tracked starts with Delta_j L < 0 and L > 0. With the reward as the value (Eq. 13), an exact
reward needs the obstacle distance (Eq. 11) of every start at every step, which would cost more
than the collision checks; instead, at the start of each block, the reward over the whole block is
bounded from the last exact obstacle distance (1-Lipschitz, as above) and the exact target distance
(the vehicle moves at most block_length * V dt): where the bounds decide the sign of Delta L for
the whole block, no exact value is needed; the other starts join the starts due for collision
checks, whose obstacle distances are computed exactly at every step of the block anyway. With the
critic as the value, Q(s_j, pi(s_j)) is evaluated at every step with the action the step computes.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lyapunav import dynamics
from lyapunav.errors import AnalysisError, option
from lyapunav.policies import (
    ACTION_BOUND,
    NonFiniteActionError,
    check_actions,
    compiled,
    resolve_scenario,
)
from lyapunav.scenario import FLOAT32_MAX, Scenario

#: Navigation outcomes (SPEC.md), by code: the arrays store the index into this tuple.
OUTCOMES = ("none", "goal", "exit", "collision")
NONE, GOAL, EXIT, COLLISION = range(len(OUTCOMES))

#: The longest closed loop, in steps: 500 times the paper's n = 200 and 100 times an episode of
#: Table 4; the vehicle crosses the paper's area 700 times on the way.
MAX_HORIZON = 100_000
#: The most states one :func:`simulate` records (starts x (steps + 1), 12 bytes each).
MAX_RECORDED_STATES = 50_000_000
#: Starts x obstacle points per compiled batch at most: the distances of Eq. 11 are held in
#: memory (about 16 bytes a pair), so large maps run in smaller batches.
DISTANCE_PAIRS = 1 << 24
#: Slack (m) kept between a skipped check and the collision distance, far above float32 rounding.
_CLEARANCE_SLACK = 1e-3
#: Steps between two selections of the starts whose collisions must be checked.
_CHECK_BLOCK = 8
#: Sizes, as fractions of the batch, of the gathered batches of collision checks.
_CHECK_FRACTIONS = (1 / 64, 1 / 16, 1 / 4, 1 / 2)
#: Signs of Delta_j L kept by the horizon profile: not decided by the bounds (checked exactly
#: at every step of the block), Eq. 19 holds (Delta L < 0 and L > 0), Eq. 19 breaks.
_UNDECIDED, _HOLDS, _BREAKS = 0, 1, 2
#: Relative margin between a reward bound and value(s_0) for the bound to decide (float32 safe).
_BOUND_MARGIN = 1e-5


class Profile(NamedTuple):
    """What the horizon profile of Eq. 19 needs per start (see the module docstring).

    ``value_start``: value(s_0), float32 (the reward of Eq. 13, or the critic's value);
    ``tracked``: the starts counted (feasible, L > 0 or undefined; padding left out);
    ``critic``: None for the reward, else ``critic(state, action) -> (N,)``, Q(s, a) (Eq. 17).
    """

    value_start: jax.Array
    tracked: jax.Array
    critic: Any = None


class LoopSummary(NamedTuple):
    """What a closed-loop rollout leaves, per start (arrays with the starts' leading axis)."""

    final_state: jax.Array  # (N, 3): s_n, or the state where the rollout terminated
    end_step: jax.Array  # (N,) int32: step at which it terminated; n if still running
    termination: jax.Array  # (N,) int8: NONE (still running), EXIT or COLLISION
    reached_goal: jax.Array  # (N,) bool: within the goal radius while running
    path: jax.Array | None  # (n, N, 3): s_1..s_n (frozen after termination), if recorded
    goal_step: jax.Array | None = None  # (N,) int32: first j with s_j within the goal radius; -1
    # With a Profile: value(s_n), the last step j in 1..n at which Delta_j L >= 0 or L <= 0
    # (0 if none), and per step j = 1..n the tracked starts at which Eq. 19 holds.
    value_end: jax.Array | None = None  # (N,)
    last_break: jax.Array | None = None  # (N,) int32
    holding: jax.Array | None = None  # (n,) int32
    nonfinite_step: jax.Array | None = None  # (N,) int32: first step with a NaN or inf action


class _Loop(NamedTuple):
    """The carry of the scan; the starts are kept in the order of ``slot_start``."""

    state: jax.Array  # (N, 3)
    checked_xy: jax.Array  # (N, 2) the position of the last exact obstacle distance
    checked_distance: jax.Array  # (N,) that distance (Eq. 11), m
    goal_step: jax.Array  # (N,) int32: first step within the goal radius while running; -1
    end_step: jax.Array  # (N,) int32
    termination: jax.Array  # (N,) int8: NONE while running
    slot_start: jax.Array  # (N,) int32: the index, among the starts given, of each slot
    nonfinite_step: jax.Array  # (N,) int32: first step whose action was NaN or inf; -1: none
    # the horizon profile (None without one)
    value_start: jax.Array | None = None  # (N,) value(s_0)
    tracked: jax.Array | None = None  # (N,) bool
    sign: jax.Array | None = None  # (N,) int8: _UNDECIDED, _HOLDS or _BREAKS for this block
    last_break: jax.Array | None = None  # (N,) int32

    @property
    def running(self) -> jax.Array:
        return self.termination == NONE

    def permuted(self, source: jax.Array) -> _Loop:
        """Slot i takes what slot ``source[i]`` held."""
        return _Loop(
            *(None if array is None else jnp.take(array, source, axis=0) for array in self)
        )

    def in_start_order(self) -> _Loop:
        """Back to the order of the starts given."""
        return self.permuted(jnp.argsort(self.slot_start))


def raw_action(actor_apply, actor_params, scenario: Scenario, state: jax.Array) -> jax.Array:
    """a = pi(s) (Eq. 16) on the observation of s, as the policy returns it (float32)."""
    return jnp.asarray(actor_apply(actor_params, dynamics.observe(scenario, state)), jnp.float32)


def policy_action(actor_apply, actor_params, scenario: Scenario, state: jax.Array) -> jax.Array:
    """a = pi(s) (Eq. 16) on the observation of s, clipped to the action space [-pi, pi]."""
    action = raw_action(actor_apply, actor_params, scenario, state)
    return jnp.clip(action, -ACTION_BOUND, ACTION_BOUND)


def distance_batch(scenario: Scenario, wanted: int) -> int:
    """The largest batch of starts, at most ``wanted``, whose obstacle distances fit in
    :data:`DISTANCE_PAIRS`."""
    return max(1, min(wanted, DISTANCE_PAIRS // max(1, len(scenario.obstacles))))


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

    def select(self, loop: _Loop, block_length: int, also=None) -> tuple[_Loop, jax.Array]:
        """The carry with the starts due for checks first (those that could collide within the
        block, and those in ``also``), and the batch size (its index)."""
        margin = self.scenario.collision_distance + _CLEARANCE_SLACK + block_length * self.reach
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


def _start(scenario: Scenario, starts: jax.Array, steps: int, profile: Profile | None) -> _Loop:
    """Starts already in collision or outside the area terminate at step 0."""
    collision = dynamics.collided(scenario, starts)
    outside = dynamics.outside(scenario, starts)
    termination = jnp.where(collision, COLLISION, jnp.where(outside, EXIT, NONE))
    running = termination == NONE
    count = starts.shape[0]
    loop = _Loop(
        state=starts,
        checked_xy=starts[:, :2],
        checked_distance=dynamics.obstacle_distance(scenario, starts).astype(jnp.float32),
        goal_step=jnp.full(count, -1, jnp.int32),
        end_step=jnp.where(running, steps, 0).astype(jnp.int32),
        termination=termination.astype(jnp.int8),
        slot_start=jnp.arange(count, dtype=jnp.int32),
        nonfinite_step=jnp.full(count, -1, jnp.int32),
    )
    if profile is None:
        return loop
    return loop._replace(
        value_start=jnp.asarray(profile.value_start, jnp.float32),
        tracked=jnp.asarray(profile.tracked, bool) & running,
        sign=jnp.full(count, _HOLDS, jnp.int8),
        last_break=jnp.zeros(count, jnp.int32),
    )


class _RewardProfile:
    """The sign of Delta_j L with the reward as the value (Eq. 13), from bounds where they
    decide and from the exact obstacle distances of the checked starts where they do not."""

    def __init__(self, scenario: Scenario, steps: int):
        self.scenario, self.steps = scenario, steps
        self.reach = scenario.speed * scenario.dt

    def decide(self, loop: _Loop, block_length: int) -> tuple[_Loop, jax.Array]:
        """Bound reward(s_j) over the block for every running tracked start (the vehicle stays
        within block_length * V dt of where it is, Eqs. 4-5): the sign of the block where the
        bounds decide it; the undecided starts are returned, to be checked exactly."""
        scenario, reach = self.scenario, block_length * self.reach
        xy = loop.state[:, :2]
        slack = jnp.linalg.norm(xy - loop.checked_xy, axis=-1) + reach
        dist_target = dynamics.target_distance(scenario, xy)
        low = dynamics.distance_reward(
            scenario, dist_target + reach, jnp.maximum(loop.checked_distance - slack, 0.0)
        )
        high = dynamics.distance_reward(
            scenario, jnp.maximum(dist_target - reach, 0.0), loop.checked_distance + slack
        )
        value_start = loop.value_start
        margin = _BOUND_MARGIN * jnp.abs(value_start) + 1e-6
        sign = jnp.where(
            low > value_start + margin,
            _HOLDS,
            jnp.where(high < value_start - margin, _BREAKS, _UNDECIDED),
        ).astype(jnp.int8)
        deciding = loop.tracked & loop.running
        sign = jnp.where(deciding, sign, loop.sign)
        return loop._replace(sign=sign), deciding & (sign == _UNDECIDED)

    def front_step(self, loop: _Loop, size: int, was_running, stop, moved, checked_distance, step):
        """One step j of the profile for the first ``size`` slots (the checked starts, the
        undecided among them): their signs at s_j, exact from the obstacle distances just
        checked. The other slots' signs are constant over the block (:meth:`rest_of_block`)."""
        if size == 0:
            return loop, jnp.zeros((), jnp.int32)
        front = slice(0, size)
        dist_target = dynamics.target_distance(self.scenario, moved[front])
        values = dynamics.distance_reward(self.scenario, dist_target, checked_distance[front])
        decided = ~was_running[front] | (loop.sign[front] != _UNDECIDED)
        loop, holding = _profile_step(
            loop._replace(
                value_start=loop.value_start[front],
                tracked=loop.tracked[front],
                sign=loop.sign[front],
                last_break=loop.last_break[front],
            ),
            decided,
            stop[front],
            values,
            step,
            step < self.steps,
        )
        return loop, holding

    def rest_of_block(self, loop: _Loop, size: int, step_indices) -> tuple[_Loop, jax.Array]:
        """The slots after the first ``size`` over a whole block: their signs were decided by
        the bounds (or fixed at termination), so they hold or break at every step of it."""
        rest = slice(size, None)
        tracked, sign = loop.tracked[rest], loop.sign[rest]
        holding = jnp.sum(tracked & (sign == _HOLDS), dtype=jnp.int32)
        counted_steps = jnp.where(step_indices < self.steps, step_indices, 0)
        last_counted = jnp.max(counted_steps)  # the last step of the block before step n
        breaks = tracked & (sign == _BREAKS) & (last_counted > 0)
        last_break = loop.last_break.at[rest].set(
            jnp.where(breaks, last_counted, loop.last_break[rest])
        )
        return loop._replace(last_break=last_break), holding


def _profile_step(loop: _Loop, decided, stop, values, step_index, counts):
    """Fold the sign of Delta_j L at one step j into the running reductions.

    ``decided``: the starts whose sign the block's bounds decided (None: every sign from
    ``values``); the others take it from their exact ``values``. A start that terminates keeps
    its last sign from then on (it stays where it ended). Eq. 19 holds where value(s_j) >
    value(s_0) (Delta_j L < 0; a NaN breaks it), L > 0 being part of ``tracked``.
    """
    exact = jnp.where(values > loop.value_start, _HOLDS, _BREAKS).astype(jnp.int8)
    sign = exact if decided is None else jnp.where(decided, loop.sign, exact)
    breaks = loop.tracked & (sign == _BREAKS)
    last_break = jnp.where(breaks & counts, step_index, loop.last_break)
    holding = jnp.sum(loop.tracked & (sign == _HOLDS), dtype=jnp.int32)
    if decided is not None:
        loop = loop._replace(sign=jnp.where(stop, sign, loop.sign))
    return loop._replace(last_break=last_break), holding


def closed_loop(
    scenario: Scenario,
    actor_apply,
    actor_params: Any,
    starts: jax.Array,
    steps: int,
    record: bool = False,
    profile: Profile | None = None,
) -> LoopSummary:
    """Run Eq. 18 for ``steps`` steps from starts (N, 3); pure and traceable (jit it around).

    Each step: observation, action (Eq. 16), motion (Eqs. 4-10), then the termination of
    Sec. 2.2 (collision first, then leaving the area) at the state reached. ``record`` keeps
    the states of every step (for :func:`simulate`); the grid analysis needs only the summary.
    ``goal_step`` is the first j at which s_j was within the goal radius while running (-1 if
    never). ``profile`` adds the horizon profile of Eq. 19 (module docstring) to the summary.
    """
    starts = jnp.asarray(starts, jnp.float32)
    checks = _Checks(scenario, starts.shape[0])
    by_reward = profile is not None and profile.critic is None
    bounds = _RewardProfile(scenario, steps) if by_reward else None

    def advance(loop: _Loop, step_index, size: int):
        was_running = loop.running
        newly = was_running & (loop.goal_step < 0) & dynamics.reached_goal(scenario, loop.state)
        goal_step = jnp.where(newly, step_index - 1, loop.goal_step)
        raw = raw_action(actor_apply, actor_params, scenario, loop.state)
        action = jnp.clip(raw, -ACTION_BOUND, ACTION_BOUND)
        first_bad = was_running & ~jnp.isfinite(raw) & (loop.nonfinite_step < 0)
        critic_values = None
        if profile is not None and not by_reward:  # Q(s_{j-1}, pi(s_{j-1})) for step j - 1
            critic_values = jnp.asarray(profile.critic(loop.state, action), jnp.float32)
        moved = dynamics.step(scenario, loop.state, action)
        hit, checked_xy, checked_distance = checks.run(size, moved, loop)
        exited = dynamics.outside(scenario, moved) & ~hit
        stop = was_running & (hit | exited)
        termination = jnp.where(stop, jnp.where(hit, COLLISION, EXIT), loop.termination)
        holding = None
        if by_reward:  # Delta_j L at s_j = the moved state; step n is the caller's (value_end)
            front, holding = bounds.front_step(
                loop, size, was_running, stop, moved, checked_distance, step_index
            )
            if size:
                loop = loop._replace(
                    sign=loop.sign.at[:size].set(front.sign),
                    last_break=loop.last_break.at[:size].set(front.last_break),
                )
        elif profile is not None:  # Delta_{j-1} L from the critic, for j - 1 >= 1
            loop, holding = _profile_step(
                loop, None, stop, critic_values, step_index - 1, step_index > 1
            )
        loop = loop._replace(
            state=jnp.where(was_running[:, None], moved, loop.state),
            checked_xy=checked_xy,
            checked_distance=checked_distance,
            goal_step=goal_step,
            end_step=jnp.where(stop, step_index, loop.end_step),
            termination=termination.astype(jnp.int8),
            nonfinite_step=jnp.where(first_bad, step_index, loop.nonfinite_step),
        )
        return loop, ((loop.state if record else None), holding)

    def block(loop: _Loop, step_indices):
        also = None
        if by_reward:
            loop, also = bounds.decide(loop, step_indices.shape[0])
        loop, tier = checks.select(loop, step_indices.shape[0], also)

        def steps_checking(size: int):
            def run(loop: _Loop):
                if not by_reward:
                    return jax.lax.scan(lambda c, k: advance(c, k, size), loop, step_indices)
                loop, rest_holding = bounds.rest_of_block(loop, size, step_indices)
                loop, (path, holding) = jax.lax.scan(
                    lambda c, k: advance(c, k, size), loop, step_indices
                )
                return loop, (path, holding + rest_holding)

            return run

        # One compiled copy of the block per batch size: no control flow inside the steps.
        branches = [steps_checking(size) for size in checks.sizes]
        loop, (path, holding) = jax.lax.switch(tier, branches, loop)
        if record:  # back to the order of the starts
            path = jnp.zeros_like(path).at[:, loop.slot_start].set(path)
        return loop, (path, holding)

    step_indices = jnp.arange(1, steps + 1, dtype=jnp.int32)
    blocks, rest = divmod(steps, _CHECK_BLOCK)
    loop, paths, holdings = _start(scenario, starts, steps, profile), [], []
    if blocks:
        loop, (path, holding) = jax.lax.scan(
            block, loop, step_indices[: blocks * _CHECK_BLOCK].reshape(blocks, _CHECK_BLOCK)
        )
        paths.append(None if path is None else path.reshape(-1, *starts.shape))
        holdings.append(None if holding is None else holding.reshape(-1))
    if rest:
        loop, (path, holding) = block(loop, step_indices[blocks * _CHECK_BLOCK :])
        paths.append(path)
        holdings.append(holding)
    loop = loop.in_start_order()
    newly = loop.running & (loop.goal_step < 0) & dynamics.reached_goal(scenario, loop.state)
    goal_step = jnp.where(newly, steps, loop.goal_step)
    path = jnp.concatenate(paths) if record else None
    summary = LoopSummary(
        loop.state,
        loop.end_step,
        loop.termination,
        goal_step >= 0,
        path,
        goal_step,
        nonfinite_step=loop.nonfinite_step,
    )
    if profile is None:
        return summary
    return _finish_profile(scenario, actor_apply, actor_params, profile, loop, holdings, summary)


def _finish_profile(scenario, actor_apply, actor_params, profile, loop, holdings, summary):
    """Step n of the profile from value(s_n), which the caller also uses for Delta_n L."""
    final = loop.state
    if profile.critic is None:
        value_end = dynamics.reward(scenario, final[:, :2]).astype(jnp.float32)
        holding = jnp.concatenate(holdings)[:-1]  # steps 1..n-1
    else:
        action = policy_action(actor_apply, actor_params, scenario, final)
        value_end = jnp.asarray(profile.critic(final, action), jnp.float32)
        holding = jnp.concatenate(holdings)[1:]  # the outputs of steps 2..n are j = 1..n-1
    holds = value_end > loop.value_start
    steps = holding.shape[0] + 1
    last_break = jnp.where(loop.tracked & ~holds, steps, loop.last_break)
    final_holding = jnp.sum(loop.tracked & holds, dtype=jnp.int32)
    return summary._replace(
        value_end=value_end,
        last_break=last_break,
        holding=jnp.concatenate([holding, final_holding[None]]),
    )


def check_finite_actions(starts: np.ndarray, nonfinite_step: np.ndarray) -> None:
    """Refuse rollouts in which the policy returned NaN or inf: they have no outcome (a NaN
    state never collides, leaves or arrives), so counting them as ``none`` or ``goal`` would be
    wrong. The message names how many starts, the first step and a start where it happened."""
    bad = np.flatnonzero(np.asarray(nonfinite_step) >= 0)
    if bad.size == 0:
        return
    first = bad[np.argmin(np.asarray(nonfinite_step)[bad])]
    x, y, theta = (float(value) for value in np.asarray(starts)[first])
    raise NonFiniteActionError(
        f"the policy returned a non-finite action (NaN or inf) from {bad.size:,} of "
        f"{len(nonfinite_step):,} starts, first at step {int(nonfinite_step[first])}, e.g. from "
        f"(x, y, theta) = ({x:.6g}, {y:.6g}, {theta:.6g}); their rollouts have no outcome"
    )


def outcome_codes(termination, reached_goal):
    """The navigation outcome code per start: GOAL if reached, else how the rollout ended."""
    return np.where(np.asarray(reached_goal), GOAL, np.asarray(termination)).astype(np.int8)


@functools.partial(jax.jit, static_argnames=("scenario", "actor_apply", "steps"))
def _trajectories(actor_params, starts, *, scenario, actor_apply, steps):
    return closed_loop(scenario, actor_apply, actor_params, starts, steps, record=True)


_reward = jax.jit(dynamics.reward, static_argnums=0)


@dataclass(frozen=True, eq=False)
class Trajectories:
    """Closed-loop trajectories from N starts (:func:`simulate`).

    ``states`` (N, steps+1, 3): s_0..s_n, frozen from ``end_step`` on when the rollout
    terminated; ``outcome`` (N,) str, one of :data:`OUTCOMES`; ``end_step`` (N,) int;
    ``goal_step`` (N,) int: the first step within the goal radius, -1 if never.
    """

    scenario: Scenario
    states: np.ndarray
    outcome: np.ndarray
    end_step: np.ndarray
    termination: np.ndarray
    reached_goal: np.ndarray
    goal_step: np.ndarray | None = None

    def to_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        """The trajectories as plain arrays (outcomes as codes), names prefixed."""
        arrays = {
            "states": self.states,
            "outcome": np.asarray([OUTCOMES.index(name) for name in self.outcome], np.int8),
            "end_step": self.end_step,
            "termination": self.termination,
            "reached_goal": self.reached_goal,
        }
        if self.goal_step is not None:
            arrays["goal_step"] = self.goal_step
        return {prefix + name: array for name, array in arrays.items()}

    @classmethod
    def from_arrays(
        cls, scenario: Scenario, arrays: dict[str, np.ndarray], prefix: str = ""
    ) -> Trajectories:
        """The inverse of :meth:`to_arrays`; a missing or mis-shaped array raises ValueError."""
        try:
            states = arrays[prefix + "states"]
        except KeyError:
            raise ValueError(f"{prefix}states is missing") from None
        if states.ndim != 3 or states.shape[2] != 3:
            raise ValueError(f"{prefix}states has shape {states.shape}, expected (N, steps+1, 3)")
        count = states.shape[0]
        loaded = {}
        for name in ("outcome", "end_step", "termination", "reached_goal", "goal_step"):
            array = arrays.get(prefix + name)
            if array is None and name == "goal_step":
                continue
            if array is None or array.shape != (count,):
                shape = None if array is None else array.shape
                raise ValueError(f"{prefix}{name} has shape {shape}, expected ({count},)")
            loaded[name] = array
        if loaded["outcome"].min(initial=0) < 0 or loaded["outcome"].max(initial=0) >= len(
            OUTCOMES
        ):
            raise ValueError(f"{prefix}outcome holds codes outside 0..3")
        return cls(
            scenario=scenario,
            states=states,
            outcome=np.asarray(OUTCOMES)[loaded["outcome"].astype(int)],
            end_step=loaded["end_step"],
            termination=loaded["termination"],
            reached_goal=loaded["reached_goal"].astype(bool),
            goal_step=loaded.get("goal_step"),
        )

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
        """reward(s_k) (Eq. 13) along every trajectory, (N, steps+1); compiled, so that the
        distances to every obstacle point are reduced on the fly, not held in memory."""
        return np.asarray(_reward(self.scenario, self.states[..., :2]), np.float64)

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
    if not (np.abs(array) <= FLOAT32_MAX).all():
        raise AnalysisError("starts must be finite numbers (in float32)")
    return array.astype(np.float32)


def checked_steps(steps, name: str = "steps", unit: str = "steps") -> int:
    """A positive whole number of ``unit`` (an int, or a float with a whole value)."""
    whole = isinstance(steps, int | np.integer) or (
        isinstance(steps, float | np.floating) and float(steps).is_integer()
    )
    if isinstance(steps, bool) or not whole or steps <= 0:
        raise AnalysisError(f"{name} must be a positive whole number of {unit}, got {steps!r}")
    return int(steps)


def checked_horizon(steps, name: str = "horizon") -> int:
    """A number of closed-loop steps, at most :data:`MAX_HORIZON`."""
    steps = checked_steps(steps, name)
    if steps > MAX_HORIZON:
        raise AnalysisError(
            f"{name} must be at most {MAX_HORIZON:,} steps (the vehicle travels "
            f"{MAX_HORIZON:,} x V dt), got {steps:,}"
        )
    return steps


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
    steps = checked_horizon(steps, option("steps"))
    starts = checked_starts(starts)
    states = starts.shape[0] * (steps + 1)
    if states > MAX_RECORDED_STATES:
        raise AnalysisError(
            f"{starts.shape[0]:,} starts x {steps + 1:,} states are {states:.3g} states to "
            f"record, more than {MAX_RECORDED_STATES:.3g}; choose fewer starts or steps"
        )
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
    check_finite_actions(starts, summary.nonfinite_step)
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
        goal_step=np.asarray(summary.goal_step),
    )


__all__ = [
    "COLLISION",
    "EXIT",
    "GOAL",
    "NONE",
    "OUTCOMES",
    "LoopSummary",
    "Profile",
    "Trajectories",
    "check_finite_actions",
    "closed_loop",
    "distance_batch",
    "outcome_codes",
    "policy_action",
    "simulate",
    "trajectory_starts",
]

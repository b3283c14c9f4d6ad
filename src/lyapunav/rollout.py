"""Closed-loop rollouts from many starts at once: s(t+1) = f(s(t), pi(s(t))) (Eq. 18).

One ``jax.lax.scan`` over the steps, every start in one batch, every equation from
:mod:`lyapunav.dynamics`. A rollout terminates at its first collision or exit (Sec. 2.2); what it
does then is the caller's convention (SPEC.md, Lyapunov analysis): ``freeze=True`` (``strict``)
keeps it at its final state, so s_n is where it ended; ``freeze=False`` (``paper``, Figure 4
literally) runs all n steps whatever happens. Either way the outcome (SPEC.md,
:func:`outcome_codes`) is how the rollout, with termination, ended: ``collision`` or ``exit``
even after passing the goal; else ``goal`` if it came within the goal radius at some step; else
``none`` (running at step n). ``reached_goal`` records any pass within the goal radius.

**Decision (goal).** The states that count for ``reached_goal`` are those the vehicle was in
while running: s_0..s_{k-1} for a rollout that terminated at step k, s_0..s_n for one running at
step n; not the state reached by the terminating step, nor, without freezing, any after it.

**Step 0.** A start in collision or outside the area terminates at step 0. That is decided
exactly on the host (:func:`start_terminations`; SPEC.md: a start exactly at the collision
distance is feasible, whatever the float precision of the rollout) and given to
:func:`closed_loop`, so such a start runs even where float32 reads it a hair inside. From step 1
on, the states reached are checked in float32, as the environment checks them: if the first
step ends within the collision distance, the outcome is ``collision`` at step 1.

**Collision checks.** Every block of steps only the starts that could come within the collision
distance during the block are checked, exactly, at every step of it
(:mod:`lyapunav.collision_checks`): the same terminations as checking every start at every step.

**Horizon profile.** Given a :class:`Profile`, the scan also follows the sign of Delta_j L =
value(s_0) - value(s_j) (Eq. 19) at every step j, per start, with running reductions only: the
last step at which Delta_j L >= 0, and per step the tracked starts with Delta_j L < 0. With the
reward as the value (Eq. 13), at the start of each block the reward over the block is bounded
from the last exact obstacle distance (1-Lipschitz) and the exact target distance (the vehicle
moves at most block_length * V dt); where the bounds do not decide the sign, the start joins the
collision checks, whose obstacle distances are exact at every step. With the critic as the
value, Q(s_j, pi(s_j)) is evaluated at every step with the action the step computes.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from lyapunav import dynamics
from lyapunav.collision_checks import CollisionChecks, block_length
from lyapunav.policies import ACTION_BOUND, ActorApply, policy_action, raw_action
from lyapunav.scenario import Scenario

#: Navigation outcomes (SPEC.md), by code: the arrays store the index into this tuple.
OUTCOMES = ("none", "goal", "exit", "collision")
NONE, GOAL, EXIT, COLLISION = range(len(OUTCOMES))
#: The name of the rule by which :func:`outcome_codes` gives the outcomes (module docstring):
#: how the rollout ended, then whether it passed the goal.
OUTCOME_RULE = "ended"

#: Signs of Delta_j L kept by the horizon profile: not decided by the bounds (checked exactly
#: at every step of the block), Eq. 19 holds (Delta L < 0 and L > 0), Eq. 19 breaks.
_UNDECIDED, _HOLDS, _BREAKS = 0, 1, 2
#: Relative margin between a reward bound and value(s_0) for the bound to decide (float32 safe).
_BOUND_MARGIN = 1e-5


class Profile(NamedTuple):
    """What the horizon profile of Eq. 19 needs per start (see the module docstring).

    ``value_start``: value(s_0) in float32, compared as value(s_j) > value(s_0) (the exact
    reward given as the largest float32 at or below it keeps that comparison exact);
    ``tracked``: the counted starts (padding left out); ``critic``: None for the reward, else
    ``critic(state, action) -> (N,)``, Q(s, a) (Eq. 17).
    """

    value_start: jax.Array
    tracked: jax.Array
    critic: Any = None


class LoopSummary(NamedTuple):
    """What a closed-loop rollout leaves, per start (arrays with the starts' leading axis)."""

    final_state: jax.Array  # (N, 3): s_n (with freezing, the state where it terminated)
    end_step: jax.Array  # (N,) int32: step at which it terminated; n if still running
    termination: jax.Array  # (N,) int8: NONE (still running), EXIT or COLLISION
    reached_goal: jax.Array  # (N,) bool: within the goal radius while running
    path: jax.Array | None  # (n, N, 3): s_1..s_n (with freezing, frozen after it), if recorded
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

    def moving(self, freeze: bool) -> jax.Array:
        """The starts the next step moves: the running ones with freezing, else every one."""
        return self.running if freeze else jnp.ones_like(self.running)

    def permuted(self, source: jax.Array) -> _Loop:
        """Slot i takes what slot ``source[i]`` held."""
        return _Loop(
            *(None if array is None else jnp.take(array, source, axis=0) for array in self)
        )

    def in_start_order(self) -> _Loop:
        """Back to the order of the starts given."""
        return self.permuted(jnp.argsort(self.slot_start))


def start_terminations(scenario: Scenario, positions: ArrayLike) -> np.ndarray:
    """The termination at step 0 of rollouts from ``positions`` (N, 2 or more), decided exactly
    on the host in float64 (:meth:`~lyapunav.scenario.Scenario.start_collided`,
    :meth:`~lyapunav.scenario.Scenario.start_outside`; module docstring): COLLISION, else EXIT, else
    NONE (running), int8."""
    collision = scenario.start_collided(positions)
    outside = scenario.start_outside(positions)
    return np.where(collision, COLLISION, np.where(outside, EXIT, NONE)).astype(np.int8)


def _start(scenario: Scenario, starts, steps: int, profile, start_termination, freeze) -> _Loop:
    """Starts in collision or outside the area terminate at step 0: as ``start_termination``
    says (the exact classification), or, without it, as float32 reads the starts."""
    if start_termination is None:
        collision = dynamics.collided(scenario, starts)
        outside = dynamics.outside(scenario, starts)
        termination = jnp.where(collision, COLLISION, jnp.where(outside, EXIT, NONE))
    else:
        termination = jnp.asarray(start_termination)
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
        tracked=jnp.asarray(profile.tracked, bool) & (running if freeze else True),
        sign=jnp.full(count, _HOLDS, jnp.int8),
        last_break=jnp.zeros(count, jnp.int32),
    )


class _RewardProfile:
    """The sign of Delta_j L with the reward as the value (Eq. 13), from bounds where they
    decide and from the exact obstacle distances of the checked starts where they do not."""

    def __init__(self, scenario: Scenario, steps: int, freeze: bool):
        self.scenario, self.steps, self.freeze = scenario, steps, freeze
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
        deciding = loop.tracked & loop.moving(self.freeze)
        sign = jnp.where(deciding, sign, loop.sign)
        return loop._replace(sign=sign), deciding & (sign == _UNDECIDED)

    def front_step(self, loop: _Loop, size: int, was_moving, stop, moved, checked_distance, step):
        """One step j of the profile for the first ``size`` slots (the checked starts, the
        undecided among them): their signs at s_j, exact from the obstacle distances just
        checked. The other slots' signs are constant over the block (:meth:`rest_of_block`).
        ``stop``: the starts that terminate at this step and stay there (with freezing)."""
        if size == 0:
            return loop, jnp.zeros((), jnp.int32)
        front = slice(0, size)
        dist_target = dynamics.target_distance(self.scenario, moved[front])
        values = dynamics.distance_reward(self.scenario, dist_target, checked_distance[front])
        decided = ~was_moving[front] | (loop.sign[front] != _UNDECIDED)
        head = loop._replace(
            value_start=loop.value_start[front],
            tracked=loop.tracked[front],
            sign=loop.sign[front],
            last_break=loop.last_break[front],
        )
        return _profile_step(head, decided, stop[front], values, step, step < self.steps)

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
    ``values``); the others take it from their exact ``values``. A start that ``stop``s (it
    terminates and, with freezing, stays where it ended) keeps its last sign from then on.
    Eq. 19 holds where value(s_j) > value(s_0) (Delta_j L < 0; a NaN breaks it), L > 0 being
    part of ``tracked``.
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
    actor_apply: ActorApply,
    actor_params: Any,
    starts: ArrayLike,
    steps: int,
    record: bool = False,
    profile: Profile | None = None,
    *,
    start_termination: ArrayLike | None = None,
    freeze: bool = True,
) -> LoopSummary:
    """Run Eq. 18 for ``steps`` steps from starts (N, 3); pure and traceable (jit it around).

    Each step: observation, action (Eq. 16), motion (Eqs. 4-10), then the termination of
    Sec. 2.2 (collision first, then leaving the area) at the state reached. ``record`` keeps the
    states of every step (for :func:`~lyapunav.trajectories.simulate`); the grid analysis needs
    only the summary. ``goal_step`` is the first j at which s_j was within the goal radius while
    running (-1 if never). ``profile`` adds the horizon profile of Eq. 19 (module docstring).

    ``start_termination``: (N,) the termination codes at step 0 from the exact classification
    (:func:`start_terminations`); None: as float32 reads the starts (as the environment reads
    the states it reaches). ``freeze``: a terminated rollout stays where it ended (``strict``);
    False: it runs on to step n (``paper``, Figure 4 literally), its outcome still from its first
    collision or exit. A static choice: one compiled program per convention.
    """
    starts = jnp.asarray(starts, jnp.float32)
    checks = CollisionChecks(scenario, starts.shape[0])
    by_reward = profile is not None and profile.critic is None
    bounds = _RewardProfile(scenario, steps, freeze) if by_reward else None

    def advance(loop: _Loop, step_index, size: int):
        was_running = loop.running
        was_moving = loop.moving(freeze)
        newly = was_running & (loop.goal_step < 0) & dynamics.reached_goal(scenario, loop.state)
        goal_step = jnp.where(newly, step_index - 1, loop.goal_step)
        raw = raw_action(actor_apply, actor_params, scenario, loop.state)
        action = jnp.clip(raw, -ACTION_BOUND, ACTION_BOUND)
        first_bad = was_moving & ~jnp.isfinite(raw) & (loop.nonfinite_step < 0)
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
            stays = stop if freeze else jnp.zeros_like(stop)
            front, holding = bounds.front_step(
                loop, size, was_moving, stays, moved, checked_distance, step_index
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
            state=jnp.where(was_moving[:, None], moved, loop.state),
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
    length = block_length(steps)
    blocks, rest = divmod(steps, length)
    loop = _start(scenario, starts, steps, profile, start_termination, freeze)
    paths, holdings = [], []
    if blocks:
        loop, (path, holding) = jax.lax.scan(
            block, loop, step_indices[: blocks * length].reshape(blocks, length)
        )
        paths.append(None if path is None else path.reshape(-1, *starts.shape))
        holdings.append(None if holding is None else holding.reshape(-1))
    if rest:
        loop, (path, holding) = block(loop, step_indices[blocks * length :])
        paths.append(path)
        holdings.append(holding)
    loop = loop.in_start_order()
    newly = loop.running & (loop.goal_step < 0) & dynamics.reached_goal(scenario, loop.state)
    goal_step = jnp.where(newly, steps, loop.goal_step)
    path = jnp.concatenate(paths) if record else None
    ends = (loop.state, loop.end_step, loop.termination, goal_step >= 0, path, goal_step)
    summary = LoopSummary(*ends, nonfinite_step=loop.nonfinite_step)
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


def outcome_codes(termination: ArrayLike, reached_goal: ArrayLike) -> np.ndarray:
    """The navigation outcome code per start (SPEC.md; :data:`OUTCOME_RULE`): COLLISION or EXIT
    if the rollout ended so, even after passing the goal; else GOAL if it came within the goal
    radius at some step; else NONE (still running at step n)."""
    termination = np.asarray(termination)
    passed = np.where(np.asarray(reached_goal, bool), GOAL, NONE)
    return np.where(termination != NONE, termination, passed).astype(np.int8)


__all__ = [
    "COLLISION",
    "EXIT",
    "GOAL",
    "NONE",
    "OUTCOMES",
    "OUTCOME_RULE",
    "LoopSummary",
    "Profile",
    "closed_loop",
    "outcome_codes",
    "start_terminations",
]

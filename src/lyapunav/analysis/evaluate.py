"""The compiled evaluation of many starts: each start's closed loop (Eq. 18) and the values at
s_0 and s_n that the Lyapunov function and its increment are built from (Eq. 19).

The grid analysis (:mod:`lyapunav.analysis.analyze`), the random-start certificate and the
counterexample search (:mod:`lyapunav.analysis.search`) all evaluate their starts here, within
the same limits (:func:`check_workload`), under the same conventions
(:mod:`lyapunav.analysis.conventions`).

**Exact start classes** (SPEC.md). Whether a start is infeasible (in collision or outside the
area) and, with the reward as the value, value(s_0) = reward(s_0) (so L and the target peak) are
computed on the host in float64 from the start's given values (the grid's decimal values:
:func:`lyapunav.dynamics.start_infeasible`, :func:`lyapunav.dynamics.start_reward`), never
from the float32 in which the rollouts run; the rollouts start from that classification
(:func:`lyapunav.rollout.start_terminations`). A reward within :data:`PEAK_TOLERANCE` of MaxReward
is MaxReward (L = 0: in the peak, SPEC.md's L <= 0).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from lyapunav import dynamics
from lyapunav.analysis.conventions import (
    DEFAULT_CONVENTIONS,
    Conventions,
    counts_infeasible,
    freezes,
)
from lyapunav.collision_checks import distance_batch
from lyapunav.errors import AnalysisError
from lyapunav.policies import (
    CompiledPolicy,
    check_finite_actions,
    describe,
    has_critic,
    policy_action,
)
from lyapunav.rollout import NONE, Profile, closed_loop, start_terminations
from lyapunav.scenario import Scenario

#: The most starts of one analysis, grid or random (about 50 bytes per start are kept): the
#: 0.01 m grid of the paper's area at 8 headings has 12.7 million.
MAX_STARTS = 16_000_000
#: The most closed-loop steps of one run (starts x horizon; the 0.01 m grid at 8 headings and
#: n = 200 needs 2.5e9): beyond, a run takes hours even on a GPU.
MAX_START_STEPS = 1e10
#: The most obstacle distances (Eq. 11) one run may need: starts x horizon x obstacle points,
#: the bound with every start checked at every step (3.1e11 for the 0.01 m grid at 8 headings
#: on the paper's map, whose 121 points are few).
MAX_DISTANCE_WORK = 2e12
#: Relative tolerance of the exact peak test (module docstring): far below any real gap between
#: the rewards of decimal starts and MaxReward, far above float64's error (about 1e-15).
PEAK_TOLERANCE = 1e-10


def state_value(
    scenario: Scenario,
    actor_apply: Callable,
    critic_apply: Callable | None,
    actor_params: Any,
    critic_params: Any,
    state: ArrayLike,
) -> jax.Array:
    """The value the Lyapunov function is built from: reward(s) (Eq. 13), or Q(s, pi(s))
    (Eq. 17, Figure 4) when a critic is given."""
    if critic_apply is None:
        return dynamics.reward(scenario, state[..., :2])
    action = policy_action(actor_apply, actor_params, scenario, state)
    values = critic_apply(critic_params, dynamics.observe(scenario, state), action)
    return jnp.asarray(values, jnp.float32)


@functools.partial(
    jax.jit,
    static_argnames=("scenario", "actor_apply", "critic_apply", "horizon", "profile", "freeze"),
)
def _evaluate(
    actor_params,
    critic_params,
    starts,
    start_termination,
    exact_value=None,
    tracked=None,
    peak_value=None,
    *,
    scenario,
    actor_apply,
    critic_apply,
    horizon,
    profile=False,
    freeze=True,
):
    """One chunk of starts: the rollout summary and the values at s_0 and s_n.

    ``start_termination``: the exact classification at step 0; ``exact_value``: with the reward
    as the value, the exact reward(s_0) as the largest float32 at or below it, so that
    value(s_j) > value(s_0) is the exact comparison. ``profile``: also the horizon profile
    (:mod:`lyapunav.analysis.horizon`) over the counted starts, ``tracked`` (padding left out);
    with the critic, its peak (value(s_0) >= ``peak_value``, MaxReward as the smallest float32 at
    or above it) is left out here, on its float32 values. ``freeze``: the convention.
    """
    value = functools.partial(
        state_value, scenario, actor_apply, critic_apply, actor_params, critic_params
    )
    value_start = value(starts) if exact_value is None else exact_value
    request = None
    if profile:
        critic = None
        if critic_apply is not None:

            def critic(state, action):
                return critic_apply(critic_params, dynamics.observe(scenario, state), action)

            tracked = tracked & ~(value_start >= peak_value)
        request = Profile(value_start, tracked, critic)
    summary = closed_loop(
        scenario,
        actor_apply,
        actor_params,
        starts,
        horizon,
        profile=request,
        start_termination=start_termination,
        freeze=freeze,
    )
    out = {
        "value_start": value_start,
        "value_end": summary.value_end if profile else value(summary.final_state),
        "final_state": summary.final_state,
        "end_step": summary.end_step,
        "termination": summary.termination,
        "reached_goal": summary.reached_goal,
        "goal_step": summary.goal_step,
        "nonfinite_step": summary.nonfinite_step,
    }
    if profile:
        out["last_break"] = summary.last_break
        out["holding"] = summary.holding
    return out


def float32_below(values: ArrayLike) -> np.ndarray:
    """The largest float32 at or below each float64 value: for a float32 v, v > value exactly
    when v > float32_below(value) (no float32 lies strictly between the two)."""
    values = np.asarray(values, np.float64)
    rounded = values.astype(np.float32)
    return np.where(rounded > values, np.nextafter(rounded, np.float32(-np.inf)), rounded)


def peak_value(max_reward: float) -> np.float32:
    """The smallest float32 v with v >= MaxReward: value(s_0) >= it exactly when L <= 0."""
    value = np.float32(max_reward)
    if float(value) < max_reward:
        value = np.nextafter(value, np.float32(np.inf))
    return value


def _progress(total: int, enabled: bool) -> Progress:
    return Progress(
        TextColumn("Lyapunov analysis (Eq. 19)"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("starts"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        disable=not enabled,
    )


def balanced_chunk(total: int, chunk: int) -> int:
    """The chunk size that splits ``total`` starts into as few chunks of at most ``chunk`` as
    possible, of equal size (the last padded by less than one start per chunk)."""
    chunks = -(-total // chunk)
    return -(-total // chunks)


def evaluate_starts(
    runner: CompiledPolicy,
    scenario: Scenario,
    starts: np.ndarray,
    horizon: int,
    critic: bool,
    chunk: int,
    progress: bool | None = None,
    *,
    profile: bool = False,
    max_reward: float | None = None,
    positions: ArrayLike | None = None,
    conventions: Conventions = DEFAULT_CONVENTIONS,
) -> dict[str, np.ndarray]:
    """Run :func:`_evaluate` over the starts chunk by chunk (the last chunk padded), so that the
    memory is bounded by the chunk, not the grid; one compiled program serves every chunk (and
    convention). On a large map the chunk is smaller
    (:func:`~lyapunav.collision_checks.distance_batch`).

    ``positions``: the starts' exact (x, y), float64, which the start classes are decided on
    (module docstring): (N, 2), or (N / K, 2) for starts that repeat them K times (the grid at K
    headings); None: the float32 starts' own values. The result's ``infeasible`` is that
    classification and, with the reward, ``value_start`` the exact reward(s_0), float64.
    ``profile``: also the horizon profile over the counted starts (L > 0 for ``max_reward``,
    infeasible starts counted under ``paper``): ``last_break`` per start and ``holding``
    (horizon,), summed over the chunks.
    """
    total = starts.shape[0]
    size = min(distance_batch(scenario, chunk), total)
    positions = np.asarray(starts[:, :2] if positions is None else positions, np.float64)
    repeats, rest = divmod(total, positions.shape[0])  # the positions' classes, computed once
    if rest:
        raise ValueError(f"{positions.shape[0]} positions do not repeat into {total} starts")
    peak = scenario.max_reward if max_reward is None else max_reward
    exact = None if critic else np.tile(exact_start_values(scenario, positions, peak), repeats)
    termination = np.tile(start_terminations(scenario, positions), repeats)
    per_start = _start_classes(termination, exact, profile, peak, conventions)
    pieces: dict[str, list[np.ndarray]] = {}
    kwargs = {
        "scenario": scenario,
        "actor_apply": runner.actor_apply,
        "critic_apply": runner.critic_apply if critic else None,
        "horizon": horizon,
        "profile": profile,
        "freeze": freezes(conventions),
    }
    critic_peak = jnp.asarray(peak_value(peak)) if profile and critic else None
    holding = np.zeros(horizon, np.int64)
    critic_params = runner.critic_params if critic else ()
    show = total > size if progress is None else progress
    with _progress(total, show) as bar:
        task = bar.add_task("analysis", total=total)
        for begin in range(0, total, size):
            filled = min(size, total - begin)
            chunk_inputs = [
                None if array is None else jnp.asarray(_padded(array[begin : begin + size], size))
                for array in (starts, *per_start.values())
            ]
            if profile:  # the padding is not tracked
                chunk_inputs[-1] = chunk_inputs[-1] & (jnp.arange(size) < filled)
            out = _evaluate(
                runner.actor_params, critic_params, *chunk_inputs, critic_peak, **kwargs
            )
            if profile:
                holding += np.asarray(out.pop("holding"), np.int64)
            for name, array in out.items():
                pieces.setdefault(name, []).append(np.asarray(array)[:filled])
            bar.advance(task, filled)
    result = {name: np.concatenate(parts) for name, parts in pieces.items()}
    check_finite_actions(starts, result.pop("nonfinite_step"))
    result["infeasible"] = per_start["start_termination"] != NONE
    if exact is not None:
        result["value_start"] = exact
    if profile:
        result["holding"] = holding
    return result


def exact_start_values(scenario: Scenario, positions: ArrayLike, max_reward: float) -> np.ndarray:
    """reward(s_0) (Eq. 13) of starts at ``positions`` (N, 2), exact in float64
    (:func:`lyapunav.dynamics.start_reward`), MaxReward where within :data:`PEAK_TOLERANCE` of
    it: the value L and the target peak are decided on (module docstring)."""
    reward = dynamics.start_reward(scenario, positions)
    at_peak = np.abs(reward - max_reward) <= PEAK_TOLERANCE * abs(max_reward)
    return np.where(at_peak, np.float64(max_reward), reward)


def _start_classes(
    termination: np.ndarray,
    exact: np.ndarray | None,
    profile: bool,
    max_reward: float,
    conventions: Conventions,
) -> dict[str, np.ndarray | None]:
    """The per-start inputs of :func:`_evaluate` decided on the host, exactly (module
    docstring): the termination at step 0, the exact reward(s_0) (``exact``, None with the
    critic) as a float32 at or below it, and, with a profile, the starts it tracks (counted
    under the conventions; with the reward, off the exact peak)."""
    tracked = None
    if profile:
        tracked = np.ones(termination.shape, bool)
        if not counts_infeasible(conventions):
            tracked &= termination == NONE
        if exact is not None:
            tracked &= ~(exact >= max_reward)
    return {
        "start_termination": termination,
        "exact_value": None if exact is None else float32_below(exact),
        "tracked": tracked,
    }


def _padded(array: np.ndarray, size: int) -> np.ndarray:
    """The chunk filled to ``size`` with copies of its first start."""
    missing = size - array.shape[0]
    return array if missing <= 0 else np.concatenate([array, np.repeat(array[:1], missing, 0)])


def check_critic(runner: CompiledPolicy, scenario: Scenario) -> None:
    """A value "critic" needs a critic that gives one Q per observation (Figure 4): refuse,
    before any work, a policy without one or a critic of another shape."""
    if not has_critic(runner):
        raise AnalysisError(
            f"value 'critic' needs a critic, and {describe(runner)['type']} has none "
            "(critic_apply + critic_params, or q)"
        )
    observation = jnp.asarray([[*scenario.target[:2], 0.0, 0.0]] * 2, jnp.float32)
    try:
        values = np.asarray(
            runner.critic_apply(runner.critic_params, observation, jnp.zeros(2, jnp.float32))
        )
    except Exception as exc:
        raise AnalysisError(f"the critic fails on observations of shape (2, 4): {exc}") from None
    if values.shape != (2,):
        raise AnalysisError(f"the critic returned shape {values.shape} for 2 observations")


def check_workload(starts: float, horizon: int, scenario: Scenario, what: str, fix: str) -> None:
    """Refuse, before any work, a run beyond :data:`MAX_STARTS`, :data:`MAX_START_STEPS` or
    :data:`MAX_DISTANCE_WORK`; the message gives the estimate (``what`` describes the starts,
    ``fix`` what to change)."""
    points = max(1, len(scenario.obstacles))
    steps = starts * horizon
    if starts > MAX_STARTS:
        problem = f"more than {MAX_STARTS:,}"
    elif steps > MAX_START_STEPS:
        problem = (
            f"at horizon {horizon:,} need {steps:.3g} closed-loop steps, more than "
            f"{MAX_START_STEPS:.3g}"
        )
    elif steps * points > MAX_DISTANCE_WORK:
        problem = (
            f"at horizon {horizon:,} with {points:,} obstacle points need up to "
            f"{steps * points:.3g} obstacle distances (Eq. 11), more than {MAX_DISTANCE_WORK:.3g}"
        )
    else:
        return
    raise AnalysisError(f"{what} {problem}; {fix}")


__all__ = [
    "MAX_DISTANCE_WORK",
    "MAX_STARTS",
    "MAX_START_STEPS",
    "balanced_chunk",
    "check_critic",
    "check_workload",
    "PEAK_TOLERANCE",
    "evaluate_starts",
    "exact_start_values",
    "float32_below",
    "peak_value",
    "state_value",
]

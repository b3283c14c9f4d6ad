"""The compiled evaluation of many starts: each start's closed loop (Eq. 18) and the values at
s_0 and s_n that the Lyapunov function and its increment are built from (Eq. 19).

The grid analysis (:mod:`lyapunav.analysis.analyze`), the random-start certificate and the
counterexample search (:mod:`lyapunav.analysis.search`) all evaluate their starts here, within
the same limits (:func:`check_workload`).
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
from lyapunav.errors import AnalysisError
from lyapunav.policies import CompiledPolicy, describe, has_critic
from lyapunav.rollout import (
    Profile,
    check_finite_actions,
    closed_loop,
    distance_batch,
    policy_action,
)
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
    jax.jit, static_argnames=("scenario", "actor_apply", "critic_apply", "horizon", "profile")
)
def _evaluate(
    actor_params,
    critic_params,
    starts,
    valid=None,
    peak_value=None,
    *,
    scenario,
    actor_apply,
    critic_apply,
    horizon,
    profile=False,
):
    """One chunk of starts: the rollout summary and the values at s_0 and s_n.

    ``profile``: also the horizon profile (:mod:`lyapunav.analysis.horizon`) over the counted
    starts:
    those marked ``valid`` (not padding), feasible, and with value(s_0) < ``peak_value`` (L > 0,
    or undefined; ``peak_value`` is MaxReward as the smallest float32 at or above it).
    """
    value = functools.partial(
        state_value, scenario, actor_apply, critic_apply, actor_params, critic_params
    )
    value_start = value(starts)
    infeasible = dynamics.collided(scenario, starts) | dynamics.outside(scenario, starts)
    request = None
    if profile:
        critic = None
        if critic_apply is not None:

            def critic(state, action):
                return critic_apply(critic_params, dynamics.observe(scenario, state), action)

        tracked = valid & ~infeasible & ~(value_start >= peak_value)
        request = Profile(value_start, tracked, critic)
    summary = closed_loop(scenario, actor_apply, actor_params, starts, horizon, profile=request)
    out = {
        "value_start": value_start,
        "value_end": summary.value_end if profile else value(summary.final_state),
        "final_state": summary.final_state,
        "end_step": summary.end_step,
        "termination": summary.termination,
        "reached_goal": summary.reached_goal,
        "goal_step": summary.goal_step,
        "infeasible": infeasible,
        "nonfinite_step": summary.nonfinite_step,
    }
    if profile:
        out["last_break"] = summary.last_break
        out["holding"] = summary.holding
    return out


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
) -> dict[str, np.ndarray]:
    """Run :func:`_evaluate` over the starts chunk by chunk (the last chunk padded), so that the
    memory is bounded by the chunk, not the grid; one compiled program serves every chunk. On a
    large map the chunk is smaller (:func:`~lyapunav.rollout.distance_batch`).

    ``profile``: also the horizon profile over the counted starts (L > 0 for ``max_reward``):
    ``last_break`` per start and ``holding`` (horizon,), summed over the chunks.
    """
    total = starts.shape[0]
    size = min(distance_batch(scenario, chunk), total)
    pieces: dict[str, list[np.ndarray]] = {}
    kwargs = {
        "scenario": scenario,
        "actor_apply": runner.actor_apply,
        "critic_apply": runner.critic_apply if critic else None,
        "horizon": horizon,
    }
    extra: tuple = ()
    if profile:
        kwargs["profile"] = True
        peak = jnp.asarray(peak_value(scenario.max_reward if max_reward is None else max_reward))
    holding = np.zeros(horizon, np.int64)
    critic_params = runner.critic_params if critic else ()
    show = total > size if progress is None else progress
    with _progress(total, show) as bar:
        task = bar.add_task("analysis", total=total)
        for begin in range(0, total, size):
            piece = starts[begin : begin + size]
            filled = piece.shape[0]
            if filled < size:
                piece = np.concatenate([piece, np.repeat(piece[:1], size - filled, axis=0)])
            if profile:
                extra = (jnp.arange(size) < filled, peak)
            out = _evaluate(
                runner.actor_params, critic_params, jnp.asarray(piece), *extra, **kwargs
            )
            if profile:
                holding += np.asarray(out.pop("holding"), np.int64)
            for name, array in out.items():
                pieces.setdefault(name, []).append(np.asarray(array)[:filled])
            bar.advance(task, filled)
    result = {name: np.concatenate(parts) for name, parts in pieces.items()}
    check_finite_actions(starts, result.pop("nonfinite_step"))
    if profile:
        result["holding"] = holding
    return result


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
    "evaluate_starts",
    "peak_value",
    "state_value",
]

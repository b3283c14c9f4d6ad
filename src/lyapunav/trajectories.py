"""Closed-loop trajectories of a policy from a few starts, every state kept (Figures 8, 9, 14).

:func:`simulate` runs the closed loop of :mod:`lyapunav.rollout` (Eq. 18) with every state
recorded and returns :class:`Trajectories`: the states s_0..s_n, frozen where a rollout terminated,
and each start's outcome from the one enumeration, :data:`~lyapunav.rollout.OUTCOMES`, by the
analysis' rule (how the rollout ended; SPEC.md), with ``reached_goal`` apart. Whether a start is
already in collision or outside the area is decided exactly from the values given
(:func:`~lyapunav.rollout.start_terminations`), as the analysis decides it for its grid. The
checks of what a user gives a closed loop (starts, a number of steps, a horizon) are here too,
once, for :func:`simulate` and for the analyses that take the same arguments.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from lyapunav import dynamics
from lyapunav.errors import AnalysisError, option
from lyapunav.policies import check_actions, check_finite_actions, compiled, resolve_scenario
from lyapunav.rollout import OUTCOMES, closed_loop, outcome_codes, start_terminations
from lyapunav.scenario import Scenario
from lyapunav.scenario_spec import FLOAT32_MAX

#: The longest closed loop, in steps: 500 times the paper's n = 200 and 100 times an episode of
#: Table 4; the vehicle crosses the paper's area 700 times on the way.
MAX_HORIZON = 100_000
#: The most states one :func:`simulate` records (starts x (steps + 1), 12 bytes each).
MAX_RECORDED_STATES = 50_000_000


@functools.partial(jax.jit, static_argnames=("scenario", "actor_apply", "steps", "freeze"))
def _trajectories(actor_params, starts, start_termination, *, scenario, actor_apply, steps, freeze):
    return closed_loop(
        scenario,
        actor_apply,
        actor_params,
        starts,
        steps,
        record=True,
        start_termination=start_termination,
        freeze=freeze,
    )


_reward = jax.jit(dynamics.reward, static_argnums=0)


@dataclass(frozen=True, eq=False)
class Trajectories:
    """Closed-loop trajectories from N starts (:func:`simulate`).

    ``states`` (N, steps+1, 3): s_0..s_n, frozen from ``end_step`` on when the rollout
    terminated (unless run without freezing); ``outcome`` (N,) str, one of
    :data:`~lyapunav.rollout.OUTCOMES` (collision or exit if the rollout ended so, else goal if
    it passed within the goal radius, else none); ``end_step`` (N,) int; ``reached_goal`` (N,)
    bool: passed within the goal radius while running; ``goal_step`` (N,) int: the first step
    within the goal radius, -1 if never.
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


def checked_starts(starts: ArrayLike) -> np.ndarray:
    """Starts as an (N, 3) float32 array of finite (x, y, theta); (3,) is one start."""
    array = np.asarray(starts, dtype=np.float64)
    if array.ndim == 1:
        array = array[None]
    if array.ndim != 2 or array.shape[1] != 3 or array.shape[0] == 0:
        raise AnalysisError(f"starts must have shape (N, 3) as (x, y, theta), got {array.shape}")
    if not (np.abs(array) <= FLOAT32_MAX).all():
        raise AnalysisError("starts must be finite numbers (in float32)")
    return array.astype(np.float32)


def checked_steps(steps: float, name: str = "steps", unit: str = "steps") -> int:
    """A positive whole number of ``unit`` (an int, or a float with a whole value)."""
    whole = isinstance(steps, int | np.integer) or (
        isinstance(steps, float | np.floating) and float(steps).is_integer()
    )
    if isinstance(steps, bool) or not whole or steps <= 0:
        raise AnalysisError(f"{name} must be a positive whole number of {unit}, got {steps!r}")
    return int(steps)


def checked_horizon(steps: float, name: str = "horizon") -> int:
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
    policy: Any,
    starts: ArrayLike,
    steps: int,
    scenario: Scenario | str | None = None,
    *,
    freeze: bool = True,
) -> Trajectories:
    """Closed-loop trajectories of a policy from (N, 3) starts over ``steps`` steps (Eq. 18).

    ``policy``: an agent, a :class:`~lyapunav.policies.CompiledPolicy` or any object with
    ``act``; ``scenario``: a Scenario, ``"paper"``, a file, or None for the policy's own (an
    agent's training scenario) or the paper's. Figures 9 and 14 draw such trajectories. A start
    exactly at the collision distance runs (module docstring). ``freeze``: a terminated rollout
    stays where it ended (the ``strict`` conventions); False: it runs on to step n (``paper``,
    Figure 4 literally), its outcome still from its first collision or exit.
    """
    steps = checked_horizon(steps, option("steps"))
    starts, given = checked_starts(starts), starts
    states = starts.shape[0] * (steps + 1)
    if states > MAX_RECORDED_STATES:
        raise AnalysisError(
            f"{starts.shape[0]:,} starts x {steps + 1:,} states are {states:.3g} states to "
            f"record, more than {MAX_RECORDED_STATES:.3g}; choose fewer starts or steps"
        )
    scenario = resolve_scenario(policy, scenario)
    runner = compiled(policy)
    check_actions(runner, scenario)
    positions = np.atleast_2d(np.asarray(given, np.float64))
    summary = _trajectories(
        runner.actor_params,
        jnp.asarray(starts),
        jnp.asarray(start_terminations(scenario, positions)),
        scenario=scenario,
        actor_apply=runner.actor_apply,
        steps=steps,
        freeze=bool(freeze),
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
    "MAX_HORIZON",
    "MAX_RECORDED_STATES",
    "Trajectories",
    "checked_horizon",
    "checked_starts",
    "checked_steps",
    "simulate",
    "trajectory_starts",
]

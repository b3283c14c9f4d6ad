"""The navigation task as a pure functional environment, for ``jax.jit``, ``vmap`` and ``scan``.

:class:`NavigationFunctional` offers two interfaces over the same physics
(:mod:`lyapunav.dynamics`, which writes every equation; nothing here writes one):

- Gymnasium's ``FuncEnv`` (:mod:`gymnasium.experimental.functional`): ``initial``,
  ``transition``, ``observation``, ``reward``, ``terminal``, ``state_info`` and
  ``transition_info``, with the installed Gymnasium's signatures, so that
  :class:`gymnasium.envs.functional_jax_env.FunctionalJaxEnv` and ``FunctionalJaxVectorEnv`` run
  it, and so does any trainer written against that interface (no render functions: the
  Gymnasium env, :class:`~lyapunav.env.navigation.NavigationEnv`, renders). Its state is the vehicle
  (x, y, theta) (Eq. 14), one array (Gymnasium's vector wrapper indexes it with ``.at``); its
  action is the action space's, clipped to it as the Gymnasium env clips it (and scaled by pi
  with ``normalized_actions``). The step count belongs to the time limit, not to the state.
- ``reset``/``reset_to``/``step`` on an :class:`EnvState` (vehicle and step count), which also
  reports truncation and the terms of the reward: what our trainers use. ``step`` takes U3 in
  radians whatever ``normalized_actions`` says (dynamics wraps it into (-pi, pi], Eq. 8).

Every function takes any leading batch shape where a state or an action is (..., 3) or
(..., 1); ``initial`` takes one key (``jax.vmap`` it over keys).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.experimental.functional import FuncEnv
from jax.typing import ArrayLike

from lyapunav import dynamics
from lyapunav.scenario import Scenario

#: Small margin on the observation bounds for float32 rounding.
_BOUND_MARGIN = 1e-3
#: The Gymnasium env seeds each random start's key with an integer in [0, SEED_HIGH) drawn from
#: its generator.
SEED_HIGH = 2**31 - 1


class EnvState(NamedTuple):
    """State of the functional environment: the vehicle (x, y, theta) and the episode's steps."""

    vehicle: jax.Array  # (..., 3)
    steps: jax.Array  # (...,) int32


class StepInfo(NamedTuple):
    """What one transition reports besides the reward (all at the state reached)."""

    target_distance: jax.Array  # Eq. 12
    obstacle_distance: jax.Array  # Eq. 11
    reward_target: jax.Array  # lambda_1 / dist_target^2
    reward_obstacle: jax.Array  # lambda_2 dist_obs^2
    collision: jax.Array  # bool
    exit: jax.Array  # bool, left the area without collision
    goal: jax.Array  # bool, within the goal radius of the target


class StepResult(NamedTuple):
    state: EnvState
    observation: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    info: StepInfo


def action_mapping(normalized_actions: bool = False) -> tuple[float, float]:
    """(bound, scale): an action of the action space is clipped to [-bound, bound], then times
    scale is U3 in radians; normalized, [-1, 1] stands for [-pi, pi]."""
    return (1.0, math.pi) if normalized_actions else (math.pi, 1.0)


def action_space(normalized_actions: bool = False) -> spaces.Box:
    """The action space: U3 in radians, ``Box(-pi, pi)``, or normalized, ``Box(-1, 1)`` standing
    for [-pi, pi] (the range that SB3 and most trainers expect of a continuous action)."""
    bound, _ = action_mapping(normalized_actions)
    return spaces.Box(-bound, bound, (1,), np.float32)


def steering(action: ArrayLike, normalized_actions: bool = False) -> np.ndarray:
    """U3 in radians, float32, from actions of the action space (on the host, (...)-shaped):
    clipped to the space, then scaled by pi if normalized. Float64 in between, as the
    Gymnasium env computes it, so that the vector env's steering is the same to the bit."""
    bound, scale = action_mapping(normalized_actions)
    return (np.clip(np.asarray(action, np.float64), -bound, bound) * scale).astype(np.float32)


def sample_start(scenario: Scenario, key: jax.Array) -> jax.Array:
    """One training start (x0, y0, theta0) from the scenario's start distribution (Sec. 3).

    Starts within the collision distance of an obstacle are drawn again (SPEC.md, Decision): for
    ``integer`` starts this is a uniform draw over the free integer cells, which is the same
    distribution, their classes decided exactly (:meth:`Scenario.free_start_cells`); for
    ``uniform`` starts (an extension: the paper's are integers) it is rejection sampling in
    float32 on the device, which equals the exact decision except within 1.7e-8 m of a collision
    circle (measured on the paper's map: none of 5 million draws fell there). jit- and
    vmap-compatible.
    """
    start = scenario.start
    key_xy, key_theta = jax.random.split(key)
    theta = jax.random.uniform(key_theta, (), minval=start.theta[0], maxval=start.theta[1])
    if start.kind == "integer":
        cells = jnp.asarray(scenario.free_start_cells(), dtype=jnp.float32)
        xy = cells[jax.random.randint(key_xy, (), 0, cells.shape[0])]
    else:
        low = jnp.asarray([start.x[0], start.y[0]], dtype=jnp.float32)
        high = jnp.asarray([start.x[1], start.y[1]], dtype=jnp.float32)

        def draw(carry: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
            key, _ = carry
            key, sub = jax.random.split(key)
            return key, jax.random.uniform(sub, (2,), minval=low, maxval=high)

        def occupied(carry: tuple[jax.Array, jax.Array]) -> jax.Array:
            xy = carry[1]
            return dynamics.collided(scenario, xy) | dynamics.outside(scenario, xy)

        _, xy = jax.lax.while_loop(occupied, draw, draw((key_xy, low)))
    return jnp.concatenate([xy, theta[None]]).astype(jnp.float32)


def start_from_seed(scenario: Scenario, seed: ArrayLike) -> jax.Array:
    """The start that the Gymnasium env draws from an integer seed of its generator, (3,)."""
    return sample_start(scenario, jax.random.key(seed))


def located(scenario: Scenario, vehicle: ArrayLike) -> jax.Array:
    """(observation, dist_target, dist_obs) at vehicles (..., 3), (..., 6): what a reset of the
    Gymnasium env reports (Eqs. 11-12)."""
    vehicle = jnp.asarray(vehicle, jnp.float32)
    xy = vehicle[..., :2]
    distances = [dynamics.target_distance(scenario, xy), dynamics.obstacle_distance(scenario, xy)]
    return jnp.concatenate([dynamics.observe(scenario, vehicle), jnp.stack(distances, -1)], -1)


def observation_bounds(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of every reachable observation (x, y, theta, RelPos).

    A state can lie one step (V dt) beyond the area, where its episode ends; theta is a blend of
    atan2 in (-pi, pi] and the target heading (Eq. 8), or a start heading.
    """
    reach = scenario.speed * scenario.dt + _BOUND_MARGIN
    x_min, x_max, y_min, y_max = scenario.area
    theta_target = scenario.target[2]
    start_theta = scenario.start.theta
    theta_low = min(-math.pi, theta_target, start_theta[0]) - _BOUND_MARGIN
    theta_high = max(math.pi, theta_target, start_theta[1]) + _BOUND_MARGIN
    corners = np.array(
        [[x, y] for x in (x_min - reach, x_max + reach) for y in (y_min - reach, y_max + reach)]
    )
    rel_pos_high = float(np.linalg.norm(corners - np.asarray(scenario.target[:2]), axis=1).max())
    low = np.array([x_min - reach, y_min - reach, theta_low, 0.0], dtype=np.float32)
    high = np.array([x_max + reach, y_max + reach, theta_high, rel_pos_high], np.float32)
    return low, high


class NavigationFunctional(FuncEnv):
    """Pure functions of explicit state and PRNG keys, for ``jit``, ``vmap`` and ``scan``: a
    Gymnasium ``FuncEnv`` and our ``reset``/``step`` (module docstring).

    The methods close over the scenario's constants; they hold no mutable state (Gymnasium's
    ``FuncEnv.transform``, which its vector wrapper calls, replaces the FuncEnv methods of the
    instance by vmapped ones: give that wrapper an instance of its own). ``step`` reports
    ``truncated`` once ``max_episode_steps`` steps are done (1,000 in training, Table 4).
    """

    def __init__(
        self,
        scenario: Scenario | str | Path | None = None,
        max_episode_steps: int = 1000,
        normalized_actions: bool = False,
    ):
        super().__init__()
        self.scenario = Scenario.resolve(scenario)
        self.max_episode_steps = int(max_episode_steps)
        self.normalized_actions = bool(normalized_actions)
        self.action_space = action_space(self.normalized_actions)
        low, high = observation_bounds(self.scenario)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)

    # -- our interface: EnvState, truncation and the reward's terms --------------------------

    def reset(self, key: jax.Array) -> tuple[EnvState, jax.Array]:
        """A new episode from the scenario's start distribution."""
        return self.reset_to(sample_start(self.scenario, key))

    def reset_to(self, vehicle: ArrayLike) -> tuple[EnvState, jax.Array]:
        """A new episode from a given (x, y, theta), (..., 3)."""
        vehicle = jnp.asarray(vehicle, dtype=jnp.float32)
        steps = jnp.zeros(vehicle.shape[:-1], dtype=jnp.int32)
        return EnvState(vehicle, steps), dynamics.observe(self.scenario, vehicle)

    def step(self, state: EnvState, action: ArrayLike) -> StepResult:
        """One agent step: Eqs. 4-10, the reward of Eq. 13 and the termination of Sec. 2.2.
        ``action``: U3 in radians, (...,)."""
        scenario = self.scenario
        vehicle = dynamics.step(scenario, state.vehicle, action)
        xy = vehicle[..., :2]
        reward_target, reward_obstacle = dynamics.reward_terms(scenario, xy)
        collision = dynamics.collided(scenario, xy)
        exit_ = dynamics.outside(scenario, xy) & ~collision
        steps = state.steps + 1
        info = StepInfo(
            target_distance=dynamics.target_distance(scenario, xy),
            obstacle_distance=dynamics.obstacle_distance(scenario, xy),
            reward_target=reward_target,
            reward_obstacle=reward_obstacle,
            collision=collision,
            exit=exit_,
            goal=dynamics.reached_goal(scenario, xy),
        )
        terminated = collision | exit_
        truncated = ~terminated & (steps >= self.max_episode_steps)
        return StepResult(
            EnvState(vehicle, steps),
            dynamics.observe(scenario, vehicle),
            reward_target + reward_obstacle,
            terminated,
            truncated,
            info,
        )

    # -- Gymnasium's FuncEnv: the state is the vehicle (x, y, theta) ------------------------

    def initial(self, rng: Any, params: Any = None) -> jax.Array:
        """A start (x0, y0, theta0) from the scenario's start distribution (Sec. 3), (3,)."""
        return sample_start(self.scenario, rng)

    def transition(
        self, state: ArrayLike, action: ArrayLike, rng: Any = None, params: Any = None
    ) -> jax.Array:
        """The vehicle after one step (Eqs. 4-10) with the action space's action (..., 1),
        clipped to the space (and scaled to radians if normalized)."""
        state = jnp.asarray(state, jnp.float32)
        bound, scale = action_mapping(self.normalized_actions)
        action = jnp.reshape(jnp.asarray(action, jnp.float32), state.shape[:-1])
        return dynamics.step(self.scenario, state, jnp.clip(action, -bound, bound) * scale)

    def observation(self, state: ArrayLike, rng: Any = None, params: Any = None) -> jax.Array:
        """(x, y, theta, RelPos) (SPEC.md, Observation)."""
        return dynamics.observe(self.scenario, state)

    def reward(
        self,
        state: ArrayLike,
        action: ArrayLike,
        next_state: ArrayLike,
        rng: Any = None,
        params: Any = None,
    ) -> jax.Array:
        """Eq. 13 at the state reached."""
        return dynamics.reward(self.scenario, jnp.asarray(next_state)[..., :2])

    def terminal(self, state: ArrayLike, rng: Any = None, params: Any = None) -> jax.Array:
        """In collision or outside the area (Sec. 2.2)."""
        xy = jnp.asarray(state)[..., :2]
        return dynamics.collided(self.scenario, xy) | dynamics.outside(self.scenario, xy)

    def state_info(self, state: ArrayLike, params: Any = None) -> dict[str, jax.Array]:
        """The distances of Eqs. 11-12 at a state (what the Gymnasium env's reset reports)."""
        xy = jnp.asarray(state)[..., :2]
        return {
            "target_distance": dynamics.target_distance(self.scenario, xy),
            "obstacle_distance": dynamics.obstacle_distance(self.scenario, xy),
        }

    def transition_info(
        self, state: ArrayLike, action: ArrayLike, next_state: ArrayLike, params: Any = None
    ) -> dict[str, jax.Array]:
        """What the Gymnasium env's step reports, as arrays: the distances and the reward's
        terms at the state reached, and ``collision``, ``exit`` and ``goal``."""
        xy = jnp.asarray(next_state)[..., :2]
        reward_target, reward_obstacle = dynamics.reward_terms(self.scenario, xy)
        collision = dynamics.collided(self.scenario, xy)
        return {
            **self.state_info(next_state),
            "reward_target": reward_target,
            "reward_obstacle": reward_obstacle,
            "collision": collision,
            "exit": dynamics.outside(self.scenario, xy) & ~collision,
            "goal": dynamics.reached_goal(self.scenario, xy),
        }


__all__ = [
    "SEED_HIGH",
    "EnvState",
    "NavigationFunctional",
    "StepInfo",
    "StepResult",
    "action_mapping",
    "action_space",
    "located",
    "observation_bounds",
    "sample_start",
    "start_from_seed",
    "steering",
]

"""The navigation task as a Gymnasium environment and as a pure functional environment.

Both call :mod:`lyapunav.dynamics` for every equation; neither writes one itself.
"""

from __future__ import annotations

import math
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from jax.typing import ArrayLike

from lyapunav import dynamics
from lyapunav.plots.maps import MapRenderer
from lyapunav.scenario import Scenario

#: Small margin on the observation bounds for float32 rounding.
_BOUND_MARGIN = 1e-3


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


class NavigationFunctional:
    """Pure ``reset``/``step`` on explicit state and PRNG keys, for ``jit``, ``vmap`` and ``scan``.

    The methods close over the scenario's constants; they hold no mutable state. ``step`` reports
    ``truncated`` once ``max_episode_steps`` steps are done (1,000 in training, Table 4).
    """

    def __init__(
        self, scenario: Scenario | str | Path | None = None, max_episode_steps: int = 1000
    ):
        self.scenario = Scenario.resolve(scenario)
        self.max_episode_steps = int(max_episode_steps)

    def reset(self, key: jax.Array) -> tuple[EnvState, jax.Array]:
        """A new episode from the scenario's start distribution."""
        return self.reset_to(sample_start(self.scenario, key))

    def reset_to(self, vehicle: ArrayLike) -> tuple[EnvState, jax.Array]:
        """A new episode from a given (x, y, theta), (..., 3)."""
        vehicle = jnp.asarray(vehicle, dtype=jnp.float32)
        steps = jnp.zeros(vehicle.shape[:-1], dtype=jnp.int32)
        return EnvState(vehicle, steps), dynamics.observe(self.scenario, vehicle)

    def step(self, state: EnvState, action: ArrayLike) -> StepResult:
        """One agent step: Eqs. 4-10, the reward of Eq. 13 and the termination of Sec. 2.2."""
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


def _transition_vector(
    functional: NavigationFunctional, vehicle_and_action: ArrayLike
) -> jax.Array:
    """One step of the functional env, (x, y, theta, U3) in and one float32 vector out.

    One argument and one result keep the per-step dispatch cost of the Gymnasium env low.
    """
    vehicle, action = vehicle_and_action[:3], vehicle_and_action[3]
    result = functional.step(EnvState(vehicle, jnp.zeros((), jnp.int32)), action)
    info = result.info
    return jnp.concatenate(
        [
            result.state.vehicle,
            result.observation,
            jnp.stack(
                [
                    result.reward,
                    info.reward_target,
                    info.reward_obstacle,
                    info.target_distance,
                    info.obstacle_distance,
                    info.collision,
                    info.exit,
                    info.goal,
                ]
            ).astype(jnp.float32),
        ]
    )


class NavigationEnv(gym.Env):
    """Mecanum-wheeled vehicle navigating to a target past obstacles (Cabezas-Olivenza et al. 2023).

    ## Description
    A vehicle moves at constant speed V over a 2-D map and chooses, at each step, the direction
    in which it moves. It should reach the target, or leave the area through the exit, without
    coming closer than the collision distance to any obstacle point. The map (area, obstacle
    points, target, constants) is a :class:`~lyapunav.scenario.Scenario`; the default is the
    paper's Figure 6.

    ## Action space
    ``Box(-pi, pi, (1,), float32)``: the steering direction U3 = theta_v in radians (clipped).

    ## Observation space
    ``Box((4,), float32)``:

    | index | observation | unit |
    |-------|-------------|------|
    | 0 | x | m |
    | 1 | y | m |
    | 2 | theta, the vehicle angle (Eq. 8) | rad |
    | 3 | RelPos, distance to the target (Eq. 6) | m |

    ## Transition
    x' = x + V cos(U3) dt, y' = y + V sin(U3) dt (Eqs. 4-5); theta' = fd atan2(Vy, Vx) +
    (1 - fd) theta_target with fd = 1 / (1 + exp(-alpha_3 RelPos)) (Eqs. 6-10).

    ## Reward
    lambda_1 (1 / dist_target)^2 + lambda_2 dist_obs^2 at the state reached (Eqs. 11-13).

    ## Starting state
    From the scenario's start distribution: in the paper, x0, y0 random integers in 0..10 and
    theta0 uniform in [0, 2 pi), redrawn when in collision. ``reset(options={"state": (x, y,
    theta)})`` starts from the given state instead.

    ## Episode end
    Terminated on collision (distance to the nearest obstacle point < collision distance) or on
    leaving the area; truncated after 1,000 steps when made with ``gymnasium.make``.

    ## Info
    ``outcome`` (``"collision"``, ``"exit"`` or None), ``target_distance``, ``obstacle_distance``,
    ``reward_target``, ``reward_obstacle`` and ``goal`` (within the goal radius of the target).

    ## Arguments
    ``gymnasium.make("lyapunav/Navigation-v0", scenario=..., render_mode="rgb_array")``;
    ``scenario`` is a Scenario or a path to a scenario TOML file.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self, scenario: Scenario | str | Path | None = None, render_mode: str | None = None
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}")
        self.scenario = Scenario.resolve(scenario)
        self.render_mode = render_mode
        self.functional = NavigationFunctional(self.scenario)
        self._transition = jax.jit(partial(_transition_vector, self.functional))
        self.action_space = spaces.Box(-math.pi, math.pi, (1,), np.float32)
        low, high = observation_bounds(self.scenario)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._vehicle = np.zeros(3, np.float32)
        self._path: list[np.ndarray] = []
        self._renderer = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options and options.get("state") is not None:
            vehicle = self._checked_state(options["state"])
        else:
            key = jax.random.key(int(self.np_random.integers(0, 2**31 - 1)))
            vehicle = np.asarray(sample_start(self.scenario, key), np.float32)
        self._vehicle = vehicle
        self._path = [vehicle.copy()]
        xy = vehicle[:2]
        obs = np.asarray(dynamics.observe(self.scenario, vehicle), np.float32)
        info = {
            "target_distance": float(dynamics.target_distance(self.scenario, xy)),
            "obstacle_distance": float(dynamics.obstacle_distance(self.scenario, xy)),
        }
        return obs, info

    def step(self, action: ArrayLike) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        steering = min(max(float(np.asarray(action).reshape(-1)[0]), -math.pi), math.pi)
        packed = np.array((*self._vehicle.tolist(), steering), dtype=np.float32)
        out = np.asarray(self._transition(packed))
        values = out.tolist()
        self._vehicle = out[0:3]
        self._path.append(self._vehicle)
        collision, exit_ = values[12] > 0.5, values[13] > 0.5
        info = {
            "outcome": "collision" if collision else ("exit" if exit_ else None),
            "target_distance": values[10],
            "obstacle_distance": values[11],
            "reward_target": values[8],
            "reward_obstacle": values[9],
            "goal": values[14] > 0.5,
        }
        return out[3:7], values[7], collision or exit_, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None

        if self._renderer is None:
            self._renderer = MapRenderer(self.scenario)
        return self._renderer.frame(np.asarray(self._path), self._vehicle)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _checked_state(self, state: ArrayLike) -> np.ndarray:
        vehicle = np.asarray(state, dtype=np.float32).reshape(-1)
        if vehicle.shape != (3,) or not np.isfinite(vehicle).all():
            raise ValueError("options['state'] must be three finite numbers (x, y, theta)")
        low, high = self.observation_space.low, self.observation_space.high
        if np.any(vehicle < low[:3]) or np.any(vehicle > high[:3]):
            raise ValueError(
                f"options['state'] {vehicle.tolist()} is outside the observation bounds "
                f"{low[:3].tolist()} .. {high[:3].tolist()}"
            )
        return vehicle

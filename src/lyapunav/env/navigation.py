"""The navigation task as a Gymnasium environment (``lyapunav/Navigation-v0``).

It calls the functional environment (:mod:`lyapunav.env.functional`), and so
:mod:`lyapunav.dynamics`, for every equation; it writes none itself. The functional form's names
are importable from here too, where other code found them first.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from jax.typing import ArrayLike

from lyapunav.env.functional import (
    SEED_HIGH,
    EnvState,
    NavigationFunctional,
    StepInfo,
    StepResult,
    action_mapping,
    action_space,
    located,
    observation_bounds,
    sample_start,
    start_from_seed,
)
from lyapunav.plots.maps import MapRenderer
from lyapunav.scenario import Scenario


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


@functools.cache
def _programs(scenario: Scenario) -> tuple[Callable, Callable, Callable]:
    """The env's compiled programs, (transition, start from a seed, located), one set per
    scenario: the envs of a ``SyncVectorEnv`` or of SB3's ``DummyVecEnv`` compile them once."""
    functional = NavigationFunctional(scenario)
    return (
        jax.jit(partial(_transition_vector, functional)),
        jax.jit(partial(start_from_seed, scenario)),
        jax.jit(partial(located, scenario)),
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
    With ``normalized_actions=True``, ``Box(-1, 1, (1,), float32)``, clipped, then times pi: the
    range that Stable-Baselines3's ``check_env`` asks for and that its squashed actors produce.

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
    ``gymnasium.make("lyapunav/Navigation-v0", scenario=..., render_mode="rgb_array",
    normalized_actions=False)``; ``scenario`` is a Scenario or a path to a scenario TOML file.
    ``gymnasium.make_vec("lyapunav/Navigation-v0", num_envs=N)`` gives N of them stepped in one
    compiled call (:class:`lyapunav.env.vector.NavigationVectorEnv`).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        scenario: Scenario | str | Path | None = None,
        render_mode: str | None = None,
        normalized_actions: bool = False,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}")
        self.scenario = Scenario.resolve(scenario)
        self.render_mode = render_mode
        self.normalized_actions = bool(normalized_actions)
        self.functional = NavigationFunctional(
            self.scenario, normalized_actions=self.normalized_actions
        )
        self._transition, self._start, self._located = _programs(self.scenario)
        self.action_space = action_space(self.normalized_actions)
        self._steering = action_mapping(self.normalized_actions)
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
            seed = int(self.np_random.integers(0, SEED_HIGH))
            vehicle = np.asarray(self._start(seed), np.float32)
        self._vehicle = vehicle
        self._path = [vehicle.copy()]
        out = np.asarray(self._located(vehicle))
        info = {"target_distance": float(out[4]), "obstacle_distance": float(out[5])}
        return out[:4].copy(), info

    def step(self, action: ArrayLike) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        bound, scale = self._steering  # as functional.steering computes it, in float64
        steering = min(max(float(np.asarray(action).reshape(-1)[0]), -bound), bound) * scale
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


__all__ = [
    "EnvState",
    "NavigationEnv",
    "NavigationFunctional",
    "StepInfo",
    "StepResult",
    "observation_bounds",
    "sample_start",
]

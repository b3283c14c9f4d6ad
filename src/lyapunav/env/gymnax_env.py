"""The navigation task as a gymnax environment, so that JAX trainers written against gymnax's
``Environment`` (PureJaxRL's scripts, rejax) run on it unchanged (optional: needs the ``gymnax``
extra; nothing in the package imports this module)::

    env = NavigationGymnax()
    params = env.default_params
    obs, state = env.reset(key, params)
    obs, state, reward, done, info = env.step(key, state, action, params)

``step`` resets an ended episode in the step that ends it (gymnax's auto-reset): the observation
and the state returned are then the new episode's first, and ``info["final_observation"]`` is the
observation that the step reached, for bootstrapping. ``info`` also says ``terminated`` (a
collision or an exit, Sec. 2.2) and ``truncated`` (``params.max_steps_in_episode`` steps done,
1,000 in training, Table 4; terminated or not, as Gymnasium's ``TimeLimit`` has it) and carries
the terms of :class:`~lyapunav.env.functional.StepInfo` (distances, reward terms, ``collision``,
``exit``, ``goal``).

Every equation is the functional environment's (:class:`~lyapunav.env.functional.
NavigationFunctional`, and so :mod:`lyapunav.dynamics`): this module translates between the two
interfaces and writes none. The action is the action space's, (1,), clipped to it (and scaled by
pi with ``normalized_actions``), as the Gymnasium env takes it; the state is the vehicle (x, y,
theta) and the episode's steps (gymnax's ``time``). The parameters hold the step limit only: the
scenario's constants are fixed when the environment is made (the functions close over them), so
they are not batched with ``vmap``.

gymnax changed its step in 1.0: 0.0.9's returns (obs, state, reward, done, info), ``done``
including the time limit; 1.0's returns (obs, state, reward, terminated, truncated, info) and
asks ``step_env`` for the termination only. The adapter follows the installed gymnax
(:data:`LEGACY_STEP`); the ``gymnax`` extra installs 0.0.9, whose interface rejax 0.1.3 and
PureJaxRL's scripts are written against.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from gymnax.environments import environment, spaces
from jax.typing import ArrayLike

from lyapunav.env.functional import (
    EnvState,
    NavigationFunctional,
    action_mapping,
    observation_bounds,
)
from lyapunav.scenario import Scenario

#: Whether the installed gymnax has the step of 0.0.x (five values, ``done`` with the time
#: limit) rather than 1.x's (six, termination and truncation apart).
LEGACY_STEP = not hasattr(environment.Environment, "is_truncated")
#: The Gymnasium id of the same task (``lyapunav.ENV_ID``), gymnax's ``name`` of it.
NAME = "lyapunav/Navigation-v0"


@struct.dataclass
class NavigationState(environment.EnvState):
    """The vehicle (x, y, theta) (Eq. 14), (3,), and the episode's steps so far."""

    vehicle: jax.Array
    time: jax.Array


@struct.dataclass
class NavigationParams(environment.EnvParams):
    """The step limit of an episode: truncated after this many steps (Table 4)."""

    max_steps_in_episode: int = 1000


class NavigationGymnax(environment.Environment[NavigationState, NavigationParams]):
    """The navigation environment (:class:`~lyapunav.env.navigation.NavigationEnv`) as a gymnax
    ``Environment`` (module docstring): ``reset``, ``step`` with auto-reset, ``reset_env``,
    ``step_env``, ``get_obs``, ``is_terminal``, the spaces.

    ``max_episode_steps`` is the default parameters' step limit; ``normalized_actions`` makes the
    action space ``Box(-1, 1)`` standing for [-pi, pi] instead of ``Box(-pi, pi)``.
    """

    def __init__(
        self,
        scenario: Scenario | str | Path | None = None,
        max_episode_steps: int = 1000,
        normalized_actions: bool = False,
    ):
        super().__init__()
        self.functional = NavigationFunctional(scenario, max_episode_steps, normalized_actions)
        self.scenario = self.functional.scenario
        self.normalized_actions = self.functional.normalized_actions
        self.observation_low, self.observation_high = observation_bounds(self.scenario)

    @property
    def default_params(self) -> NavigationParams:
        return NavigationParams(max_steps_in_episode=self.functional.max_episode_steps)

    def step_env(
        self,
        key: jax.Array,
        state: NavigationState,
        action: ArrayLike,
        params: NavigationParams,
    ) -> tuple[jax.Array, NavigationState, jax.Array, jax.Array, dict[str, Any]]:
        """One step, without the reset (gymnax's ``step`` adds it): Eqs. 4-10, the reward of
        Eq. 13 and the termination of Sec. 2.2, with ``done`` as the installed gymnax asks."""
        bound, scale = action_mapping(self.normalized_actions)
        steering = jnp.clip(jnp.reshape(jnp.asarray(action, jnp.float32), ()), -bound, bound)
        steps = jnp.asarray(state.time, jnp.int32)
        result = self.functional.step(EnvState(state.vehicle, steps), steering * scale)
        reached = NavigationState(vehicle=result.state.vehicle, time=result.state.steps)
        truncated = self.is_truncated(reached, params)
        info = {
            **result.info._asdict(),
            "terminated": result.terminated,
            "truncated": truncated,
            "final_observation": result.observation,
        }
        done = result.terminated | truncated if LEGACY_STEP else result.terminated
        return result.observation, reached, result.reward, done, info

    def reset_env(
        self, key: jax.Array, params: NavigationParams
    ) -> tuple[jax.Array, NavigationState]:
        """A new episode from the scenario's start distribution (Sec. 3)."""
        state, observation = self.functional.reset(key)
        return observation, NavigationState(vehicle=state.vehicle, time=state.steps)

    def reset_to(self, vehicle: ArrayLike) -> tuple[jax.Array, NavigationState]:
        """A new episode from a given (x, y, theta), as ``NavigationEnv.reset(options={"state":
        vehicle})`` starts one."""
        state, observation = self.functional.reset_to(vehicle)
        return observation, NavigationState(vehicle=state.vehicle, time=state.steps)

    def get_obs(
        self,
        state: NavigationState,
        params: NavigationParams | None = None,
        key: jax.Array | None = None,
    ) -> jax.Array:
        """(x, y, theta, RelPos) (SPEC.md, Observation)."""
        return self.functional.observation(state.vehicle)

    def is_terminated(self, state: NavigationState, params: NavigationParams) -> jax.Array:
        """In collision or outside the area (Sec. 2.2)."""
        return self.functional.terminal(state.vehicle)

    def is_truncated(self, state: NavigationState, params: NavigationParams) -> jax.Array:
        """The episode's step limit reached."""
        return jnp.asarray(state.time >= params.max_steps_in_episode)

    def is_terminal(self, state: NavigationState, params: NavigationParams) -> jax.Array:
        """The episode's end as the installed gymnax means it: with the time limit in 0.0.x
        (its ``step`` resets on it), without it in 1.x (``is_terminated``)."""
        terminated = self.is_terminated(state, params)
        return terminated | self.is_truncated(state, params) if LEGACY_STEP else terminated

    @property
    def name(self) -> str:
        return NAME

    @property
    def num_actions(self) -> int:
        """The action's dimension: the steering direction U3."""
        return 1

    def action_space(self, params: NavigationParams | None = None) -> spaces.Box:
        """``Box(-pi, pi, (1,))``, or ``Box(-1, 1, (1,))`` with ``normalized_actions``."""
        bound, _ = action_mapping(self.normalized_actions)
        return spaces.Box(-bound, bound, (1,), jnp.float32)

    def observation_space(self, params: NavigationParams | None = None) -> spaces.Box:
        """Bounds of every reachable observation (:func:`~lyapunav.env.functional.
        observation_bounds`)."""
        low, high = jnp.asarray(self.observation_low), jnp.asarray(self.observation_high)
        return spaces.Box(low, high, (4,), jnp.float32)

    def state_space(self, params: NavigationParams | None = None) -> spaces.Dict:
        """The vehicle within the observation bounds, and the steps of the episode."""
        params = self.default_params if params is None else params
        low, high = jnp.asarray(self.observation_low), jnp.asarray(self.observation_high)
        return spaces.Dict(
            {
                "vehicle": spaces.Box(low[:3], high[:3], (3,), jnp.float32),
                "time": spaces.Discrete(params.max_steps_in_episode + 1),
            }
        )


__all__ = ["LEGACY_STEP", "NavigationGymnax", "NavigationParams", "NavigationState"]

"""N navigation environments stepped in one compiled call: Gymnasium's ``VectorEnv``.

``gymnasium.make_vec("lyapunav/Navigation-v0", num_envs=N)`` (``vectorization_mode=
"vector_entry_point"``, the default for this id) makes a :class:`NavigationVectorEnv`. It gives
the same transitions as N :class:`~lyapunav.env.navigation.NavigationEnv` made with
``gymnasium.make`` and seeded ``seed, seed + 1, ...`` in a ``SyncVectorEnv`` (the same starts,
observations, rewards, terminations, truncations and infos), with one jitted program per step
instead of N: the functional environment (:mod:`lyapunav.env.functional`) over the batch, the
state kept on the device between steps.

Each environment keeps its own numpy generator, as a single env does (``reset(seed=s)`` seeds
environment i with s + i), and draws from it, on the host, the integer that seeds the JAX key of
its next random start (``sample_start``). That start is computed ahead and waits in the state,
so that a step only selects it; after a step in which environments restarted, those draw their
next seed and one more compiled call computes their next start. The host's work per step is the
batched numpy of the infos, and a draw per ended episode.

Autoreset follows Gymnasium 1.x (``metadata["autoreset_mode"]``): ``NEXT_STEP`` (the default,
as ``SyncVectorEnv``): the step after an episode's end resets that environment, ignoring its
action, with reward 0 and neither terminated nor truncated; ``SAME_STEP``: the environment
resets in the step that ends its episode, ``info["final_obs"]`` and ``info["final_info"]``
holding what that step reached (what Stable-Baselines3's ``VecEnv`` expects, see
:mod:`lyapunav.env.sb3_vec`); ``DISABLED``: the user resets ended environments with
``reset(options={"reset_mask": mask})``. Infos are batched as ``SyncVectorEnv`` batches them:
one array per key and a mask ``"_key"`` of the environments that report it.
"""

from __future__ import annotations

import functools
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space
from jax.typing import ArrayLike

from lyapunav.env.functional import (
    SEED_HIGH,
    EnvState,
    NavigationFunctional,
    located,
    start_from_seed,
    steering,
)
from lyapunav.scenario import Scenario

#: Columns of the (N, 21) float32 array that a step returns to the host: the observation and
#: the distances after any reset, the step's reward and flags, what the step reached.
_OBS, _DISTANCES, _REWARD, _TERMINATED, _TRUNCATED, _RESTARTED = (
    slice(0, 4),
    slice(4, 6),
    6,
    7,
    8,
    9,
)
_FINAL_OBS, _FINAL_DISTANCES, _REWARD_TARGET, _REWARD_OBSTACLE = (
    slice(10, 14),
    slice(14, 16),
    16,
    17,
)
_COLLISION, _EXIT, _GOAL = 18, 19, 20
#: The columns of the next random start in the state of the envs, (N, 8) (_vector_step).
_NEXT_START = slice(5, 8)


def _starts(scenario: Scenario, seeds: jax.Array) -> jax.Array:
    """The random start of each environment, (N,) seeds -> (N, 3), as ``NavigationEnv.reset``
    draws it from the same seed."""
    return jax.vmap(partial(start_from_seed, scenario))(seeds)


def _refreshed(scenario: Scenario, state: jax.Array, seeds: jax.Array, mask: jax.Array):
    """The state with the next random start of the environments of ``mask`` drawn anew from
    their seeds (the start waits in the state, so that a step need not draw one)."""
    return jnp.where(mask[:, None], state.at[:, _NEXT_START].set(_starts(scenario, seeds)), state)


@functools.cache
def _programs(scenario: Scenario, max_episode_steps: int, mode: AutoresetMode) -> tuple:
    """The compiled (step, refreshed, located) of a vector env, shared by the envs alike."""
    functional = NavigationFunctional(scenario, max_episode_steps)
    return (
        jax.jit(partial(_vector_step, functional, mode)),
        jax.jit(partial(_refreshed, scenario)),
        jax.jit(partial(located, scenario)),
    )


def _vector_step(
    functional: NavigationFunctional, mode: AutoresetMode, state: jax.Array, action: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """One step of every environment (module docstring): the next state and the (N, 21) float32
    columns for the host. One array in and two out keep the dispatch cost per step low.

    ``state`` (N, 8): the vehicle (x, y, theta), the steps of the episode, whether the episode
    ended at the previous step (``NEXT_STEP``: it restarts instead of moving) and the next
    random start. Truncation is the ``TimeLimit`` wrapper's rule (``gymnasium.make``): after
    ``max_episode_steps`` steps, terminated or not.
    """
    scenario = functional.scenario
    vehicle, steps = state[:, :3], state[:, 3].astype(jnp.int32)
    restart = (state[:, 4] > 0.5) & (mode == AutoresetMode.NEXT_STEP)
    result = functional.step(EnvState(vehicle, steps), action)
    moved = ~restart  # NEXT_STEP: the envs that restart now do not move
    terminated = moved & result.terminated
    truncated = moved & (result.state.steps >= functional.max_episode_steps)
    ended = terminated | truncated
    if mode == AutoresetMode.SAME_STEP:
        restart = ended
    info = result.info
    vehicle = jnp.where(restart[:, None], state[:, _NEXT_START], result.state.vehicle)
    now = jnp.concatenate(
        [result.observation, jnp.stack([info.target_distance, info.obstacle_distance], -1)], -1
    )
    now = jnp.where(restart[:, None], located(scenario, vehicle), now)
    steps = jnp.where(restart, 0, result.state.steps)
    next_restart = ended & (mode == AutoresetMode.NEXT_STEP)
    flags = [jnp.where(moved, result.reward, 0.0), terminated, truncated, restart]
    reached = [
        info.target_distance,
        info.obstacle_distance,
        info.reward_target,
        info.reward_obstacle,
        info.collision,
        info.exit,
        info.goal,
    ]
    packed = jnp.concatenate(
        [
            now,
            jnp.stack(flags, -1).astype(jnp.float32),
            result.observation,
            jnp.stack(reached, -1).astype(jnp.float32),
        ],
        -1,
    )
    flags = jnp.stack([steps, next_restart], -1).astype(jnp.float32)
    return jnp.concatenate([vehicle, flags, state[:, _NEXT_START]], -1), packed


class NavigationVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` navigation environments (:class:`~lyapunav.env.navigation.NavigationEnv`)
    stepped together in one compiled call (module docstring).

    ``gymnasium.make_vec("lyapunav/Navigation-v0", num_envs=N, scenario=...,
    normalized_actions=..., autoreset_mode=AutoresetMode.SAME_STEP)``; ``max_episode_steps``
    (1,000 from the registration) truncates. ``reset(seed=s, options={"state": states})`` starts
    every environment (or those of ``options["reset_mask"]``) from the given (x, y, theta), one
    row each or one row for all. No rendering: render one ``NavigationEnv`` instead.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        scenario: Scenario | str | Path | None = None,
        max_episode_steps: int = 1000,
        normalized_actions: bool = False,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
    ):
        if render_mode is not None:
            raise ValueError("the vector env does not render; render one NavigationEnv instead")
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be at least 1, not {num_envs}")
        self.num_envs = int(num_envs)
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        self.functional = NavigationFunctional(scenario, max_episode_steps, normalized_actions)
        self.scenario = self.functional.scenario
        self.normalized_actions = self.functional.normalized_actions
        self.single_observation_space = self.functional.observation_space
        self.single_action_space = self.functional.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._step, self._refreshed, self._located = _programs(
            self.scenario, self.functional.max_episode_steps, self.autoreset_mode
        )
        self._generators: list[np.random.Generator | None] = [None] * self.num_envs
        self._seeds = np.zeros(self.num_envs, np.int32)  # of each env's next random start
        # (x, y, theta, steps, restart, next start) per env, on the device (_vector_step)
        self._state = jnp.zeros((self.num_envs, 8), jnp.float32)
        self._ended = np.ones(self.num_envs, bool)  # nothing steps before the first reset
        self._all = np.ones(self.num_envs, bool)

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Every environment (or those of ``options["reset_mask"]``) from a random start, or
        from ``options["state"]``; ``seed``: an int (environment i gets seed + i) or a list."""
        if isinstance(seed, int | np.integer):
            super().reset(seed=int(seed))
        options = dict(options or {})
        mask = self._reset_mask(options.pop("reset_mask", None))
        seeds = self._seed_list(seed)
        for index in np.flatnonzero(mask):
            if seeds[index] is not None or self._generators[index] is None:
                self._generators[index], _ = seeding.np_random(seeds[index])
                self._seeds[index] = self._draw(index)
        upcoming = self._refreshed(self._state, self._seeds, mask)  # new generators, new seeds
        given = options.get("state")
        if given is None:
            starts = np.asarray(upcoming[:, _NEXT_START])
            self._redraw(mask)
            upcoming = self._refreshed(upcoming, self._seeds, mask)
        else:
            starts = self._checked_states(given)
        state = np.array(upcoming)
        state[mask, :5] = np.concatenate([starts[mask], np.zeros((int(mask.sum()), 2))], -1)
        self._state = jnp.asarray(state)
        self._ended &= ~mask
        located = np.asarray(self._located(state[:, :3]))
        info = {
            "target_distance": located[:, 4].astype(np.float64),
            "obstacle_distance": located[:, 5].astype(np.float64),
        }
        return located[:, :4].copy(), _masked(info, mask)

    def step(
        self, actions: ArrayLike
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One step of every environment; ``actions`` (N, 1) (or (N,)) of the action space."""
        if self.autoreset_mode == AutoresetMode.DISABLED and self._ended.any():
            raise RuntimeError(
                f"environments {np.flatnonzero(self._ended).tolist()} have ended: reset them with "
                "reset(options={'reset_mask': mask}) before stepping (autoreset is disabled)"
            )
        action = steering(np.reshape(actions, (self.num_envs,)), self.normalized_actions)
        self._state, packed = self._step(self._state, action)
        out = np.asarray(packed)
        restarted = out[:, _RESTARTED] > 0.5
        terminated, truncated = out[:, _TERMINATED] > 0.5, out[:, _TRUNCATED] > 0.5
        self._ended = terminated | truncated
        same_step = self.autoreset_mode == AutoresetMode.SAME_STEP
        # the envs that report a step at the top level: not those reset in it
        moved = ~restarted
        info = {
            "target_distance": out[:, 4].astype(np.float64),
            "obstacle_distance": out[:, 5].astype(np.float64),
        }
        info = _masked(info, self._all) | _masked(_step_info(out, moved, reached=False), moved)
        if restarted.any():
            self._redraw(restarted)
            self._state = self._refreshed(self._state, self._seeds, restarted)
            if same_step:
                final_obs = np.full(self.num_envs, None, dtype=object)
                for index in np.flatnonzero(restarted):
                    final_obs[index] = out[index, _FINAL_OBS].copy()
                final_info = _masked(_step_info(out, restarted, reached=True), restarted)
                info |= {"final_obs": final_obs, "_final_obs": restarted.copy()}
                info |= {"final_info": final_info, "_final_info": restarted.copy()}
        rewards = out[:, _REWARD].astype(np.float64)
        return out[:, _OBS].copy(), rewards, terminated, truncated, info

    def _draw(self, index: int) -> int:
        return int(self._generators[index].integers(0, SEED_HIGH))

    def _redraw(self, mask: np.ndarray) -> None:
        """The environments of ``mask`` used their seed: each draws its next one."""
        for index in np.flatnonzero(mask):
            self._seeds[index] = self._draw(index)

    def _seed_list(self, seed: int | list[int | None] | None) -> list[int | None]:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, int | np.integer):
            return [int(seed) + index for index in range(self.num_envs)]
        if len(seed) != self.num_envs:
            raise ValueError(f"a list of seeds must have num_envs={self.num_envs} of them")
        return list(seed)

    def _reset_mask(self, mask: Any) -> np.ndarray:
        if mask is None:
            return np.ones(self.num_envs, bool)
        mask = np.asarray(mask)
        if mask.shape != (self.num_envs,) or mask.dtype != np.bool_ or not mask.any():
            raise ValueError(
                f"options['reset_mask'] must be a bool array of shape ({self.num_envs},) with "
                "at least one True"
            )
        return mask

    def _checked_states(self, states: ArrayLike) -> np.ndarray:
        states = np.broadcast_to(np.asarray(states, np.float32), (self.num_envs, 3))
        low, high = self.single_observation_space.low[:3], self.single_observation_space.high[:3]
        if not np.isfinite(states).all() or (states < low).any() or (states > high).any():
            raise ValueError(
                f"options['state'] must be finite (x, y, theta) rows within {low.tolist()} .. "
                f"{high.tolist()}, one per environment or one for all"
            )
        return states.copy()


def _step_info(out: np.ndarray, moved: np.ndarray, reached: bool) -> dict[str, np.ndarray]:
    """What NavigationEnv's step reports, batched (0, False or None where ``moved`` is False);
    ``reached``: with the distances at the state the step reached (the top-level infos have
    them after any reset)."""
    columns = {"reward_target": _REWARD_TARGET, "reward_obstacle": _REWARD_OBSTACLE}
    if reached:
        distances = range(_FINAL_DISTANCES.start, _FINAL_DISTANCES.stop)
        columns |= dict(zip(("target_distance", "obstacle_distance"), distances, strict=True))
    collision, exit_ = moved & (out[:, _COLLISION] > 0.5), moved & (out[:, _EXIT] > 0.5)
    outcome = np.full(len(out), None, dtype=object)
    outcome[collision], outcome[exit_] = "collision", "exit"
    info: dict[str, np.ndarray] = {"outcome": outcome}
    everywhere = moved.all()
    for key, column in columns.items():
        values = out[:, column].astype(np.float64)
        info[key] = values if everywhere else np.where(moved, values, 0.0)
    info["goal"] = moved & (out[:, _GOAL] > 0.5)
    return info


def _masked(info: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, np.ndarray]:
    """Gymnasium's batched infos: each key with its mask ``"_key"``."""
    return info | {f"_{key}": mask.copy() for key in info}


__all__ = ["NavigationVectorEnv"]

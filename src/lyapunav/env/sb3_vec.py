"""A Gymnasium vector env as a Stable-Baselines3 ``VecEnv``, so that SB3 steps N environments in
one call (optional: needs the ``sb3`` extra, imported on first use only).

SB3 does not take Gymnasium's ``VectorEnv``: its own ``VecEnv`` API returns ``dones`` and a list
of one info dict per environment, resets an ended environment in the same step and keeps the
observation that ended it in ``info["terminal_observation"]`` (``"TimeLimit.truncated"`` telling
a time limit from a termination, for bootstrapping). A Gymnasium vector env in ``SAME_STEP``
autoreset mode gives all of that (``final_obs``); :func:`sb3_vec_env` translates, nothing else::

    same_step = gymnasium.vector.AutoresetMode.SAME_STEP
    venv = gymnasium.make_vec("lyapunav/Navigation-v0", num_envs=16, autoreset_mode=same_step)
    model = stable_baselines3.DDPG("MlpPolicy", sb3_vec_env(venv))
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode


class VecEnvAdapter:
    """The translation itself, mixed into SB3's ``VecEnv`` by :func:`sb3_vec_env` (SB3 is an
    optional dependency: its base class is only imported there)."""

    def __init__(self, env: gym.vector.VectorEnv):
        if env.metadata.get("autoreset_mode") != AutoresetMode.SAME_STEP:
            raise ValueError(
                "SB3 resets an ended environment in the step that ends it: make the vector env "
                "with autoreset_mode=AutoresetMode.SAME_STEP"
            )
        self.env = env
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        seed = self._seeds[0]  # SB3's seed(s) gives environment i the seed s + i, as Gymnasium
        options = self._options[0] or None
        observations, _ = self.env.reset(seed=seed, options=options)
        self._reset_seeds()
        self._reset_options()
        return np.asarray(observations)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        observations, rewards, terminated, truncated, info = self.env.step(self._actions)
        dones = np.logical_or(terminated, truncated)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for index in np.flatnonzero(dones):
            infos[index]["terminal_observation"] = info["final_obs"][index]
            infos[index]["TimeLimit.truncated"] = bool(truncated[index] and not terminated[index])
        return np.asarray(observations), np.asarray(rewards, np.float32), dones, infos

    def close(self) -> None:
        self.env.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self.env, attr_name)] * len(list(self._get_indices(indices)))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self.env, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any
    ) -> list[Any]:
        result = getattr(self.env, method_name)(*method_args, **method_kwargs)
        return [result] * len(list(self._get_indices(indices)))

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * len(list(self._get_indices(indices)))


@functools.cache
def _adapter_class() -> type:
    from stable_baselines3.common.vec_env import VecEnv  # optional: the sb3 extra

    return type("SB3VectorEnv", (VecEnvAdapter, VecEnv), {"__module__": __name__})


def sb3_vec_env(env: gym.vector.VectorEnv) -> Any:
    """``env`` (a Gymnasium vector env with ``SAME_STEP`` autoreset) as an SB3 ``VecEnv``."""
    return _adapter_class()(env)


__all__ = ["VecEnvAdapter", "sb3_vec_env"]

"""The navigation environment of Sec. 2: its Gymnasium form (``lyapunav/Navigation-v0``), its
vector form (``gymnasium.make_vec``, many envs in one compiled call) and its pure functional form
(Gymnasium's ``FuncEnv``) for ``jax.jit``, ``vmap`` and ``lax.scan``."""

from lyapunav.env.functional import (
    EnvState,
    NavigationFunctional,
    StepInfo,
    StepResult,
    action_space,
    observation_bounds,
    sample_start,
)
from lyapunav.env.navigation import NavigationEnv
from lyapunav.env.vector import NavigationVectorEnv

__all__ = [
    "EnvState",
    "NavigationEnv",
    "NavigationFunctional",
    "NavigationVectorEnv",
    "StepInfo",
    "StepResult",
    "action_space",
    "observation_bounds",
    "sample_start",
]

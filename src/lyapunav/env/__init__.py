"""The navigation environment of Sec. 2: its Gymnasium form (``lyapunav/Navigation-v0``) and its
pure functional form for ``jax.jit``, ``vmap`` and ``lax.scan``."""

from lyapunav.env.navigation import (
    EnvState,
    NavigationEnv,
    NavigationFunctional,
    StepInfo,
    StepResult,
    observation_bounds,
    sample_start,
)

__all__ = [
    "EnvState",
    "NavigationEnv",
    "NavigationFunctional",
    "StepInfo",
    "StepResult",
    "observation_bounds",
    "sample_start",
]

"""Where training episodes start: a start sampler, which the compiled trainer takes.

A sampler is a pure function ``draw(scenario, state, key) -> (x0, y0, theta0)`` and its state, a
pytree of arrays that lives in the training state (one per agent, checkpointed with it). The
function is part of the compiled program (one program per function); the state is data, so
samplers whose states have the same shapes share one program. The default draws from the
start distribution of the scenario it is given (Sec. 3,
:func:`lyapunav.env.navigation.sample_start`) and has no state: the trainer gives it the scenario
with the start distribution of the preset's ``training.starts``; a layer above may direct the
starts elsewhere (:mod:`lyapunav.guided.focus`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp

from lyapunav.env.navigation import sample_start
from lyapunav.scenario import Scenario

#: ``draw(scenario, state, key) -> (3,) float32 start``: jit- and vmap-compatible.
StartDraw = Callable[[Scenario, Any, jax.Array], jnp.ndarray]


def scenario_start(scenario: Scenario, state: Any, key: jax.Array) -> jnp.ndarray:
    """A start from the scenario's start distribution; the state is not used."""
    del state
    return sample_start(scenario, key)


@dataclass(frozen=True)
class StartSampler:
    """A start sampler: ``draw`` and one agent's ``state`` (the same state for every agent of
    a new population)."""

    draw: StartDraw = scenario_start
    state: Any = ()

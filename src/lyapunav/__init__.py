"""lyapunav: train DDPG navigation agents and judge them with a Lyapunov stability analysis.

Implements Cabezas-Olivenza et al., "Stability Analysis for Autonomous Vehicle Navigation Trained
over Deep Deterministic Policy Gradient", Mathematics 2023, 11, 132.
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium

from lyapunav.errors import LyapunavError, ScenarioError
from lyapunav.scenario import Scenario
from lyapunav.version import __version__

ENV_ID = "lyapunav/Navigation-v0"


def _register() -> None:
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID,
            entry_point="lyapunav.env:NavigationEnv",
            vector_entry_point="lyapunav.env.vector:NavigationVectorEnv",
            max_episode_steps=1000,
        )


_register()

#: Imported on first use, so that ``import lyapunav`` stays light (JAX networks, training).
_LAZY = {"Agent": "lyapunav.agent", "load_agent": "lyapunav.agent", "save_agent": "lyapunav.agent"}
_LAZY |= {"train": "lyapunav.guided.runs", "Preset": "lyapunav.training.presets"}
_LAZY |= {
    "simulate": "lyapunav.trajectories",
    "analyze": "lyapunav.analysis.analyze",
    "load_analysis": "lyapunav.analysis.result",
}


#: Modules reachable as attributes of the package, ``lyapunav.improve.improve(...)`` included.
_MODULES = {"improve": "lyapunav.guided.improve"}
_MODULES |= {
    name: f"lyapunav.{name}"
    for name in ("agent", "analysis", "dynamics", "env", "guided", "networks", "plots")
    + ("policies", "report", "reproduce", "rollout", "scenario", "training", "trajectories")
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    if name in _MODULES:
        return importlib.import_module(_MODULES[name])
    raise AttributeError(f"module 'lyapunav' has no attribute {name!r}")


__all__ = [
    "ENV_ID",
    "Agent",
    "LyapunavError",
    "Preset",
    "Scenario",
    "ScenarioError",
    "__version__",
    "analyze",
    "load_agent",
    "load_analysis",
    "save_agent",
    "simulate",
    "train",
]

"""lyapunav: train DDPG navigation agents and judge them with a Lyapunov stability analysis.

Implements Cabezas-Olivenza et al., "Stability Analysis for Autonomous Vehicle Navigation Trained
over Deep Deterministic Policy Gradient", Mathematics 2023, 11, 132.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from lyapunav.errors import LyapunavError, ScenarioError
from lyapunav.scenario import Scenario

try:
    __version__ = version("lyapunav")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = "0.0.0"

ENV_ID = "lyapunav/Navigation-v0"


def _register() -> None:
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID, entry_point="lyapunav.env:NavigationEnv", max_episode_steps=1000
        )


_register()

__all__ = ["ENV_ID", "LyapunavError", "Scenario", "ScenarioError", "__version__"]

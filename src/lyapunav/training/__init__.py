"""Training DDPG agents (Tables 1-4): presets, the compiled trainer for populations of seeds, run
folders with checkpoints and logs. The trainer knows nothing of the analysis.

``train``, ``train_from`` and ``resume`` are imported on first use, so that importing one module
of this package (the presets, say) does not import the trainer.
"""

from __future__ import annotations

import importlib
from typing import Any

_API = {"TrainResult", "resume", "train", "train_from"}


def __getattr__(name: str) -> Any:
    if name in _API:
        return getattr(importlib.import_module("lyapunav.training.run"), name)
    raise AttributeError(f"module 'lyapunav.training' has no attribute {name!r}")


__all__ = sorted(_API)

"""Training DDPG agents (Tables 1-4): presets, the compiled trainer for populations of seeds
(:mod:`~lyapunav.training.ddpg`), its start samplers and weight snapshots, run folders
(:mod:`~lyapunav.training.run`) with checkpoints, logs and between-chunks hooks, and starting
and resuming runs (:mod:`~lyapunav.training.launch`). The trainer knows nothing of the analysis.

``train``, ``train_from`` and ``resume`` here are the README's compatibility aliases of the forms
with stability tracking and focused starts, :mod:`lyapunav.guided.runs`, resolved by name on first
use (so that importing one module of this package, the presets say, imports neither the trainer
nor the layer above).
"""

from __future__ import annotations

import importlib
from typing import Any

_API = {
    "TrainResult": "lyapunav.training.run",
    "resume": "lyapunav.guided.runs",
    "train": "lyapunav.guided.runs",
    "train_from": "lyapunav.guided.runs",
}


def __getattr__(name: str) -> Any:
    if name in _API:
        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'lyapunav.training' has no attribute {name!r}")


__all__ = sorted(_API)

"""The paper's experiment and its sequel in one call: train, analyze, improve, compare, report.

:func:`reproduce` (:mod:`lyapunav.reproduce.study`) is ``lyapunav reproduce``; its progress says
which stage runs and about how long is left (:mod:`lyapunav.reproduce.stages`).
"""

from lyapunav.reproduce.study import (
    DEFAULT_PRESETS,
    FULL_SEEDS,
    JUDGED_KINDS,
    QUICK_SEEDS,
    QUICK_STEPS,
    Reproduction,
    quick_overrides,
    reproduce,
)

__all__ = [
    "DEFAULT_PRESETS",
    "FULL_SEEDS",
    "JUDGED_KINDS",
    "QUICK_SEEDS",
    "QUICK_STEPS",
    "Reproduction",
    "quick_overrides",
    "reproduce",
]

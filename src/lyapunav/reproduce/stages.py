"""The stages of a reproduction and about how long is left, for its progress lines.

A reproduction runs for minutes (``--quick``) or most of an hour, so each stage says what it
does and about how long the whole has left. The estimate is a rate per unit of work for each
kind of stage (seconds per agent step of training, per agent analyzed, per agent reported;
the guided training's budget in seconds), starting from what this 2-core machine measured
(:data:`PRIOR_RATES`) and replaced by what the stages of the same kind measured in this run, so
that a faster or slower machine corrects it after its first stage of each kind.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

Result = TypeVar("Result")

#: Seconds per unit of work, by kind of stage, measured on a 2-core CPU: per agent step of
#: training (with its compilation and tracking), per agent analyzed (both conventions, beyond
#: the grid, trajectories), per agent of the report, per second of guided training's estimate.
PRIOR_RATES = {"train": 6e-4, "analyze": 15.0, "report": 6.0, "improve": 1.0}


@dataclass(frozen=True)
class Stage:
    """One stage: what it does in words, its kind and its work in the kind's unit."""

    label: str
    kind: str
    work: float


@dataclass
class Stages:
    """The stages of a run, in order; :meth:`run` runs one and logs what it does and about how
    long is left, :attr:`timings` keeps what each took."""

    stages: list[Stage]
    log: Callable[[str], None] = lambda message: None
    rates: dict[str, float] = field(default_factory=lambda: dict(PRIOR_RATES))
    timings: dict[str, float] = field(default_factory=dict)
    done: int = 0
    clock: Callable[[], float] = time.perf_counter

    def left_s(self) -> float:
        """About how many seconds the stages not yet finished take."""
        return sum(self.rates[stage.kind] * stage.work for stage in self.stages[self.done :])

    def run(self, key: str, action: Callable[[], Result]) -> Result:
        """Run the next stage (``action``), logging its number, what it does and the estimate
        of what is left; its time goes to ``timings[key]`` and to its kind's rate."""
        stage = self.stages[self.done]
        self.log(
            f"stage {self.done + 1} of {len(self.stages)}: {stage.label} "
            f"(about {format_duration(self.left_s())} left in all)"
        )
        began = self.clock()
        result = action()
        seconds = self.clock() - began
        self.timings[key] = self.timings.get(key, 0.0) + seconds
        if stage.work > 0 and stage.kind != "improve":  # improve's work is its own estimate
            self.rates[stage.kind] = seconds / stage.work
        self.done += 1
        return result


def format_duration(seconds: float) -> str:
    """'40 s', '6 min', '1 h 05 min': as precise as an estimate deserves."""
    if seconds < 60:
        return f"{max(seconds, 1):.0f} s"
    minutes = round(seconds / 60)
    if minutes < 60:
        return f"{minutes} min"
    return f"{minutes // 60} h {minutes % 60:02d} min"


__all__ = ["PRIOR_RATES", "Stage", "Stages", "format_duration"]

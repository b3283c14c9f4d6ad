"""Training that directs its own starts to where its agent fails (``training.tracked_focus``).

The paper suggests training where the Lyapunov function does not decrease; ``improve`` does so
between trainings (:mod:`lyapunav.guided.focus`). With ``training.tracked_focus = s`` a fresh
run does it within one training: each time the stability tracking has analyzed a member's
snapshot (:mod:`lyapunav.guided.tracking`), a share s of that member's next episodes starts in
the cells of that analysis' focus starts (the tracking grid's starts that break Eq. 19 and the
feasible ones that collide or end nowhere, :func:`lyapunav.guided.focus.failing`), until the next
snapshot's analysis replaces them; the other episodes start as ``training.starts`` says. Before
the first analysis, and while a snapshot fails nowhere, every episode starts so.

The focus is the start sampler's state (:func:`lyapunav.guided.focus.focus_sampler`), data in the
training state: the compiled program is the same for every focus, and a checkpoint keeps it. Its
capacity is every start of the tracking grid (at every heading of a sweep). A focused start has
the heading the analysis judged there (theta0 = 0 without a sweep).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from lyapunav.analysis.grid import start_grid
from lyapunav.guided.focus import capacity_for, focus_from_analysis, focus_sampler, no_focus
from lyapunav.guided.tracking import StabilityTracking, TrackingSpec
from lyapunav.scenario import Scenario
from lyapunav.training.ddpg import TrainState
from lyapunav.training.hooks import ChunkHook
from lyapunav.training.population import with_member
from lyapunav.training.presets import Preset
from lyapunav.training.starts import StartSampler

#: run.json's entry of a run whose starts follow its tracking.
SETTINGS_ENTRY = "tracked_focus"


def tracking_capacity(scenario: Scenario, spec: TrackingSpec) -> int:
    """Room for every start of the tracking grid, at every heading of its sweep."""
    x, y = start_grid(scenario, spec.grid_step)
    headings = 1 if spec.headings is None else len(spec.headings)
    return capacity_for(len(x) * len(y) * headings)


class TrackedFocus(StabilityTracking):
    """The stability tracking whose analyses also direct the starts (the module docstring)."""

    def __init__(self, spec: TrackingSpec | None, share: float, capacity: int):
        super().__init__(spec)
        self.share = float(share)
        self.capacity = int(capacity)

    def settings(self) -> dict[str, Any]:
        return {
            **super().settings(),
            SETTINGS_ENTRY: {"share": self.share, "capacity": self.capacity},
        }

    def analyzed(self, state: TrainState, analyses: Mapping[int, Any]) -> TrainState:
        """Each analyzed member's focus: the failing starts of its snapshot's analysis."""
        starts = state.starts
        for index, analysis in analyses.items():
            focus = focus_from_analysis(analysis, self.share, self.capacity)
            starts = with_member(starts, index, focus)
        return state._replace(starts=starts)


def tracked_run(
    preset: Preset, scenario: Scenario, spec: TrackingSpec | None
) -> tuple[StartSampler, list[ChunkHook]]:
    """The start sampler and hooks of a fresh run: the tracking, and with the preset's
    ``training.tracked_focus`` (and the tracking on) the starts following it."""
    spec = TrackingSpec() if spec is None else spec
    share = preset.training.tracked_focus
    if share == 0 or not spec.enabled:
        return StartSampler(), [StabilityTracking(spec)]
    capacity = tracking_capacity(scenario, spec)
    return focus_sampler(no_focus(capacity)), [TrackedFocus(spec, share, capacity)]


def resumed_run(config: Mapping[str, Any]) -> tuple[StartSampler, list[ChunkHook]] | None:
    """A resumed run's sampler and hooks if its starts follow its tracking (run.json's
    ``tracked_focus``), with an empty focus of its capacity (the checkpoint holds the focus)."""
    entry = config.get(SETTINGS_ENTRY)
    if entry is None:
        return None
    spec = TrackingSpec.from_dict(config.get("tracking"))
    capacity = int(entry["capacity"])
    hook = TrackedFocus(spec, float(entry["share"]), capacity)
    return focus_sampler(no_focus(capacity)), [hook]

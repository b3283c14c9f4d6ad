"""Training that directs its own starts (lyapunav.guided.refocus, ``training.tracked_focus``):
each analyzed snapshot's failing starts become its member's focus, a run keeps that focus in its
checkpoint and resumes following it, and without the option a run is the plain tracked one."""

from __future__ import annotations

import json
from typing import Any, NamedTuple

import numpy as np
import pytest
import safetensors.numpy

from helpers import SMALL_RUN
from lyapunav.analysis.analyze import analyze
from lyapunav.guided import runs
from lyapunav.guided.focus import no_focus, training_start
from lyapunav.guided.refocus import (
    SETTINGS_ENTRY,
    TrackedFocus,
    tracked_run,
    tracking_capacity,
)
from lyapunav.guided.tracking import StabilityTracking, TrackingSpec
from lyapunav.policies import SteerToTarget
from lyapunav.rollout import OUTCOMES
from lyapunav.scenario import Scenario
from lyapunav.training import launch
from lyapunav.training.checkpoints import checkpoint_folder
from lyapunav.training.population import member, stacked
from lyapunav.training.presets import Preset
from lyapunav.training.starts import scenario_start

#: Snapshots every 2 episodes on a coarse grid, so that the few episodes of a small run track some.
TRACKING = TrackingSpec(every=2, grid_step=1.0, horizon=40)
PAPER = Scenario.resolve("paper")


class State(NamedTuple):
    """The one field of the training state that the focus touches."""

    starts: Any


def failing_starts(analysis) -> set[tuple[float, float]]:
    """Independently of lyapunav.guided.focus: the grid starts that break Eq. 19, and the
    feasible ones whose rollout collided or ended nowhere."""
    lost = np.isin(analysis.outcome, [OUTCOMES.index("collision"), OUTCOMES.index("none")])
    rows, columns = np.nonzero(analysis.violating | (lost & ~analysis.infeasible))
    return {
        (float(analysis.x[c]), float(analysis.y[r])) for r, c in zip(rows, columns, strict=True)
    }


def focus_starts(focus) -> set[tuple[float, float]]:
    points = np.asarray(focus.points)[: int(focus.count)]
    return {(float(x), float(y)) for x, y, _ in points}


@pytest.fixture(scope="module")
def followed(tmp_path_factory):
    out = tmp_path_factory.mktemp("refocus") / "followed"
    overrides = {**SMALL_RUN, "training.tracked_focus": 0.5}
    preset = Preset.shipped("tuned").with_overrides(overrides)
    options = {"seeds": 2, "chunk_steps": 100, "tensorboard": False}
    return runs.train(preset, "paper", out=out, tracking=TRACKING, **options), out


def test_each_analysis_becomes_its_members_focus():
    analysis = analyze(SteerToTarget(PAPER), PAPER, grid_step=1.0, horizon=40)
    capacity = tracking_capacity(PAPER, TRACKING)
    hook = TrackedFocus(TRACKING, 0.25, capacity)
    state = State(stacked(no_focus(capacity), 3))
    after = hook.analyzed(state, {1: analysis}).starts
    expected = failing_starts(analysis)
    assert expected, "steer-to-target collides behind the blocks"
    assert focus_starts(member(after, 1)) == expected
    assert int(member(after, 1).count) == len(expected)
    assert float(member(after, 1).share) == 0.25
    for untouched in (0, 2):  # members without a new analysis keep their focus
        assert int(member(after, untouched).count) == 0
    assert np.asarray(after.points).shape == (3, capacity, 3)  # one compiled program for all


def test_the_capacity_holds_every_start_of_the_tracking_grid():
    x = np.arange(0.0, 14.0 + 1e-9, 1.0)
    assert tracking_capacity(PAPER, TRACKING) == 256 >= len(x) ** 2 == 225
    swept = TrackingSpec(every=2, grid_step=1.0, horizon=40, headings=(0.0, 1.0, 2.0))
    assert tracking_capacity(PAPER, swept) == 1024 >= 3 * 225


def test_without_the_option_or_the_tracking_a_run_is_the_plain_tracked_one():
    off = Preset.shipped("tuned")
    on = off.with_overrides({"training.tracked_focus": 0.5})
    assert off.training.tracked_focus == 0.0  # off in the paper's preset too
    assert Preset.shipped("paper").training.tracked_focus == 0.0
    assert Preset.shipped("td3").training.tracked_focus == 0.9  # the default preset's
    for preset, spec in ((off, TRACKING), (on, TrackingSpec(every=0))):
        sampler, hooks = tracked_run(preset, PAPER, spec)
        assert sampler.draw is scenario_start
        assert [type(hook) for hook in hooks] == [StabilityTracking]
    sampler, hooks = tracked_run(on, PAPER, TRACKING)
    assert sampler.draw is training_start
    assert [type(hook) for hook in hooks] == [TrackedFocus]
    assert int(sampler.state.count) == 0  # no focus before the first analysis


def test_a_run_keeps_its_latest_focus_and_resumes_following_it(followed):
    result, out = followed
    entry = json.loads((out / "run.json").read_text())[SETTINGS_ENTRY]
    assert entry == {"share": 0.5, "capacity": tracking_capacity(PAPER, TRACKING)}
    tensors = safetensors.numpy.load_file(checkpoint_folder(out) / "state.safetensors")
    assert tensors["focus/points"].shape == (2, entry["capacity"], 3)
    assert np.all(tensors["focus/count"] > 0), "an untrained agent fails from some starts"
    assert np.all(tensors["focus/share"] == np.float32(0.5))
    counted = [status.total_steps for status in result.agents]
    resumed = runs.resume(out, overrides={"training.max_total_steps": 600}, tensorboard=False)
    assert [status.total_steps for status in resumed.agents] == [600, 600] != counted
    run = launch.open_run(out, None, runs.run_setup)
    assert [type(hook) for hook in run.hooks] == [TrackedFocus]
    assert json.loads((out / "run.json").read_text())[SETTINGS_ENTRY] == entry

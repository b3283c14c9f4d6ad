"""The tracking's screen (lyapunav.guided.screen): its count over the suspects is the grid's,
start for start, and a run with it keeps the same best-stable snapshots and weights as one
without, while analyzing fewer snapshots."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from helpers import GRID_STEP, HORIZON, SMALL, same_weights, undertrained
from lyapunav import Scenario, analyze, load_agent
from lyapunav.guided import runs
from lyapunav.guided.screen import Screen, padded_size
from lyapunav.guided.tracking import TrackingSpec

#: The module's fixtures are expensive: its tests run on one worker (conftest.py).
pytestmark = pytest.mark.shared_setup(cost=60, group="screen")

SHIPPED = Path(__file__).resolve().parents[2] / "agents" / "stable-direction"


def test_padded_sizes():
    assert [padded_size(n) for n in (0, 1, 256, 257, 1000, 1024, 1025)] == [
        256,
        256,
        256,
        512,
        1024,
        1024,
        2048,
    ]


@pytest.mark.parametrize("headings", [None, 3])
def test_the_suspects_count_as_the_grid_counts_them(tmp_path_factory, headings):
    """Learnt from one agent's analysis, the screen finds exactly its violating positions again
    (the subset is judged as the grid judges it, start classes included); for another agent,
    exactly those of its own violating positions that are suspects."""
    first = undertrained(tmp_path_factory)[0]  # seed 0 of a 2-seed run
    agent, second = load_agent(first), load_agent(first.parents[1] / "seed-1" / "last")
    angles = None if headings is None else [2 * math.pi * k / headings for k in range(headings)]
    spec = TrackingSpec(1, GRID_STEP, HORIZON, None if angles is None else tuple(angles))
    full = analyze(agent, SMALL, GRID_STEP, HORIZON, headings=angles, progress=False)
    screen = Screen.of(SMALL, spec)
    screen.learn(full, 1)
    violating = int(full.statistics["violating"])
    assert violating > 0 and screen.required == 1
    assert screen.lower_bound(agent) == violating
    # the run's other seed: another policy
    other = analyze(second, SMALL, GRID_STEP, HORIZON, headings=angles, progress=False)
    masks = (other.violating if headings is None else other.headings.violating).reshape(
        len(angles or [0]), -1
    )
    suspects = screen.suspects.reshape(masks.shape)
    expected = int((masks & suspects).any(axis=0).sum())
    assert 0 < screen.lower_bound(second) == expected <= int(other.statistics["violating"])


def tracked(path: Path) -> dict[str, list[str]]:
    """The tracked rows of a progress.csv by episode (their stability cells)."""
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    return {
        row["episode"]: [row[name] for name in ("violating_share", "goal_share")]
        for row in rows
        if row["violating_share"] != ""
    }


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    """The shipped (navigating) agent retrained freely with a large actor step, its stability
    tracked after every episode on the paper's 0.5 m grid, with the screen and without."""
    root = tmp_path_factory.mktemp("screened")
    overrides = {
        "actor.learn_rate": 1e-3,
        "agent.warm_start_steps": 100,  # the shipped agent's preset waits for 10,000
        "agent.experience_buffer_length": 4000,
        "agent.mini_batch_size": 32,
        "training.max_steps_per_episode": 60,
        "training.max_total_steps": 3000,
    }
    results = {}
    for screen in (False, True):
        tracking = TrackingSpec(1, 0.5, 200, screen=screen)
        results[screen] = runs.train_from(
            SHIPPED,
            out=root / f"screen-{screen}",
            overrides=overrides,
            seeds=2,
            chunk_steps=200,
            checkpoint_every=0,
            tracking=tracking,
            tensorboard=False,
        )
    return results


def test_the_screen_keeps_the_same_snapshots_and_weights(both):
    plain, screened = both[False], both[True]
    skipped = 0
    for seed in (0, 1):
        for kind in ("last", "best-stable"):
            assert same_weights(plain.agent_dir(seed, kind), screened.agent_dir(seed, kind))
        kept = load_agent(plain.agent_dir(seed, "best-stable")).metadata["stability"]
        assert load_agent(screened.agent_dir(seed, "best-stable")).metadata["stability"] == {
            **kept,
            "screen": True,
        }
        every = tracked(plain.run_dir / f"seed-{seed}" / "progress.csv")
        analyzed = tracked(screened.run_dir / f"seed-{seed}" / "progress.csv")
        assert analyzed.items() <= every.items()  # the same cells where analyzed
        skipped += len(every) - len(analyzed)
        # what was skipped broke Eq. 19 at more starts than the best kept at that time
        best = math.inf
        for episode, (share, _) in sorted(every.items(), key=lambda item: int(item[0])):
            if episode not in analyzed:
                assert float(share) > best
            best = min(best, float(share))
    assert skipped > 0  # the screen did skip snapshots


def test_a_run_written_before_the_screen_reads_without_it():
    data = TrackingSpec(5, 0.5, 200).to_dict()
    assert data["screen"] is False
    del data["screen"]
    assert TrackingSpec.from_dict(data) == TrackingSpec(5, 0.5, 200)
    assert TrackingSpec.from_dict({**data, "screen": True}).screen


def test_the_screen_runs_on_the_tracking_grid_of_any_map():
    paper = Scenario.paper()
    screen = Screen.of(paper, TrackingSpec(1, 0.5, 200))
    assert screen.starts.shape == (screen.positions.shape[0], 3) and screen.count == 0
    assert np.all(screen.starts[:, 2] == 0.0)


class FixedBound:
    """A screen whose suspects give ``bound``; the objectives need ``required`` starts."""

    def __init__(self, bound: int, count: int = 10, required: int | None = 90):
        self.bound, self.count, self.required = bound, count, required

    def lower_bound(self, policy) -> int:
        return self.bound


def test_only_a_snapshot_proven_worse_than_a_navigating_best_is_screened_out():
    from lyapunav.guided.tracking import screened_out
    from lyapunav.training.snapshots import NO_SNAPSHOT

    assert screened_out(FixedBound(6), None, 5, 95)  # more violating than the best: worse
    assert not screened_out(FixedBound(5), None, 5, 95)  # a tie may win on navigation
    assert not screened_out(FixedBound(6), None, 5, 89)  # the best does not navigate
    assert not screened_out(FixedBound(6, required=None), None, 5, 95)  # nothing analyzed yet
    assert not screened_out(FixedBound(6), None, NO_SNAPSHOT, -1)  # no best yet
    assert not screened_out(FixedBound(6, count=5), None, 5, 95)  # too few suspects to prove
    assert not screened_out(None, None, 5, 95)  # no screen

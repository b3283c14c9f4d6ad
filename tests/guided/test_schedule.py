"""improve's schedule (lyapunav.guided.schedule): the phase from the best agent's measures, the
plan of each round, the weights a stalled search tries, the stops, and fixed options."""

from __future__ import annotations

import pytest

from lyapunav.errors import PresetError
from lyapunav.guided.schedule import (
    PHASE_ANCHORED_SHARE,
    PHASE_SEEDS,
    STALL_WEIGHTS,
    RoundPlan,
    Schedule,
    phase_of,
)
from lyapunav.guided.tracking import StabilityMetrics

COUNTED = 16_422


def measured(violating: int, goal: int, feasible: int = 16_000) -> StabilityMetrics:
    return StabilityMetrics(
        episode=10,
        total_steps=5000,
        counted=COUNTED,
        violating=violating,
        feasible=feasible,
        goal=goal,
        exit=0,
        collision=feasible - goal,
        worst_delta_l=1.0,
    )


def test_a_navigating_agent_is_refined():
    assert phase_of(measured(0, goal=14_400)) == "refine"  # 90% goal exactly
    assert phase_of(measured(702, goal=15_400)) == "refine"  # many violating starts too
    assert phase_of(measured(0, goal=14_399)) == "coarse"  # short of 90% goal or exit
    assert phase_of(measured(0, goal=0, feasible=0)) == "coarse"


def test_the_plans_of_the_phases():
    schedule = Schedule()
    coarse = schedule.plan(measured(2000, goal=14_000), stalled=0)
    assert coarse == RoundPlan("coarse", 2, 100.0, 0.5)
    refine = schedule.plan(measured(29, goal=15_900), stalled=0)
    assert refine == RoundPlan("refine", 4, 30.0, 1.0)
    assert (refine.seeds, refine.anchored_share) == (
        PHASE_SEEDS["refine"],
        PHASE_ANCHORED_SHARE["refine"],
    )


@pytest.mark.parametrize("phase", ["coarse", "refine"])
def test_a_stalled_search_tries_each_weight_of_its_phase_in_turn(phase):
    best = measured(2000, goal=14_000 if phase == "coarse" else 15_900)
    weights = STALL_WEIGHTS[phase]
    tried = [Schedule().plan(best, stalled).anchor_weight for stalled in range(2 * len(weights))]
    assert tried == list(weights) * 2
    assert len(set(weights)) == len(weights) > 1


def test_options_given_hold_for_every_round():
    schedule = Schedule(seeds=3, anchor_weight=7.0, anchored_share=0.25)
    for best in (measured(2000, goal=100), measured(3, goal=15_990)):
        for stalled in range(4):
            plan = schedule.plan(best, stalled)
            assert (plan.seeds, plan.anchor_weight, plan.anchored_share) == (3, 7.0, 0.25)
    assert schedule.most_seeds == 3 and Schedule().most_seeds == max(PHASE_SEEDS.values())
    assert Schedule(anchor_weight=0.0).plan(measured(29, goal=15_900), 0).anchor_weight == 0.0


def test_the_stops():
    schedule = Schedule(patience=2, minutes=10)
    assert schedule.stop_reason(stalled=1, elapsed_s=0.0, longest_round_s=0.0) is None
    assert "2 rounds in a row" in schedule.stop_reason(2, 0.0, 0.0)
    # a round that would end after the budget does not start; one that fits does
    assert schedule.stop_reason(0, elapsed_s=400.0, longest_round_s=199.0) is None
    assert schedule.stop_reason(0, elapsed_s=400.0, longest_round_s=200.0) is None
    assert "10 minutes" in schedule.stop_reason(0, elapsed_s=400.0, longest_round_s=201.0)
    assert Schedule().stop_reason(2, 10**9, 10**9) is None  # no budget, patience 3


@pytest.mark.parametrize(
    ("options", "named"),
    [
        ({"seeds": 0}, "--seeds"),
        ({"seeds": 1.5}, "--seeds"),
        ({"patience": 0}, "--patience"),
        ({"anchor_weight": -1.0}, "--anchor-weight"),
        ({"anchor_weight": float("inf")}, "--anchor-weight"),
        ({"anchor_weight": float("nan")}, "--anchor-weight"),
        ({"anchor_weight": "30"}, "--anchor-weight"),
        ({"anchored_share": 1.5}, "--anchored-share"),
        ({"anchored_share": float("nan")}, "--anchored-share"),
        ({"minutes": 0}, "--minutes"),
        ({"minutes": float("inf")}, "--minutes"),
    ],
)
def test_bad_options_are_refused_with_one_line(options, named):
    with pytest.raises(PresetError, match=named) as error:
        Schedule(**options)
    assert "\n" not in str(error.value)

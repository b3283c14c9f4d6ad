"""improve's schedule (lyapunav.guided.schedule): the phase from the best agent's measures, the
plan of each round, the weights a stalled search tries, the stops, and fixed options."""

from __future__ import annotations

import pytest

from lyapunav.errors import PresetError
from lyapunav.guided.schedule import (
    COARSE_WEIGHTS,
    PHASE_SEEDS,
    REFINE_WEIGHTS,
    RoundPlan,
    Schedule,
    expected_round_s,
    next_centre,
    phase_of,
    polish_settings,
    polish_tracking,
    refine_weights,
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
    assert coarse == RoundPlan("coarse", 2, (100.0,))  # one anchored agent, one free
    refine = schedule.plan(measured(29, goal=15_900), stalled=0)
    assert refine == RoundPlan("refine", 4, REFINE_WEIGHTS)  # every agent anchored, each weight
    assert refine.seeds == PHASE_SEEDS["refine"] == len(REFINE_WEIGHTS)
    assert len(set(REFINE_WEIGHTS)) > 2 and min(REFINE_WEIGHTS) > 0
    assert refine.to_dict() == {
        "phase": "refine",
        "seeds": 4,
        "anchor_weights": [30, 100, 300, 100],
    }


def test_the_refine_portfolio_follows_the_weight_that_last_improved_the_agent():
    assert REFINE_WEIGHTS == refine_weights(100.0) == (30.0, 100.0, 300.0, 100.0)
    assert refine_weights(300.0) == (100.0, 300.0, 1000.0, 300.0)
    assert refine_weights(1000.0) == (300.0, 1000.0, 3000.0, 1000.0)
    # one rung from either end of the ladder at most; a weight between rungs: the nearest
    assert refine_weights(30.0) == refine_weights(7.0) == REFINE_WEIGHTS
    assert refine_weights(3000.0) == refine_weights(10**6) == refine_weights(1000.0)
    assert refine_weights(250.0) == refine_weights(300.0)
    runs = [("anchored", 30.0, [8]), ("anchored", 300.0, [9, 10]), ("free", 0.0, [11])]
    assert next_centre(100.0, runs, winner=10) == 300.0  # the winner's weight
    assert next_centre(100.0, runs, winner=8) == 30.0
    assert next_centre(300.0, runs, winner=11) == 300.0  # a free seed's: unchanged
    assert next_centre(300.0, runs, winner=None) == 300.0  # no improvement: unchanged
    plan = Schedule().plan(measured(5, goal=15_990), stalled=0, centre=300.0)
    assert plan.anchor_weights == (100.0, 300.0, 1000.0, 300.0)
    coarse = Schedule().plan(measured(2000, goal=14_000), stalled=0, centre=1000.0)
    assert coarse.anchor_weights == (COARSE_WEIGHTS[0],)  # the coarse phase has its own


def test_a_stalled_coarse_search_tries_each_weight_in_turn_and_refine_tries_all_at_once():
    best = measured(2000, goal=14_000)
    tried = [Schedule().plan(best, stalled).anchor_weights for stalled in range(4)]
    assert tried == [(weight,) for weight in COARSE_WEIGHTS] * 2
    assert len(set(COARSE_WEIGHTS)) == len(COARSE_WEIGHTS) > 1
    refined = measured(29, goal=15_900)
    assert {Schedule().plan(refined, stalled).anchor_weights for stalled in range(4)} == {
        REFINE_WEIGHTS
    }
    six = Schedule(seeds=6).plan(refined, 0).anchor_weights  # the portfolio cycled
    assert six == REFINE_WEIGHTS + REFINE_WEIGHTS[:2]


def test_options_given_hold_for_every_round():
    schedule = Schedule(seeds=3, anchor_weight=7.0, anchored_share=0.25)
    for best in (measured(2000, goal=100), measured(3, goal=15_990)):
        for stalled in range(4):
            plan = schedule.plan(best, stalled)
            assert (plan.seeds, plan.anchor_weights) == (3, (7.0,))  # ceil(3 x 0.25) anchored
    assert schedule.most_seeds == 3 and Schedule().most_seeds == max(PHASE_SEEDS.values())
    assert Schedule(anchor_weight=0.0).plan(measured(29, goal=15_900), 0).anchor_weights == ()
    assert (
        Schedule(anchored_share=0.5).plan(measured(29, goal=15_900), 0).anchor_weights
        == (REFINE_WEIGHTS[:2])
    )


def test_the_stops():
    schedule = Schedule(patience=2, minutes=10)
    assert schedule.stop_reason(stalled=1, elapsed_s=0.0, next_round_s=0.0) is None
    assert "2 rounds in a row" in schedule.stop_reason(2, 0.0, 0.0)
    # a round that would end after the budget does not start; one that fits does
    assert schedule.stop_reason(0, elapsed_s=400.0, next_round_s=199.0) is None
    assert schedule.stop_reason(0, elapsed_s=400.0, next_round_s=200.0) is None
    assert "10 minutes" in schedule.stop_reason(0, elapsed_s=400.0, next_round_s=201.0)
    assert Schedule().stop_reason(2, 10**9, 10**9) is None  # no budget, patience 3
    assert "3 rounds in a row" in Schedule().stop_reason(3, 10**9, 10**9)
    # with a budget and no patience given, the budget alone decides
    assert Schedule(minutes=10).stop_reason(50, 0.0, 0.0) is None
    assert "10 minutes" in Schedule(minutes=10).stop_reason(50, 500.0, 101.0)
    assert Schedule(patience=4, minutes=10).stop_reason(4, 0.0, 0.0) is not None
    # a budget left over from a benchmark's wall time is named as a person would write it
    assert Schedule(minutes=16.61942).stop_reason(0, 10**9, 0.0).endswith(" 16.6 minutes")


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


def rounds(*entries: tuple[int, float]) -> list[dict]:
    """improve.json's round entries: (agents, round_s) each."""
    return [
        {"plan": {"seeds": seeds, "phase": "refine"}, "round_s": seconds}
        for seeds, seconds in entries
    ]


def test_the_next_rounds_time_is_that_of_the_last_two_alike():
    """The first round compiles and the screen shortens later ones: the longer of the last two
    rounds with as many agents, else the longest round, 0 before any."""
    assert expected_round_s([], 4) == 0.0
    assert expected_round_s(rounds((4, 205.0), (4, 149.0), (4, 67.0), (4, 58.0)), 4) == 67.0
    assert expected_round_s(rounds((4, 205.0)), 4) == 205.0
    # a refine round (4 agents) after coarse ones (2): the longest until one of 4 has run
    assert expected_round_s(rounds((2, 90.0), (2, 120.0), (2, 80.0)), 4) == 120.0
    assert expected_round_s(rounds((2, 90.0), (4, 150.0), (2, 80.0)), 2) == 90.0
    plan = RoundPlan("refine", 4, REFINE_WEIGHTS)
    assert Schedule().next_round_s(rounds((2, 90.0), (4, 150.0)), plan) == 150.0


def test_a_stalled_round_switches_between_refine_and_polish():
    refined, coarse = measured(9, goal=15_990), measured(2000, goal=14_000)
    refine = Schedule().plan(refined, stalled=0)
    polish = Schedule().plan(refined, stalled=0, centre=300.0, polishing=True)
    # a round that improved keeps its phase; one that did not switches
    assert Schedule.polishes_after(refine, improved=False)
    assert not Schedule.polishes_after(refine, improved=True)
    assert Schedule.polishes_after(polish, improved=True)
    assert not Schedule.polishes_after(polish, improved=False)
    assert not Schedule.polishes_after(Schedule().plan(coarse, 0), improved=False)
    # the refine portfolio and its agents, in the polish phase's rounds
    assert polish == RoundPlan("polish", 4, refine_weights(300.0))
    assert polish.to_dict()["phase"] == "polish"
    assert Schedule().plan(coarse, 0, polishing=True).phase == "coarse"  # only a navigating agent
    fixed = Schedule(seeds=2, anchor_weight=50.0).plan(refined, 0, polishing=True)
    assert fixed == RoundPlan("polish", 2, (50.0, 50.0))  # options given still hold
    # the warm start and 5,000 learning steps (at most the other rounds'), a tenth of the rate
    assert polish_settings(25_000, 5000, 1e-4) == (10_000, pytest.approx(1e-5))
    assert polish_settings(8000, 1600, 1e-3) == (6600, pytest.approx(1e-4))
    assert polish_settings(4000, 800, 1e-4)[0] == 4000
    # tracked ten times as often; off stays off
    assert [polish_tracking(every) for every in (20, 80, 5, 0)] == [2, 8, 1, 0]


def test_a_polish_round_is_expected_to_last_as_long_as_the_polish_rounds_before_it():
    history = [
        {"plan": {"seeds": 4, "phase": "refine"}, "round_s": 40.0},
        {"plan": {"seeds": 4, "phase": "polish"}, "round_s": 25.0},
        {"plan": {"seeds": 4, "phase": "polish"}, "round_s": 22.0},
    ]
    assert expected_round_s(history, 4, polish=True) == 25.0
    assert expected_round_s(history, 4) == 40.0
    assert expected_round_s(history[:1], 4, polish=True) == 40.0  # none alike: the longest
    schedule = Schedule(minutes=1.0)
    assert schedule.next_round_s(history, RoundPlan("polish", 4, REFINE_WEIGHTS)) == 25.0

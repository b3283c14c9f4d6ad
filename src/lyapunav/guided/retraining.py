"""What one round of :func:`lyapunav.guided.improve.improve` retrains: its runs (the seeds and
their trust-region weights, :func:`retraining_runs`), the preset overrides of its seeds
(:func:`retraining_overrides`, :func:`members_of`), and, in the schedule's polish phase, its
steps, learn rate and tracking (:func:`round_settings`). The measurements behind the settings are
in the Decisions of :mod:`lyapunav.guided.improve` and :mod:`lyapunav.guided.schedule`."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from lyapunav.guided.schedule import RoundPlan, polish_tracking
from lyapunav.guided.tracking import TrackingSpec

#: Where the noise of an episode within the trust region starts (``agent.noise.episode_start``).
ANCHORED_NOISE_START = "stationary"
#: The retraining's update: DDPG's, with the one critic an agent keeps. A TD3 agent's second
#: critic is not saved, so it would start afresh, and the smaller of the two targets is then that
#: of an untrained critic (the module's Decisions).
ONE_CRITIC = {
    "agent.twin_critics": False,
    "agent.target_policy_noise": 0.0,
    "agent.policy_delay": 1,
}
#: The most steps of a retraining episode (a truncation: its last target bootstraps).
EPISODE_STEPS = 60
#: Transitions collected before the first gradient step of a retraining.
WARM_START_STEPS = 10_000


def round_settings(
    plan: RoundPlan,
    overrides: dict[str, Any],
    tracking: TrackingSpec,
    polished: tuple[int, float],
) -> tuple[int, dict[str, Any], TrackingSpec]:
    """A round's agent steps, preset overrides and tracking: ``overrides`` (those of
    :func:`free_overrides`) and ``tracking``, or in the polish phase
    (:mod:`lyapunav.guided.schedule`) ``polished``'s steps and actor learn rate
    (:func:`~lyapunav.guided.schedule.polish_settings`) and its denser tracking."""
    if plan.phase != "polish":
        return overrides["training.max_total_steps"], overrides, tracking
    steps, learn_rate = polished
    overrides = {**overrides, "training.max_total_steps": steps, "actor.learn_rate": learn_rate}
    return steps, overrides, replace(tracking, every=polish_tracking(tracking.every))


def free_overrides(steps: int, overrides: dict[str, Any] | None) -> dict[str, Any]:
    """The preset overrides of a round's retraining run (:func:`retraining_overrides`, then the
    user's, then the round's budget), those of its free seeds."""
    return {
        **retraining_overrides(steps),
        **(overrides or {}),
        "training.max_total_steps": steps,
        "agent.anchor_weight": 0.0,
    }


def members_of(
    runs_plan: list[tuple[str, float, list[int]]], overrides: dict[str, Any] | None = None
) -> dict[int, dict[str, Any]]:
    """The seeds of a round's retraining that train within the trust region, and how: its
    weight, and the noise of each episode from :data:`ANCHORED_NOISE_START` (unless the user's
    ``overrides`` say where); run.json's members."""
    start = (overrides or {}).get("agent.noise.episode_start", ANCHORED_NOISE_START)
    return {
        number: {"agent.anchor_weight": weight, "agent.noise.episode_start": start}
        for _, weight, numbers in runs_plan
        if weight > 0
        for number in numbers
    }


def retraining_runs(first: int, plan: RoundPlan) -> list[tuple[str, float, list[int]]]:
    """The retraining runs of a round: (name, anchor weight, seeds), seeds ``first`` onwards. The
    first seeds retrain within the trust region around the best-stable agent, each at its weight
    of ``plan.anchor_weights`` (seeds in a row at one weight share a run), the others freely."""
    numbers = list(range(first, first + plan.seeds))
    runs: list[tuple[str, float, list[int]]] = []
    for number, weight in zip(numbers, plan.anchor_weights, strict=False):
        if runs and runs[-1][1] == weight:
            runs[-1][2].append(number)
        else:
            runs.append(("anchored", weight, [number]))
    free = numbers[len(plan.anchor_weights) :]
    return runs + ([("free", 0.0, free)] if free else [])


def retraining_overrides(steps: int, anchored: bool = False) -> dict[str, Any]:
    """The preset overrides of a retraining (the module's Decisions): the warm start is at most a
    fifth of the retraining's steps; DDPG's update with the agent's one critic (:data:`ONE_CRITIC`);
    within the trust region an episode's noise starts from the noise's stationary distribution
    (:data:`ANCHORED_NOISE_START`)."""
    overrides: dict[str, Any] = {
        "training.max_steps_per_episode": EPISODE_STEPS,
        "agent.warm_start_steps": min(WARM_START_STEPS, steps // 5),
        **ONE_CRITIC,
    }
    if anchored:
        overrides["agent.noise.episode_start"] = ANCHORED_NOISE_START
    return overrides

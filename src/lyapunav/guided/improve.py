"""Stability-guided training: alternate the Lyapunov analysis and focused retraining.

The paper suggests directing further training to the zones where the Lyapunov function does not
decrease (Sec. 4). :func:`improve` does it in rounds. Each round

1. analyzes the current agent on the judging grid (default the paper's, 0.1 m, n = 200; with
   ``headings``, the heading sweep: a position violates when it breaks Eq. 19 at some heading,
   and the navigation outcomes are over every (position, heading) start);
2. stops if it is *done*: stable, reaching the goal or exiting from ``goal_share`` (99%) of the
   feasible starts, and, when a counterexample search is asked for (by default with a sweep, over
   (x, y, theta), :func:`lyapunav.analysis.falsify.falsify`), with none found; or if the schedule
   (:mod:`lyapunav.guided.schedule`) stops: rounds in a row without improvement, the time budget,
   the most rounds;
3. otherwise retrains it (:func:`lyapunav.guided.runs.train_from`), a share of the episodes
   starting at the *focus starts* of that analysis (the starts that break Eq. 19 and the feasible
   starts that do not navigate, at their headings, and the counterexamples found),
   for ``steps`` agent steps per seed (fewer, at a tenth of the actor's learn rate and
   tracked ten times as often, in the schedule's polish phase), as many seeds as the schedule
   plans: a share of them (rounded up) within a trust region around the best-stable agent
   (``agent.anchor_weight``),
   the others freely, all in one run and one compiled program (the trust region's weight and
   the noise's episode start are data per seed: run.json's ``members``); every seed's stability
   is tracked every 20 episodes on the judging grid itself, screened (:data:`TRACK_EVERY`; with
   a sweep of K headings, at those headings, every 20 K / 2 episodes: K analyses a snapshot);
4. judges each seed's ``best-stable`` and ``last`` agent and keeps the best agent seen so far in
   the order of :mod:`lyapunav.guided.tracking` (one that meets the navigation objectives first,
   then the fewest violating starts, then the most goal-or-exit starts), the agent it started
   from included. The next round continues the best agent.

**Decisions (retraining, measured on the paper's map).** Episodes of the retraining are cut at 60
steps (:data:`~lyapunav.guided.retraining.EPISODE_STEPS`; 1,000 in Table 4, 250 in ``td3``), a
truncation whose target bootstraps, so the task learnt is the same: a navigating agent arrives in
about 80 steps and then hovers, while the starts it still fails from are collisions within a few
steps near the blocks (of 229 violating starts left after 4 rounds, 180 collided within 5 steps).
From a ``td3`` agent at
1,790 violating starts (goal 88.7%), 25,000 steps per agent and round, 17 minutes on one core:
250-step episodes (the earlier ``horizon + 50``) reached 1,240, 544, 328, 229, 125, 125, **105**;
60-step ones (snapshots every 20 episodes, about as many steps apart) 557, 139, 68, 44, 30, **23**
(goal 99.8%); 30-step ones **21**.
Learning waits for 10,000 transitions (``agent.warm_start_steps``; at most a fifth of the round's
steps), so that the trained critic is not first fitted to a few hundred transitions (from an agent
at 1,031 violating starts, one round of 2 x 50,000 steps gave 296 and 255 so). Both are overrides
of the agent's preset, which ``overrides`` can set otherwise. The retraining updates as DDPG does,
with one critic (:data:`~lyapunav.guided.retraining.ONE_CRITIC`), whatever the agent's preset: an
agent keeps one critic, so a TD3 agent's second critic starts afresh, and the target, the smaller of
the two, is then an untrained critic's. From ``td3`` agents (seeds 0 and 1 of
``benchmarks/guided_training.py``: 150,000 steps, 530 and 872 violating starts), the
schedule's coarse rounds with TD3's update reached 365 and 764 after one round and 342 and 704
after four, its free seeds falling to about 50% goal; with DDPG's, 180 and 464 after one round,
96 and 188 after two and three.

**Decisions (fine-tuning a good agent, measured on the paper's map).** From an agent with
133 violating starts (goal 98.8%), free retraining makes things worse at once: as soon as learning
starts, every tracked snapshot of 4 seeds had about 180 to 15,000 violating starts, also with the
actor's learn rate at 1e-5 and the noise at 0.1, and no candidate beat the start. The actor follows
the errors of a critic refitted to a fresh buffer. Hence the trust region, the actor's loss plus w
mean((pi(s) - pi_a(s))^2) with pi_a the best-stable snapshot so far (it moves when a snapshot
improves): with w = 100 (and the noise at 0.1) the same 4 seeds found 100, 123, 132 and 132 (w =
10: 122, 127, 143 and 280; w = 30, from the 100 agent: 97 at best). Exploration still matters
within the trust region: from an agent at 91, 2 anchored seeds per round reached 90 in 4 rounds
with the noise at 0.1, and 86, 81, 80 in 3 rounds with the preset's 0.5; with each episode's noise
starting from the noise's stationary distribution
(:data:`~lyapunav.guided.retraining.ANCHORED_NOISE_START`) rather than at 0, the first round reached
77. The OU noise otherwise needs tens of steps to spread out, and the collisions in the zones come
within the first few. A trust region around a poor agent learns too
slowly (a deliberately undertrained agent did not improve), so half of the seeds retrain freely,
with their preset's noise, and selection keeps whichever is better. With the noise at 0.1 for the
free seeds too, an agent at 2,965 violating starts only reached 2,167 in 3 rounds (202 in 4 with
free seeds at the preset's 0.5). The snapshots are judged on the judging grid itself: in a free
retraining of the 133 agent tracked on a 0.25 m grid (29 violating starts there), no tracked
snapshot beat the start. A snapshot's analysis on the 0.1 m grid costs about 1.1 s on one CPU
core; the tracking's screen skips those that cannot be better (:mod:`lyapunav.guided.screen`).

**What limits it: the actor's action encoding.** With the paper's tanh x pi actor the
hill climb stalled at 40 violating starts (from 133; weights 100, then 30), 37 of them first-step
collisions on the sides of the blocks away from the target. Such an actor must steer into every
island obstacle from some start at each clearance below one step (:mod:`lyapunav.networks`,
Action encoding), so only a grid that misses those starts can call it stable. With the
``direction`` preset the same loop reached 29 (seed 1 of ``benchmarks/guided_training.py``) and
then, with 4 seeds per round at weight 30, 15, 5 and 0 violating starts: a stable agent that
reaches the goal from 99.3% of the feasible starts (``agents/stable-direction``).

The result folder::

    <out>/round-<r>/analysis/       the analysis the round focused on (of the agent it continued)
    <out>/round-<r>/training/       the round's retraining run, its anchored and free seeds
                                    in one program (lyapunav.guided.runs; run.json members)
    <out>/round-<r>/candidates/<seed-k-kind>/    the candidates' analyses
    <out>/best/agent.*              the best agent, with the history in its metadata
    <out>/best/analysis/            its analysis on the judging grid
    <out>/improve.json              every round, every candidate, the choice and the wall times
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from lyapunav.agent import Agent, load_agent, save_agent
from lyapunav.analysis.conventions import DEFAULT_CONVENTIONS, Conventions
from lyapunav.analysis.grid import check_grid_workload
from lyapunav.analysis.options import AnalysisOptions, checked_grid_step
from lyapunav.errors import PresetError, located
from lyapunav.files import atomic_write, require_empty_folder, to_json
from lyapunav.guided.focus import DEFAULT_SHARE, capacity_for, check_share, focus_points
from lyapunav.guided.judging import (
    CANDIDATE_KINDS,
    DEFAULT_GOAL_SHARE,
    FALSIFY_BUDGET,
    Judged,
    Judging,
    Log,
    checked_budget,
    checked_sweep,
    line,
)
from lyapunav.guided.retraining import (
    free_overrides,
    members_of,
    retraining_overrides,
    retraining_runs,
    round_settings,
)
from lyapunav.guided.runs import train_from
from lyapunav.guided.schedule import (
    FIRST_CENTRE,
    Schedule,
    check_count,
    next_centre,
    polish_settings,
)
from lyapunav.guided.tracking import TrackingSpec
from lyapunav.scenario import Scenario
from lyapunav.training.launch import check_memory, check_networks_fit
from lyapunav.training.presets import Preset
from lyapunav.trajectories import checked_horizon

FORMAT = "lyapunav-improve"
FORMAT_VERSION = 4  # 4: a round's steps, actor learn rate and tracking (the polish phase)
#: The most rounds without a time budget (the schedule usually stops before: see
#: :mod:`lyapunav.guided.schedule`); with ``minutes`` and no ``rounds``, the budget alone caps them.
DEFAULT_ROUNDS = 10
#: Agent steps per agent and round (50,000 left 60 and 85 violating starts where this left 7, 74).
DEFAULT_STEPS = 25_000
#: Episodes between tracked (screened) snapshots of a retraining (<= 1,200 steps at 60 per episode).
TRACK_EVERY = 20
#: What improve.py exports of the judging (lyapunav.guided.judging), for its callers.
__all__ = [
    "CANDIDATE_KINDS",
    "DEFAULT_GOAL_SHARE",
    "FALSIFY_BUDGET",
    "ImproveResult",
    "Judged",
    "Judging",
    "improve",
]


@dataclass(frozen=True)
class ImproveResult:
    """What :func:`improve` reached, and why it stopped."""

    folder: Path
    best: Judged
    rounds: list[dict[str, Any]]
    elapsed_s: float
    stop: str = ""

    @property
    def agent_dir(self) -> Path:
        return self.folder / "best"


def most_rounds(rounds: int | None, minutes: float | None) -> int | None:
    """The most rounds: ``rounds`` if given, else :data:`DEFAULT_ROUNDS` without a time budget
    and none (the budget caps them) with one."""
    if rounds is not None:
        return rounds
    return DEFAULT_ROUNDS if minutes is None else None


def _check(rounds: int | None, steps: int, seed: int, schedule: Schedule, goal_share: Any) -> None:
    check_count("--rounds", rounds)
    check_count("--steps", steps)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise PresetError(located("--seed", None, f"must be a whole number >= 0 (got {seed!r})"))
    if seed >= 2**32:
        raise PresetError(located("--seed", None, f"must be below 2**32 (got {seed:,})"))
    if rounds is None:  # checked before each round
        return
    last = seed + (rounds + 1) * schedule.most_seeds - 1  # the last seed a round could train
    if last >= 2**32:
        problem = f"round {rounds} could train seed {last:,}, beyond 2**32 - 1"
        raise PresetError(located("--seed", None, problem))
    if isinstance(goal_share, bool) or not isinstance(goal_share, int | float):
        raise PresetError(located("--goal-share", None, f"must be a number (got {goal_share!r})"))
    if not 0 < goal_share <= 1:
        problem = f"must be a share in (0, 1] (got {goal_share!r})"
        raise PresetError(located("--goal-share", None, problem))


def checked_judging(
    grid_step: Any, horizon: Any, scenario: Scenario | None = None, headings: int = 1
) -> tuple[float, int]:
    """``--grid-step`` and ``--horizon`` of the judging analysis, named so in the messages; with
    the scenario, also against its area and the limits of the analysis (at ``headings``)."""
    step = checked_grid_step(grid_step, scenario, "--grid-step")
    horizon = checked_horizon(horizon, "--horizon")
    if scenario is not None:
        check_grid_workload(scenario, step, headings, horizon, name="--grid-step")
    return step, horizon


def _check_tracking(tracking: TrackingSpec, scenario: Scenario) -> None:
    """The tracking analysis must run on the agent's map, within the limits of the analysis."""
    if tracking.enabled:
        step = checked_grid_step(tracking.grid_step, scenario, "--track-grid-step")
        check_grid_workload(scenario, step, 1, tracking.horizon, name="--track-grid-step")


def _check_retraining(
    agent: Agent, overrides: dict[str, Any], source: str, schedule: Schedule
) -> Preset:
    """The retraining's preset (the agent's, with the overrides), which must resolve before a
    file is written, since the first retraining starts only after the first analysis is saved."""
    if "preset" not in agent.metadata:
        raise PresetError(located(source, "preset", "has no training preset to retrain with"))
    preset = Preset.from_dict(agent.metadata["preset"], source=f"{source}: preset")
    preset = preset.with_overrides(overrides)
    check_networks_fit(agent, preset, source)
    check_memory(schedule.most_seeds, preset)
    return preset


def improve(
    agent: Agent | str | Path,
    *,
    out: str | Path,
    rounds: int | None = None,
    steps: int = DEFAULT_STEPS,
    focus_share: float = DEFAULT_SHARE,
    seeds: int | None = None,
    seed: int = 0,
    grid_step: float = 0.1,
    horizon: int = 200,
    conventions: Conventions = DEFAULT_CONVENTIONS,
    overrides: dict[str, Any] | None = None,
    anchor_weight: float | None = None,
    anchored_share: float | None = None,
    patience: int | None = None,
    minutes: float | None = None,
    goal_share: float = DEFAULT_GOAL_SHARE,
    headings: int | Sequence[float] | None = None,
    counterexamples: int | None = None,
    tracking: TrackingSpec | None = None,
    progress: Callable | None = None,
    log: Log | None = None,
) -> ImproveResult:
    """Alternate analysis and focused retraining until the agent is done (stable, reaching the
    goal or exiting from ``goal_share`` of the feasible starts, and, when searched, without
    counterexamples), or the schedule stops; keep the best agent (see the module docstring).

    ``steps``: agent steps per seed and round; ``seeds``, ``anchor_weight`` (the trust region,
    0: every seed free) and ``anchored_share``: fixed for every round when given, else scheduled
    round by round (:mod:`lyapunav.guided.schedule`), as are the stops: ``patience`` rounds
    without improvement (default 3, none with ``minutes``), a budget of ``minutes``, at most
    ``rounds`` rounds (default :data:`DEFAULT_ROUNDS`, or none but the budget with ``minutes``).
    Round r's seeds follow those of the rounds before it, from ``seed`` + the first round's count.
    ``overrides``: preset keys for the retraining (the agent's own preset otherwise);
    ``grid_step``, ``horizon``, ``conventions`` (``strict`` or ``paper``, SPEC.md) and
    ``headings`` (a heading sweep: a count K or a list): the judging analysis; the stability
    tracked during the retraining stays ``strict``, at the judging headings, screened.
    ``counterexamples``: the budget of the counterexample search (:func:`lyapunav.falsify`, over
    the heading too with a sweep) that an agent must also pass to be done; default
    :data:`FALSIFY_BUDGET` with a sweep, else 0 (no search).
    """
    began = time.perf_counter()
    schedule = Schedule(seeds, anchor_weight, anchored_share, patience, minutes)
    rounds = most_rounds(rounds, minutes)
    _check(rounds, steps, seed, schedule, goal_share)
    if "agent.anchor_weight" in (overrides or {}):
        problem = "is set by --anchor-weight or the schedule (the free seeds have none)"
        raise PresetError(located("--set agent.anchor_weight", None, problem))
    check_share(focus_share)
    grid_step, horizon = checked_judging(grid_step, horizon)
    judging = Judging(
        grid_step,
        horizon,
        AnalysisOptions(conventions=conventions).conventions,
        checked_sweep(headings),
        checked_budget(counterexamples, headings),
    )
    if tracking is None:  # on the judging grid (less often with a sweep)
        every = TRACK_EVERY * max(1, judging.heading_count // 2)
        tracking = TrackingSpec(every, grid_step, horizon)
    tracking = replace(tracking, headings=judging.headings, screen=True)  # exact: always on
    out = Path(out)
    require_empty_folder(out, PresetError, "already exists and is not empty")
    start = agent if isinstance(agent, Agent) else load_agent(agent)
    checked_judging(grid_step, horizon, start.scenario, judging.heading_count)
    _check_tracking(tracking, start.scenario)
    source = str(start.path / "agent.json") if start.path else "the agent"
    anchored = members_of([("anchored", 1.0, [0])], overrides)[0]  # the seeds within it
    retraining = _check_retraining(
        start, {**free_overrides(steps, overrides), **anchored}, source, schedule
    )
    warm_start, learn_rate = retraining.agent.warm_start_steps, retraining.actor.learn_rate
    polished = polish_settings(steps, warm_start, learn_rate)
    say = log or (lambda message: None)
    best = judging.judge("start", start, out / "round-1" / "analysis")
    say(line(best))
    history: list[dict[str, Any]] = []
    capacity = 1  # the focus never shrinks, so that later rounds reuse the compiled trainers
    stalled, next_seed, centre, polishing = 0, seed, FIRST_CENTRE, False
    stop = f"the most rounds ({rounds})"  # unless the loop breaks
    for round_number in itertools.count(1) if rounds is None else range(1, rounds + 1):
        folder = out / f"round-{round_number}"
        if round_number > 1:
            best.analysis.save(folder / "analysis")  # the analysis this round focuses on
        best = judging.searched(best, say)
        if best.done(goal_share):
            stop = f"{best.name} is done"
            say(f"round {round_number}: {best.name} is stable and navigates; done")
            break
        plan = schedule.plan(best.metrics, stalled, centre, polishing)
        expected = schedule.next_round_s(history, plan)
        reason = schedule.stop_reason(stalled, time.perf_counter() - began, expected)
        if reason is None and next_seed + 2 * schedule.most_seeds > 2**32:
            reason = f"the next round's seeds would pass 2**32 - 1 (from {next_seed:,})"
        if reason is not None:
            stop = reason
            say(f"round {round_number}: stopped: {reason}")
            break
        started = time.perf_counter()
        if round_number == 1:  # with a fixed count, round r retrains seeds seed + r * seeds...
            next_seed = seed + plan.seeds
        runs_plan = retraining_runs(next_seed, plan)
        next_seed += plan.seeds
        extra = best.counterexamples if best.found_counterexamples else None
        focus_starts = int(focus_points(best.analysis, extra).shape[0])
        capacity = max(capacity, capacity_for(focus_starts))
        round_steps, round_overrides, round_tracking = round_settings(
            plan, free_overrides(steps, overrides), tracking, polished
        )
        retrained = train_from(
            best.agent,
            out=folder / "training",
            focus=best.analysis,
            focus_share=focus_share,
            focus_capacity=capacity,
            focus_extra=extra,
            overrides=round_overrides,
            seeds=[number for _, _, numbers in runs_plan for number in numbers],
            tracking=round_tracking,
            members=members_of(runs_plan, overrides),
            tensorboard=False,
            progress=progress,
        )
        trained = time.perf_counter() - started
        candidates = judging.candidates([retrained], f"round-{round_number}", folder)
        chosen = best
        for candidate in candidates:
            say(line(candidate))
            if candidate.better_than(chosen):
                chosen = candidate
        stalled = 0 if chosen is not best else stalled + 1
        polishing = schedule.polishes_after(plan, chosen is not best)
        centre = next_centre(centre, runs_plan, None if chosen is best else chosen.seed)
        round_s = time.perf_counter() - started
        history.append(
            {
                "round": round_number,
                "continued": best.name,
                "plan": plan.to_dict(),
                "steps": round_steps,
                "actor_learn_rate": round_overrides.get("actor.learn_rate", learn_rate),
                "track_every": round_tracking.every,
                "focus_starts": focus_starts,
                "counterexample_starts": 0 if extra is None else int(extra.shape[0]),
                "runs": [
                    {"name": name, "anchor_weight": weight, "seeds": numbers}
                    for name, weight, numbers in runs_plan
                ],
                "candidates": [candidate.to_dict() for candidate in candidates],
                "best": chosen.name,
                "improved": chosen is not best,
                "training_s": trained,
                "round_s": round_s,
            }
        )
        best = chosen
        say(f"round {round_number}: best so far {best.name}")
    else:
        best = judging.searched(best, say)
    elapsed = time.perf_counter() - began
    settings = {
        "rounds": rounds,
        "steps_per_round": steps,
        "focus_share": focus_share,
        "seed": seed,
        "schedule": schedule.to_dict(),
        "goal_share": goal_share,
        "overrides": {**retraining_overrides(steps), **(overrides or {})},
        "anchored_overrides": {
            **retraining_overrides(steps, anchored=True),
            **(overrides or {}),
        },
        "tracking": tracking.to_dict(),
    }
    _save(out, best, history, elapsed, settings, judging, stop, goal_share)
    return ImproveResult(out, best, history, elapsed, stop)


def _save(
    out: Path,
    best: Judged,
    history: list[dict[str, Any]],
    elapsed: float,
    settings: dict[str, Any],
    judging: Judging,
    stop: str,
    goal_share: float,
) -> None:
    metadata = {
        key: value
        for key, value in best.agent.metadata.items()
        if key not in ("format", "format_version", "weights", "networks", "versions", "created")
    }
    metadata.update(
        {
            "scenario": best.agent.scenario,
            "networks": best.agent.networks,
            "kind": "improved",
            "improved_from": best.name,
            "judging": {**best.to_dict(), "grid_step": best.analysis.parameters["grid_step"]},
        }
    )
    save_agent(out / "best", best.agent.actor_params, best.agent.critic_params, metadata)
    best.analysis.save(out / "best" / "analysis")
    document = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "settings": settings,
        "judging": judging.to_dict(),
        "rounds": history,
        "best": best.to_dict(),
        "stable": best.analysis.stable,
        "navigates": best.navigates,
        "done": best.done(goal_share),
        "stop": stop,
        "elapsed_s": elapsed,
    }
    atomic_write(out / "improve.json", to_json(document))

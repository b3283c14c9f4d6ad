"""What each round of :func:`lyapunav.guided.improve.improve` retrains, from what it measured.

With only ``lyapunav improve AGENT --out DIR`` the rounds are scheduled from the best agent's
judging analysis and from whether the previous rounds improved it: how many agents a round
retrains, which share of them within the trust region around the best-stable agent, with which
weight, and when to stop. An option given explicitly (``seeds``, ``anchor_weight``,
``anchored_share``) holds for every round instead.

**Decisions (schedule).** From the measurements of :mod:`lyapunav.guided.improve`'s Decisions
and the hand-made chain that made ``agents/stable-direction``:

- *coarse*, while the best agent does not meet the navigation objectives: 2 agents, the first
  within the trust region at weight 100, the other free (a trust region around a poor agent
  learns too slowly; a free retraining of a good agent makes it worse at once);
- *refine*, once it meets them: 4 agents, all within the trust region, each at its own weight
  (:func:`refine_weights`), a portfolio: selection keeps whichever trust region worked. The
  first refine round's are 30, 100, 300 and 100 again (:data:`REFINE_WEIGHTS`); a round that
  improved the best agent centres the next portfolio on the weight of the agent that did
  (:func:`next_centre`: at 300, the weights 100, 300, 1000, 300; rungs of
  :data:`WEIGHT_LADDER`). The best agent needs smaller steps as it nears stable: in the 6 runs
  of the benchmark on seeds 0-5 with the fixed portfolio, the first three improving rounds of
  each run took their best agent from 30 or 100 in 17 of 18, the later ones from 300 (the
  largest) in 11 of 16; from two of their agents stalled at 2 and 3 violating starts, a
  portfolio of 100, 300, 1000 and 300 reached 0 and 1 in 8 minutes (improving agents at 1000
  twice, 300 twice, 100 once). With this and no patience stop under a budget, the benchmark's
  8 seeds ended stable on 2 (0 and 2; before, 1 of 8) and at 1 to 10 violating starts on the others
  (before, 2 to 28); with ``td3``'s agents ignoring the heading, on 6 of 8. The hand-made chain went
  from 29 violating starts to 15, 5 and 0 at 30, where 100 and 10 stalled; but from a ``td3`` agent
  (seed 0, 1,790 violating starts, 25,000 steps per agent and round, 250-step episodes, 17 minutes
  on one core) 4 agents at 10, 30, 100 and 300 reached 80 where 4 at 30 reached 105, the best agent
  of a round came from 100 three times, 300 twice, 30 once and 10 never (its agents were the worst
  of every round); with the 60-step episodes, from seed 1 (977), 30, 100, 300, 100 made it stable in
  4 rounds where 4 at 30 stood at 28 after 5. An earlier
  rule refined only from 1% of violating starts down: from a navigating ``td3`` agent at 702
  violating starts (goal 95.7%, seed 1 of ``lyapunav reproduce``), its 10 coarse rounds reached
  219 and stalled there, and their free seed was never the best (its goal share 3-90%, against
  95-99% for the anchored one), so half of each round was lost; refining reached 4;
- *polish*, after a refine round that did not improve the best agent: the refine portfolio,
  with the actor's learn rate at a tenth of the retraining's (:data:`POLISH_LEARN_RATE`; ``td3``:
  1e-5), rounds of the warm start and :data:`POLISH_LEARNING_STEPS` learning steps, tracked ten
  times as often (:data:`POLISH_TRACKING`). A navigating agent's rounds keep the phase of a round
  that improved it and switch between refine and polish after one that did not
  (:meth:`Schedule.polishes_after`). Near stable, the first learning steps of a retraining make
  the best agent worse. In the 8 runs of ``benchmarks/guided_training.py`` with refine rounds
  alone, 3 stalled, at 1, 2 and 9 violating starts, for 13, 9 and 20 rounds in a row; no tracked
  snapshot of those rounds was better than the agent (those analyzed in full, the screen's
  survivors, broke Eq. 19 at 13, 20 and 35 starts in the median within the first 1,200 learning
  steps), and the last improvements of the other runs came within the first 16-1,050 learning
  steps of their round. From the stalled agents, at 1e-5: 9 violating starts fell to 7, 6, 3, 2
  and 1 in 17 polish rounds (7 minutes; at 25,000 steps a round, to 2 in 9 rounds, every
  improvement within the first 1,056 learning steps), 1 to 0 in one round, and the third stayed
  at 1; the same short, densely tracked rounds at 1e-4 improved neither of two in 4 rounds. Kept
  on for good once entered, polishing made seeds 0 and 6 stable (in 5 and 7 rounds), but held
  seed 4 at 23 violating starts for 37 rounds, where refine rounds alone had reached 1: polish
  steps are too small far from stable, hence the switch. With it, seed 4 reached 1 again (in 14
  rounds, against 23) and seed 7 ended at 7, so 6 of 8 seeds ended stable (5 of 8 before);
- a coarse round that did not improve the best agent moves the weight to the next of
  :data:`COARSE_WEIGHTS` (its stall count, modulo), so that a stalled search tries the other
  trust region before it stops;
- stop when the best agent is done (stable, and reaching the goal or exiting from ``goal_share``
  of the feasible starts), after ``patience`` rounds in a row that did not improve it (without
  a time budget; with one, only if given: from an agent stalled at 2 violating starts, 1 after
  a round, then 5 rounds in a row without improvement and the next a stable agent, a minute a
  round), when
  the next round would not fit in the time budget, or after ``rounds`` rounds. The next round's time
  is estimated from the last two rounds that trained as many agents (:func:`expected_round_s`):
  the first round also compiles the programs, and the tracking's screen shortens the later ones
  (from seed 1 of ``benchmarks/guided_training.py``: 205, 149, 138, 106, 81, 79, 67 and 58 s),
  so the longest round so far, the earlier estimate, stopped that run with 162 s left.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

from lyapunav.errors import PresetError, located
from lyapunav.guided.tracking import StabilityMetrics, required_navigating

#: The weights the coarse phase's anchored agent tries, in order, as its rounds stall.
COARSE_WEIGHTS = (100.0, 30.0)
#: The weights a refine round's portfolio is drawn from, and the one its first round centres on.
WEIGHT_LADDER = (30.0, 100.0, 300.0, 1000.0, 3000.0)
FIRST_CENTRE = 100.0
#: Agents per round, and the share of them within the trust region, per phase.
PHASE_SEEDS = {"coarse": 2, "refine": 4, "polish": 4}
PHASE_ANCHORED_SHARE = {"coarse": 0.5, "refine": 1.0, "polish": 1.0}
#: The polish phase: the actor's learn rate, as a factor of the retraining's; the learning steps
#: of a round after its warm start; how many times as often the stability is tracked.
POLISH_LEARN_RATE = 0.1
POLISH_LEARNING_STEPS = 5_000
POLISH_TRACKING = 10
#: Rounds in a row without improvement after which the schedule stops, without a time budget
#: (with one, the budget decides: the module's Decisions).
DEFAULT_PATIENCE = 3


def refine_weights(centre: float) -> tuple[float, ...]:
    """A refine round's weights, one per anchored agent (cycled over more agents): the rung of
    :data:`WEIGHT_LADDER` nearest ``centre`` (one rung from either end at most), the rungs below
    and above it, and it again; a portfolio, so that selection keeps what worked."""
    rungs = len(WEIGHT_LADDER)
    index = min(range(rungs), key=lambda rung: abs(math.log(WEIGHT_LADDER[rung] / centre)))
    low, middle, high = WEIGHT_LADDER[min(max(index, 1), rungs - 2) - 1 :][:3]
    return (low, middle, high, middle)


#: The first refine round's portfolio.
REFINE_WEIGHTS = refine_weights(FIRST_CENTRE)


def next_centre(
    centre: float, runs: Sequence[tuple[str, float, Sequence[int]]], winner: int | None
) -> float:
    """The weight the next refine portfolio centres on: that of the retraining seed ``winner``
    whose agent became the best (its run of ``runs``: name, weight, seeds), if it trained within
    the trust region; else ``centre`` (no improvement, or a free seed's)."""
    weights = [weight for _, weight, seeds in runs if winner in seeds and weight > 0]
    return weights[0] if weights else centre


@dataclass(frozen=True)
class RoundPlan:
    """What one round retrains: ``seeds`` agents, the first ``len(anchor_weights)`` of them within
    the trust region, each at its weight, the others free."""

    phase: str  # "coarse", "refine" or "polish" (the schedule's phases)
    seeds: int
    anchor_weights: tuple[float, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            "phase": self.phase,
            "seeds": self.seeds,
            "anchor_weights": list(self.anchor_weights),
        }


@dataclass(frozen=True)
class Schedule:
    """The schedule of the rounds; a field that is not None is fixed for every round."""

    seeds: int | None = None
    anchor_weight: float | None = None
    anchored_share: float | None = None
    patience: int | None = None  # None: DEFAULT_PATIENCE without minutes, none with them
    minutes: float | None = None

    def __post_init__(self) -> None:
        check_count("--seeds", self.seeds)
        check_count("--patience", self.patience)
        if self.anchor_weight is not None:
            _check_number("--anchor-weight", self.anchor_weight)
            if not 0 <= self.anchor_weight < math.inf:
                problem = f"must be 0 (off) or a finite weight (got {self.anchor_weight!r})"
                raise PresetError(located("--anchor-weight", None, problem))
        if self.anchored_share is not None:
            _check_number("--anchored-share", self.anchored_share)
            if not 0 <= self.anchored_share <= 1:
                problem = f"must be between 0 and 1 (got {self.anchored_share!r})"
                raise PresetError(located("--anchored-share", None, problem))
        if self.minutes is not None:
            _check_number("--minutes", self.minutes)
            if not 0 < self.minutes < math.inf:
                problem = f"must be a positive number of minutes (got {self.minutes!r})"
                raise PresetError(located("--minutes", None, problem))

    @property
    def most_seeds(self) -> int:
        """The most agents a round can retrain (for the memory check before the first round)."""
        return self.seeds if self.seeds is not None else max(PHASE_SEEDS.values())

    @property
    def stall_limit(self) -> int | None:
        """Rounds in a row without improvement that stop the rounds (None: never)."""
        if self.patience is not None:
            return self.patience
        return DEFAULT_PATIENCE if self.minutes is None else None

    def plan(
        self,
        best: StabilityMetrics,
        stalled: int,
        centre: float = FIRST_CENTRE,
        polishing: bool = False,
    ) -> RoundPlan:
        """The next round's plan for the best agent so far, after ``stalled`` rounds in a row
        that did not improve it, a refine portfolio centred on ``centre``, polished once
        ``polishing`` (the module's Decisions)."""
        phase = phase_of(best)
        phase = "polish" if phase == "refine" and polishing else phase
        seeds = self.seeds if self.seeds is not None else PHASE_SEEDS[phase]
        share = self.anchored_share
        share = PHASE_ANCHORED_SHARE[phase] if share is None else share
        anchored = math.ceil(seeds * share)
        if self.anchor_weight is not None:
            weights = (self.anchor_weight,) * anchored if self.anchor_weight > 0 else ()
        elif phase == "coarse":
            weights = (COARSE_WEIGHTS[stalled % len(COARSE_WEIGHTS)],) * anchored
        else:
            portfolio = refine_weights(centre)
            weights = tuple(portfolio[index % len(portfolio)] for index in range(anchored))
        return RoundPlan(phase, seeds, weights)

    @staticmethod
    def polishes_after(plan: RoundPlan, improved: bool) -> bool:
        """Whether the round after one of ``plan`` polishes: a navigating agent's rounds keep the
        phase of a round that improved it and switch between refine and polish after one that
        did not (the module's Decisions)."""
        return plan.phase != "coarse" and (plan.phase == "polish") == improved

    def stop_reason(self, stalled: int, elapsed_s: float, next_round_s: float) -> str | None:
        """Why the rounds stop before the next one (None: go on): the patience or the time
        (``next_round_s``: the next round's expected time, :func:`expected_round_s`)."""
        if self.stall_limit is not None and stalled >= self.stall_limit:
            return f"{stalled} rounds in a row without improvement"
        if self.minutes is not None and elapsed_s + next_round_s > 60 * self.minutes:
            return f"the next round would end after the {round(self.minutes, 1):g} minutes"
        return None

    def next_round_s(self, history: Sequence[Mapping[str, Any]], plan: RoundPlan) -> float:
        """The next round's expected time (:func:`expected_round_s`)."""
        return expected_round_s(history, plan.seeds, plan.phase == "polish")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def expected_round_s(
    history: Sequence[Mapping[str, Any]], seeds: int, polish: bool = False
) -> float:
    """The expected time of a round of ``seeds`` agents (a ``polish`` round: the phase's shorter
    rounds) after the rounds of ``history`` (improve.json's entries): the longer of the last two
    alike, else the longest round (0 before any)."""
    alike = [
        float(entry["round_s"])
        for entry in history
        if entry["plan"]["seeds"] == seeds and (entry["plan"]["phase"] == "polish") == polish
    ]
    if alike:
        return max(alike[-2:])
    return max((float(entry["round_s"]) for entry in history), default=0.0)


def polish_settings(steps: int, warm_start_steps: int, learn_rate: float) -> tuple[int, float]:
    """A polish round's agent steps (the warm start and :data:`POLISH_LEARNING_STEPS`, at most
    the other rounds' ``steps``) and its actor's learn rate (:data:`POLISH_LEARN_RATE` of the
    retraining's ``learn_rate``)."""
    return min(steps, warm_start_steps + POLISH_LEARNING_STEPS), learn_rate * POLISH_LEARN_RATE


def polish_tracking(every: int) -> int:
    """The polish rounds' tracking interval for the other rounds' ``every`` episodes (0: off)."""
    return max(1, every // POLISH_TRACKING) if every > 0 else 0


def phase_of(best: StabilityMetrics) -> str:
    """``refine`` for an agent that meets the navigation objectives, else ``coarse``."""
    navigates = best.feasible > 0 and best.navigating >= required_navigating(best.feasible)
    return "refine" if navigates else "coarse"


def _check_number(option: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise PresetError(located(option, None, f"must be a number (got {value!r})"))


def check_count(option: str, value: Any) -> None:
    """A count option (None: not given) must be a whole number of at least 1."""
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise PresetError(located(option, None, f"must be at least 1 (got {value!r})"))

"""Counterexample search: starts between the grid points that break Eq. 19.

The grid of Sec. 2.3 checks the decrease condition at finitely many starts. This module searches
the continuous start space (x, y, theta) for the largest Lyapunov increment Delta_n L, and returns
the feasible starts off the target peak where Delta_n L >= 0: concrete counterexamples, with
their trajectories.

The search, all of it batched through the compiled closed loop of :mod:`lyapunav.rollout`:

1. *random starts*: a share of the budget drawn uniformly over the area (and the headings);
2. *CMA-ES* (the well-kept ``cma`` package), one run from each of the most promising seeds:
   the worst cells of a grid analysis, if given, and the best random starts. The runs advance in
   lock-step, and each generation of all runs is one batched evaluation.

Starts in the target peak (L <= 0) are not counterexamples, nor, under the ``strict``
conventions, infeasible starts (in collision or outside the area, decided exactly); the optimizer
sees them as far below any counted value. Under ``paper`` the rollouts run all n steps and the
infeasible starts are counted (:mod:`lyapunav.analysis.conventions`). A start at which Delta_n L is
undefined (a NaN of the critic) breaks Eq. 19 and is the worst counterexample.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any, Protocol

import cma
import numpy as np

from lyapunav import dynamics
from lyapunav.analysis.classify import classify, lyapunov_function, lyapunov_increment
from lyapunav.analysis.conventions import Conventions, freezes
from lyapunav.analysis.evaluate import check_critic, evaluate_starts
from lyapunav.policies import check_actions, compiled
from lyapunav.rollout import OUTCOMES, outcome_codes
from lyapunav.scenario import Scenario
from lyapunav.trajectories import Trajectories, simulate


class GridAnalysis(Protocol):
    """What the search reads from a grid analysis
    (:class:`lyapunav.analysis.result.LyapunovAnalysis`) to seed itself from the worst grid
    cells and to report only starts off the grid; the search needs no more of it, so it does
    not depend on the module that builds it."""

    x: np.ndarray
    y: np.ndarray

    @property
    def lyapunov_increment(self) -> np.ndarray: ...

    @property
    def counted(self) -> np.ndarray: ...

    @property
    def start_heading(self) -> np.ndarray: ...

    @property
    def grid_headings(self) -> np.ndarray: ...


#: The objective of an infeasible or peak start, below any Delta L of a feasible one.
_EXCLUDED = -1e9
#: The objective of a start where Delta L or L is undefined (NaN): the worst violation.
_UNDEFINED = 1e30
#: Share of the budget spent on uniform random starts.
RANDOM_SHARE = 0.5
#: CMA-ES population per run and number of runs advanced together.
POPULATION = 16
RUNS = 8


@dataclass(frozen=True)
class Counterexample:
    """A start that breaks Eq. 19: L > 0 and Delta_n L >= 0."""

    start: tuple[float, float, float]
    lyapunov: float
    lyapunov_increment: float
    outcome: str
    end_step: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "start": list(self.start),
            "L": self.lyapunov,
            "Delta L": self.lyapunov_increment,
            "outcome": self.outcome,
            "end_step": self.end_step,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Counterexample:
        start = tuple(float(value) for value in data["start"])
        if len(start) != 3:
            raise ValueError(f"start must be (x, y, theta), got {data['start']!r}")
        if data["outcome"] not in OUTCOMES:
            raise ValueError(f"unknown outcome {data['outcome']!r}")
        return cls(
            start=start,
            lyapunov=_float(data["L"]),
            lyapunov_increment=_float(data["Delta L"]),
            outcome=data["outcome"],
            end_step=int(data["end_step"]),
        )


def _float(value) -> float:
    """A JSON number (null stands for a NaN or an infinity, as analysis.json writes them)."""
    return math.nan if value is None else float(value)


@dataclass(frozen=True, eq=False)
class Falsification:
    """The result of :func:`falsify`."""

    counterexamples: list[Counterexample]
    evaluated: int
    best_increment: float
    best_start: tuple[float, float, float]
    parameters: dict[str, Any]
    trajectories: Trajectories | None = field(default=None, repr=False)

    @property
    def found(self) -> bool:
        return bool(self.counterexamples)

    def statement(self) -> str:
        horizon = self.parameters["horizon"]
        if not self.found and self.best_increment <= _EXCLUDED:
            return (
                f"No counterexample among {self.evaluated:,} searched starts: none of them is "
                "feasible and off the target peak."
            )
        if not self.found:
            return (
                f"No counterexample among {self.evaluated:,} searched starts: the largest "
                f"Delta L found is {self.best_increment:.6g} < 0 at n = {horizon}."
            )
        worst = self.counterexamples[0]
        x, y, theta = worst.start
        return (
            f"{len(self.counterexamples)} counterexample(s) to Eq. 19 at n = {horizon} among "
            f"{self.evaluated:,} searched starts; the worst: Delta L = "
            f"{worst.lyapunov_increment:.6g} from (x, y, theta) = ({x:.4f}, {y:.4f}, "
            f"{theta:.4f}), outcome {worst.outcome}."
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "parameters": self.parameters,
            "evaluated": self.evaluated,
            "found": len(self.counterexamples),
            "best_increment": self.best_increment,
            "best_start": list(self.best_start),
            "counterexamples": [c.to_dict() for c in self.counterexamples],
            "statement": self.statement(),
        }

    @classmethod
    def from_dict(
        cls, data: dict[str, Any], trajectories: Trajectories | None = None
    ) -> Falsification:
        """The inverse of :meth:`to_dict` (the trajectories are kept apart, in arrays)."""
        counterexamples = [Counterexample.from_dict(item) for item in data["counterexamples"]]
        if trajectories is not None and trajectories.states.shape[0] != len(counterexamples):
            raise ValueError(
                f"{trajectories.states.shape[0]} trajectories for {len(counterexamples)} "
                "counterexamples"
            )
        parameters = data["parameters"]
        if not isinstance(parameters, dict) or "horizon" not in parameters:
            raise ValueError("parameters.horizon is missing")
        return cls(
            counterexamples=counterexamples,
            evaluated=int(data["evaluated"]),
            best_increment=_float(data["best_increment"]),
            best_start=tuple(float(value) for value in data["best_start"]),
            parameters=parameters,
            trajectories=trajectories,
        )


class _Evaluator:
    """Delta_n L, L and outcome of batches of starts, through one compiled program."""

    def __init__(self, runner, scenario: Scenario, horizon: int, max_reward: float, batch: int):
        self.runner, self.scenario, self.horizon = runner, scenario, horizon
        self.max_reward, self.batch, self.evaluated = max_reward, batch, 0
        self.critic = False
        self.conventions: Conventions = "strict"

    def __call__(self, starts: np.ndarray) -> dict[str, np.ndarray]:
        starts = np.asarray(starts, np.float32)
        out = evaluate_starts(
            self.runner,
            self.scenario,
            starts,
            self.horizon,
            self.critic,
            self.batch,
            progress=False,
            conventions=self.conventions,
        )
        self.evaluated += starts.shape[0]
        lyapunov = lyapunov_function(self.max_reward, out["value_start"])
        increment = lyapunov_increment(out["value_start"], out["value_end"])
        masks = classify(out["infeasible"], lyapunov, increment, self.conventions)
        undefined = np.isnan(increment) | np.isnan(lyapunov)
        objective = np.where(undefined, _UNDEFINED, increment)
        return {
            "starts": starts,
            "lyapunov": lyapunov,
            "increment": increment,
            "objective": np.where(masks.counted, objective, _EXCLUDED),
            "violating": masks.violating,
            "outcome": outcome_codes(out["termination"], out["reached_goal"]),
            "end_step": out["end_step"],
        }


def _bounds(scenario: Scenario, theta: float | None) -> tuple[np.ndarray, np.ndarray]:
    x_min, x_max, y_min, y_max = scenario.area
    if theta is None:
        return np.array([x_min, y_min, -math.pi]), np.array([x_max, y_max, math.pi])
    return np.array([x_min, y_min, theta]), np.array([x_max, y_max, theta])


def _seeds_from_grid(analysis: GridAnalysis, count: int) -> np.ndarray:
    """The counted grid starts with the largest Delta L, as (x, y, theta) at the heading of the
    grid start (with a heading sweep, the worst heading of the position)."""
    increment = np.where(np.isnan(analysis.lyapunov_increment), np.inf, analysis.lyapunov_increment)
    values = np.where(analysis.counted, increment, -np.inf)
    flat = np.argsort(-values.ravel(), kind="stable")[:count]
    flat = flat[np.isfinite(values.ravel()[flat]) | np.isposinf(values.ravel()[flat])]
    rows, columns = np.unravel_index(flat, values.shape)
    # a heading sweep's headings lie in [theta0, theta0 + 2 pi); the search's in [-pi, pi]
    theta = np.asarray(dynamics.wrap_angle(analysis.start_heading[rows, columns]), np.float64)
    return np.stack([analysis.x[columns], analysis.y[rows], theta], axis=-1)


def _cma_runs(evaluate, seeds, sigma, low, high, budget, rng, pool) -> None:
    """CMA-ES from each seed, all runs' generations evaluated as one batch, until the budget."""

    free = high > low
    if not free.any():
        return
    strategies = []
    for seed in seeds:
        options = {
            "bounds": [list(low[free]), list(high[free])],
            "popsize": POPULATION,
            "seed": int(rng.integers(1, 2**31 - 1)),
            "verbose": -9,
            "CMA_stds": list(sigma[free]),
        }
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            strategies.append(cma.CMAEvolutionStrategy(list(seed[free]), 1.0, options))
    while budget >= POPULATION and strategies:
        active = strategies[: max(1, budget // POPULATION)]
        asked = [np.asarray(es.ask()) for es in active]
        starts = np.tile(low, (sum(len(a) for a in asked), 1))
        starts[:, free] = np.concatenate(asked)
        result = evaluate(starts)
        pool.append(result)
        budget -= starts.shape[0]
        offset = 0
        for es, candidates in zip(active, asked, strict=True):
            objective = result["objective"][offset : offset + len(candidates)]
            es.tell(list(candidates), list(-objective))  # cma minimizes
            offset += len(candidates)
        strategies = [es for es in strategies if not es.stop()]


def _off_grid(starts: np.ndarray, analysis: GridAnalysis | None) -> np.ndarray:
    """Whether each start is not a start of the grid analysis (position and heading, any of
    the headings of a sweep)."""
    if analysis is None:
        return np.ones(starts.shape[0], bool)
    on_x = np.min(np.abs(starts[:, :1] - analysis.x[None]), axis=1) < 1e-5
    on_y = np.min(np.abs(starts[:, 1:2] - analysis.y[None]), axis=1) < 1e-5
    headings = analysis.grid_headings.astype(np.float32)
    on_theta = np.min(np.abs(starts[:, 2:3] - headings[None]), axis=1) < 1e-6
    return ~(on_x & on_y & on_theta)


def _distinct(
    pool: dict[str, np.ndarray], separation: float, limit: int, analysis=None
) -> list[int]:
    """Indices of counterexamples off the grid, the worst first, each ``separation`` m from
    the others."""
    candidates = np.nonzero(pool["violating"] & _off_grid(pool["starts"], analysis))[0]
    order = candidates[np.argsort(-pool["objective"][candidates], kind="stable")]
    picked: list[int] = []
    for index in order:
        xy = pool["starts"][index, :2]
        if all(np.hypot(*(xy - pool["starts"][other, :2])) >= separation for other in picked):
            picked.append(int(index))
            if len(picked) == limit:
                break
    return picked


def search(
    policy: Any,
    scenario: Scenario,
    *,
    horizon: int,
    budget: int,
    theta: float | None,
    max_reward: float,
    seed: int,
    value: str,
    analysis: GridAnalysis | None = None,
    separation: float = 0.1,
    limit: int = 20,
    conventions: Conventions = "strict",
) -> Falsification:
    """Search the start space for counterexamples to Eq. 19 (L > 0 and Delta_n L >= 0).

    The options come validated and within the limits of the analysis
    (:meth:`lyapunav.analysis.options.AnalysisOptions.for_search`), as
    :func:`lyapunav.analysis.falsify.falsify` and :func:`lyapunav.analyze` pass them.
    ``budget``: closed-loop rollouts to spend (at most; a CMA-ES run that converges early leaves
    some unspent); ``theta``: the fixed start heading, None: search it too, in [-pi, pi];
    ``analysis``: a grid analysis whose worst cells seed the search; ``separation``: the
    smallest distance (m) between two reported counterexamples; ``value``: ``"reward"``
    (Sec. 2.3) or ``"critic"`` (Figure 4); ``conventions``: ``"strict"`` or ``"paper"``
    (:mod:`lyapunav.analysis.conventions`), for the rollouts and the counterexamples' trajectories.
    """
    runner = compiled(policy)
    check_actions(runner, scenario)
    if value == "critic":
        check_critic(runner, scenario)
    rng = np.random.default_rng(seed)
    low, high = _bounds(scenario, theta)
    evaluate = _Evaluator(runner, scenario, horizon, max_reward, batch=POPULATION * RUNS)
    evaluate.critic = value == "critic"
    evaluate.conventions = conventions
    random_count = min(budget - POPULATION, max(POPULATION * RUNS, int(budget * RANDOM_SHARE)))
    pool = [evaluate(rng.uniform(low, high, size=(random_count, 3)))]
    seeds = [] if analysis is None else list(_seeds_from_grid(analysis, RUNS // 2))
    best_random = np.argsort(-pool[0]["objective"], kind="stable")[: RUNS - len(seeds)]
    seeds += list(pool[0]["starts"][best_random].astype(np.float64))
    x_min, x_max, y_min, y_max = scenario.area
    sigma = np.array([0.02 * (x_max - x_min), 0.02 * (y_max - y_min), 0.2])
    _cma_runs(evaluate, seeds, sigma, low, high, budget - random_count, rng, pool)
    merged = {key: np.concatenate([part[key] for part in pool]) for key in pool[0]}
    picked = _distinct(merged, separation, limit, analysis)
    counterexamples = [
        Counterexample(
            start=tuple(float(v) for v in merged["starts"][i]),
            lyapunov=float(merged["lyapunov"][i]),
            lyapunov_increment=float(merged["increment"][i]),
            outcome=OUTCOMES[int(merged["outcome"][i])],
            end_step=int(merged["end_step"][i]),
        )
        for i in picked
    ]
    best = int(np.argmax(merged["objective"]))
    trajectories = None
    if picked:
        starts = merged["starts"][picked]
        trajectories = simulate(policy, starts, horizon, scenario, freeze=freezes(conventions))
    return Falsification(
        counterexamples=counterexamples,
        evaluated=evaluate.evaluated,
        best_increment=float(
            merged["increment"][best] if merged["objective"][best] > _EXCLUDED else _EXCLUDED
        ),
        best_start=tuple(float(v) for v in merged["starts"][best]),
        parameters={
            "horizon": horizon,
            "budget": budget,
            "theta": theta,
            "max_reward": max_reward,
            "seed": seed,
            "value": value,
            "conventions": conventions,
            "optimizer": "random starts + CMA-ES (pycma)",
            "seeded_from_grid": analysis is not None,
        },
        trajectories=trajectories,
    )

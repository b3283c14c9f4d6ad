"""The Lyapunov stability analysis over the navigation area (Sec. 2.3, Figure 4, Eq. 19).

From every start s_0 of a grid over the area (:mod:`lyapunav.analysis.grid`), the closed loop
s(t+1) = f(s(t), pi(s(t))) (Eq. 18) runs for n steps (:mod:`lyapunav.analysis.evaluate`), and

    L = MaxReward - reward(s_0) > 0,    Delta_n L = reward(s_0) - reward(s_n) < 0    (Eq. 19).

With ``value="critic"``, the value is the critic's, value(s) = Q(s, pi(s)), as in Figure 4's
pseudocode: L = MaxReward - V(s_0), Delta_n L = V(s_0) - V(s_n) (Figure 4's line 17 has the opposite
sign; Eq. 19 is followed). The starts are judged by :mod:`lyapunav.analysis.classify` under the
analysis' conventions (``strict`` or ``paper``, :mod:`lyapunav.analysis.conventions`), their classes
(infeasible, target peak) decided exactly from the grid's values
(:mod:`lyapunav.analysis.evaluate`); the result (:mod:`lyapunav.analysis.result`) holds the grids,
the masks, the violation zones (:mod:`lyapunav.analysis.zones`), statistics and the verdict.

**Beyond the grid**, each on request and each its own section of the result and of
analysis.json: the heading sweep (:mod:`lyapunav.analysis.headings`; the grids are then the worst
case over the headings and the verdict is over all of them), the horizon profile
(:mod:`lyapunav.analysis.horizon`, from the same rollout), the random-start certificate
(:mod:`lyapunav.analysis.certificate`) and the counterexample search
(:mod:`lyapunav.analysis.search`).

:func:`analyze` is the edge: it builds the options
(:class:`~lyapunav.analysis.options.AnalysisOptions`) and meets them with the scenario once;
the pipeline below (:func:`run_analysis`) trusts them.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lyapunav.analysis.certificate import Certificate, RandomStartCheck, random_feasible_starts
from lyapunav.analysis.classify import classify, lyapunov_function, lyapunov_increment
from lyapunav.analysis.conventions import DEFAULT_CONVENTIONS, Conventions
from lyapunav.analysis.evaluate import balanced_chunk, check_critic, evaluate_starts
from lyapunav.analysis.falsify import counterexample_search
from lyapunav.analysis.grid import grid_positions, grid_starts, start_grid
from lyapunav.analysis.headings import HeadingSweep
from lyapunav.analysis.horizon import HorizonProfile
from lyapunav.analysis.options import DEFAULT_CHUNK, AnalysisOptions
from lyapunav.analysis.result import LyapunovAnalysis
from lyapunav.analysis.zones import CONNECTIVITY
from lyapunav.policies import check_actions, compiled, describe, resolve_scenario
from lyapunav.rollout import OUTCOME_RULE, outcome_codes
from lyapunav.scenario import Scenario


def analyze(
    policy: Any,
    scenario: Scenario | str | Path | None = None,
    grid_step: float = 0.1,
    horizon: int = 200,
    theta0: float = 0.0,
    value: str = "reward",
    max_reward: float | None = None,
    *,
    conventions: Conventions = DEFAULT_CONVENTIONS,
    headings: int | Sequence[float] | None = None,
    horizon_profile: bool = False,
    random_starts: int | None = None,
    confidence: float = 0.99,
    random_headings: bool = False,
    counterexamples: int | None = None,
    seed: int = 0,
    chunk_size: int = DEFAULT_CHUNK,
    progress: bool | None = None,
    options: AnalysisOptions | None = None,
) -> LyapunovAnalysis:
    """The Lyapunov analysis of Sec. 2.3 over the navigation area (Figure 4, Eq. 19).

    ``policy``: an agent (:func:`lyapunav.load_agent`), a compiled policy or any object with
    ``act``; ``scenario``: the map (default: the policy's own, else the paper's); ``grid_step``:
    the spacing of the starts in m; ``horizon``: n, the steps of the closed loop; ``theta0``:
    the start heading; ``value``: ``"reward"`` (Sec. 2.3) or ``"critic"`` (Figure 4's
    Q(s, pi(s))); ``max_reward``: MaxReward (default the scenario's, 100); ``conventions``:
    ``"strict"`` (a terminated rollout stays where it ended; infeasible starts apart) or
    ``"paper"`` (Figure 4 literally: all n steps whatever happens; infeasible starts counted),
    SPEC.md, :mod:`lyapunav.analysis.conventions`. ``chunk_size``
    starts run per compiled call; ``progress`` shows a progress bar (default: when the grid
    takes more than one chunk). Bad arguments raise :class:`~lyapunav.errors.AnalysisError`.

    Beyond the grid (each adds its section to the result and to analysis.json):

    - ``headings``: a count K or a list of start headings (rad): the grid at every heading in one
      compiled run, the grids of the result the worst case over them
      (:mod:`lyapunav.analysis.headings`);
    - ``horizon_profile``: Eq. 19 at every n <= horizon from the same rollout
      (:mod:`lyapunav.analysis.horizon`);
    - ``random_starts``: N starts uniform over the feasible area (and over headings with
      ``random_headings``) and the Clopper-Pearson bound at ``confidence`` on the violating
      share (:mod:`lyapunav.analysis.certificate`);
    - ``counterexamples``: a budget of rollouts for the counterexample search seeded from the
      grid (:mod:`lyapunav.analysis.search`), over headings when the grid or the random
      starts cover headings, else at theta0.

    ``seed`` seeds the random starts and the search. ``options``: all of these at once, an
    :class:`~lyapunav.analysis.options.AnalysisOptions` (the keywords are then left out).
    """
    options = AnalysisOptions.given(
        options,
        grid_step=grid_step,
        horizon=horizon,
        theta0=theta0,
        value=value,
        max_reward=max_reward,
        conventions=conventions,
        chunk_size=chunk_size,
        progress=progress,
        headings=headings,
        horizon_profile=horizon_profile,
        random_starts=random_starts,
        confidence=confidence,
        random_headings=random_headings,
        counterexamples=counterexamples,
        seed=seed,
    )
    scenario = resolve_scenario(policy, scenario)
    return run_analysis(policy, scenario, options.for_scenario(scenario))


def run_analysis(policy: Any, scenario: Scenario, options: AnalysisOptions) -> LyapunovAnalysis:
    """The analysis with ``options`` that met ``scenario``
    (:meth:`~lyapunav.analysis.options.AnalysisOptions.for_scenario`): the grid at each start
    heading in one compiled run, then the sections beyond the grid that the options ask for."""
    began = time.perf_counter()
    runner = compiled(policy)
    check_actions(runner, scenario)
    if options.critic:
        check_critic(runner, scenario)
    x, y = start_grid(scenario, options.grid_step)
    headings = options.start_headings
    starts = np.concatenate([grid_starts(x, y, heading) for heading in headings])
    positions = grid_positions(x, y)  # the same at every heading
    out = evaluate_starts(
        runner,
        scenario,
        starts,
        options.horizon,
        options.critic,
        balanced_chunk(starts.shape[0], options.chunk_size),
        options.progress,
        profile=options.horizon_profile,
        max_reward=options.max_reward,
        positions=positions,
        conventions=options.conventions,
    )
    shape = (len(headings), y.size, x.size)
    result = _grid_result(policy, scenario, options, x, y, out, shape)
    sections: dict[str, Any] = {}
    if options.horizon_profile:
        sections["profile"] = _profile(result, out, shape, options.horizon)
    if options.random_starts is not None:
        sections["certificate"] = random_start_check(runner, scenario, result, options)
    if options.counterexamples is not None:
        sections["counterexamples"] = counterexample_search(policy, scenario, options, result)
    return dataclasses.replace(result, **sections, elapsed_s=time.perf_counter() - began)


def analysis_parameters(options: AnalysisOptions) -> dict[str, Any]:
    """The ``parameters`` of an analysis (and of analysis.json) from the options that met the
    scenario."""
    return {
        "grid_step": options.grid_step,
        "horizon": options.horizon,
        "theta0": options.theta0,
        "value": options.value,
        "max_reward": options.max_reward,
        "conventions": options.conventions,
        "outcome_rule": OUTCOME_RULE,
        "connectivity": CONNECTIVITY,
        "headings": None if options.headings is None else list(options.headings),
    }


def _grid_result(
    policy: Any,
    scenario: Scenario,
    options: AnalysisOptions,
    x: np.ndarray,
    y: np.ndarray,
    out: dict[str, np.ndarray],
    shape: tuple[int, int, int],
) -> LyapunovAnalysis:
    """The analysis of the grid from the evaluated starts, (headings, ny, nx) of them."""
    per_start = {
        "value_start": out["value_start"].reshape(shape),
        "value_end": out["value_end"].reshape(shape),
        "final_state": out["final_state"].reshape(*shape, 3),
        "end_step": out["end_step"].reshape(shape),
        "outcome": outcome_codes(out["termination"], out["reached_goal"]).reshape(shape),
        "termination": out["termination"].reshape(shape),
        "goal_step": out["goal_step"].reshape(shape),
        "reached": out["reached_goal"].reshape(shape),
    }
    infeasible = out["infeasible"].reshape(shape)[0]
    sweep = None
    if options.headings is None:
        grids = {name: array[0] for name, array in per_start.items()}
    else:
        theta = np.asarray(options.headings)
        peak = options.max_reward
        sweep = HeadingSweep(
            theta=theta,
            infeasible=infeasible,
            max_reward=peak,
            conventions=options.conventions,
            **per_start,
        )
        grids = sweep.composite()
    return LyapunovAnalysis(
        scenario=scenario,
        parameters=analysis_parameters(options),
        policy=describe(policy),
        x=x,
        y=y,
        infeasible=infeasible,
        headings=sweep,
        **grids,
    )


def _profile(
    result: LyapunovAnalysis, out: dict[str, np.ndarray], shape: tuple[int, int, int], horizon: int
) -> HorizonProfile:
    """The horizon profile from the same rollout, over the grid (or every heading's grid)."""
    last_break = out["last_break"].reshape(shape)
    sweep = result.headings
    if sweep is None:
        return HorizonProfile(horizon, out["holding"], last_break[0], result.counted)
    return HorizonProfile(horizon, out["holding"], last_break, sweep.counted)


def random_start_check(
    runner: Any, scenario: Scenario, result: LyapunovAnalysis, options: AnalysisOptions
) -> RandomStartCheck:
    """Eq. 19 at n from ``options.random_starts`` starts uniform over the feasible area (and the
    headings), and the Clopper-Pearson bound on the violating share
    (:mod:`lyapunav.analysis.certificate`)."""
    count, over_headings = options.random_starts, options.random_headings
    theta0 = None if over_headings else options.theta0
    starts = random_feasible_starts(scenario, count, np.random.default_rng(options.seed), theta0)
    out = evaluate_starts(
        runner,
        scenario,
        starts,
        options.horizon,
        options.critic,
        balanced_chunk(count, options.chunk_size),
        progress=False,
        conventions=options.conventions,
    )
    lyapunov = lyapunov_function(options.max_reward, out["value_start"])
    increment = lyapunov_increment(out["value_start"], out["value_end"])
    peak, _, violating = classify(out["infeasible"], lyapunov, increment, options.conventions)
    certificate = Certificate.from_counts(
        int(violating.sum()),
        count,
        options.confidence,
        options.horizon,
        over_headings=over_headings,
        peak=int(peak.sum()),
        seed=options.seed,
        theta=theta0,
    )
    return RandomStartCheck(
        certificate, starts, increment, peak, violating, _grid_violating_share(result)
    )


def _grid_violating_share(result: LyapunovAnalysis) -> float | None:
    """The violating share of the feasible grid starts, every (position, heading) of a sweep:
    the grid's counterpart of the certificate's observed share (its starts are feasible)."""
    sweep = result.headings
    feasible = int((~result.infeasible).sum()) * (1 if sweep is None else sweep.count)
    violating = (result.violating if sweep is None else sweep.violating) & ~result.infeasible
    return int(violating.sum()) / feasible if feasible else None


__all__ = ["analysis_parameters", "analyze", "random_start_check", "run_analysis"]

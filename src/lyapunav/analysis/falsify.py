"""Counterexample search, the API: starts between the grid points that break Eq. 19.

:func:`falsify` takes the search's options as keywords (or as
:class:`~lyapunav.analysis.options.AnalysisOptions`), checks them once and runs the search of
:mod:`lyapunav.analysis.search`; :func:`lyapunav.analyze` runs the same search with
``counterexamples=BUDGET``, seeded from its grid.
"""

from __future__ import annotations

from typing import Any

from lyapunav.analysis.conventions import DEFAULT_CONVENTIONS, Conventions
from lyapunav.analysis.options import AnalysisOptions, search_heading
from lyapunav.analysis.search import (
    Counterexample,
    Falsification,
    GridAnalysis,
    search,
)
from lyapunav.policies import resolve_scenario
from lyapunav.scenario import Scenario


def counterexample_search(
    policy: Any,
    scenario: Scenario,
    options: AnalysisOptions,
    analysis: GridAnalysis | None = None,
    separation: float = 0.1,
    limit: int = 20,
) -> Falsification:
    """The search with ``options`` that met the scenario
    (:meth:`~lyapunav.analysis.options.AnalysisOptions.for_search`): its budget, horizon, start
    heading (:attr:`~lyapunav.analysis.options.AnalysisOptions.search_theta`), MaxReward, seed,
    value and conventions."""
    return search(
        policy,
        scenario,
        horizon=options.horizon,
        budget=options.counterexamples,
        theta=options.search_theta,
        max_reward=options.max_reward,
        seed=options.seed,
        value=options.value,
        analysis=analysis,
        separation=separation,
        limit=limit,
        conventions=options.conventions,
    )


def falsify(
    policy: Any,
    scenario: Scenario | str | None = None,
    horizon: int = 200,
    budget: int = 20_000,
    theta: float | None = None,
    analysis: GridAnalysis | None = None,
    max_reward: float | None = None,
    seed: int = 0,
    separation: float = 0.1,
    limit: int = 20,
    value: str = "reward",
    *,
    conventions: Conventions = DEFAULT_CONVENTIONS,
    options: AnalysisOptions | None = None,
) -> Falsification:
    """Search the start space for counterexamples to Eq. 19 (L > 0 and Delta_n L >= 0).

    ``budget``: closed-loop rollouts to spend (at most; a CMA-ES run that converges early leaves
    some unspent); ``theta``: fix the start heading (default: search it too, in [-pi, pi]);
    ``analysis``: a grid analysis whose worst cells seed the search; ``separation``: the smallest
    distance (m) between two reported counterexamples; ``value``: ``"reward"`` (Sec. 2.3) or
    ``"critic"`` (Figure 4), and ``conventions``, ``"strict"`` or ``"paper"``, as in
    :func:`lyapunav.analyze`. ``options``: the options instead
    of the keywords, with the budget as ``counterexamples`` and the heading as ``theta0`` and
    ``search_headings``. Bad options raise :class:`~lyapunav.analysis.options.OptionError`.
    """
    if options is None:
        options = AnalysisOptions(
            horizon=horizon,
            counterexamples=budget,
            **search_heading(theta),
            max_reward=max_reward,
            seed=seed,
            value=value,
            conventions=conventions,
        )
    scenario = resolve_scenario(policy, scenario)
    return counterexample_search(
        policy, scenario, options.for_search(scenario), analysis, separation, limit
    )


__all__ = ["Counterexample", "Falsification", "counterexample_search", "falsify"]

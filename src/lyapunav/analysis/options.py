"""The options of an analysis, validated once where they enter (DESIGN.md: validate once, at the
edge).

:class:`AnalysisOptions` holds every option of an analysis: the grid of Sec. 2.3 (step, horizon
n, start heading, the value L is built from, MaxReward), the conventions (``strict`` or
``paper``, :mod:`lyapunav.analysis.conventions`), the work per compiled call, and the
sections beyond the grid (the heading sweep, the horizon profile, the random-start certificate,
the counterexample search). The API (:func:`lyapunav.analyze`'s keywords,
:func:`lyapunav.analysis.falsify.falsify`, :func:`lyapunav.analysis.compare.compare`) and the
command line (``lyapunav analyze``, ``compare``, ``falsify``) build it; the pipeline below
trusts it and checks nothing again.

The checks come in two stages: the options alone (types and ranges), when the model is built;
and the options on a map (the grid step within the area, the work within the limits of
:func:`~lyapunav.analysis.evaluate.check_workload`), once, in :meth:`AnalysisOptions.for_scenario`
or :meth:`AnalysisOptions.for_search`, which also take MaxReward from the scenario unless it is
given. A bad option raises :class:`OptionError`: one line naming the option as the user gave it
(``grid_step (--grid-step)``, :func:`lyapunav.errors.option`), never a pydantic error.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError, ValidationInfo, field_validator

from lyapunav.analysis.conventions import CONVENTIONS, DEFAULT_CONVENTIONS, Conventions
from lyapunav.analysis.evaluate import check_workload
from lyapunav.analysis.grid import check_grid_workload, check_step_fits
from lyapunav.analysis.headings import checked_headings
from lyapunav.analysis.search import POPULATION
from lyapunav.errors import AnalysisError, LyapunavError, option
from lyapunav.scenario import Scenario
from lyapunav.scenario_spec import FLOAT32_MAX
from lyapunav.trajectories import checked_horizon, checked_steps

#: What the Lyapunov function is built from (Sec. 2.3 text; Figure 4's pseudocode).
VALUES = ("reward", "critic")
#: Starts evaluated by one compiled call; larger grids run chunk by chunk.
DEFAULT_CHUNK = 32768


class OptionError(AnalysisError):
    """A bad option of an analysis: ``option`` is its name (the field of
    :class:`AnalysisOptions`) and ``value`` what was given, for the command line to name its
    flag."""

    def __init__(self, message: str, option: str | None = None, value: Any = None) -> None:
        super().__init__(message)
        self.option, self.value = option, value


# -- the checks of single values ------------------------------------------------------------


def checked_number(value: Any, name: str) -> float:
    """A number finite in float32, in which the rollouts compute."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise AnalysisError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(float(value)):
        raise AnalysisError(f"{name} must be finite, got {value!r}")
    if abs(float(value)) > FLOAT32_MAX:
        raise AnalysisError(f"{name} must be finite in float32, got {value!r}")
    return float(value)


def checked_max_reward(value: Any, name: str = "max reward") -> float:
    """MaxReward of Eq. 19: positive (L = MaxReward - value(s_0) must be able to be > 0) and
    finite in float32, in which the values it is compared with are computed."""
    peak = checked_number(value, name)
    if not 0 < peak <= FLOAT32_MAX:
        raise AnalysisError(
            f"{name} must be > 0 and at most {FLOAT32_MAX:.4g} (float32), got {value!r}"
        )
    return peak


def checked_grid_step(grid_step: Any, scenario: Scenario | None, name: str = "grid step") -> float:
    """A grid step in m: a positive number, at most the scenario's area (when given); ``name``
    is the option the message names."""
    step = checked_number(grid_step, name)
    if step <= 0:
        raise AnalysisError(f"{name} must be > 0 m, got {step:g}")
    if scenario is not None:
        check_step_fits(step, scenario, name)
    return step


def checked_count(count: Any, name: str) -> int:
    """A positive whole number of things (``name`` in the message)."""
    if isinstance(count, bool) or not isinstance(count, int | np.integer) or count <= 0:
        raise AnalysisError(f"{name} must be a positive whole number, got {count!r}")
    return int(count)


def checked_confidence(confidence: Any) -> float:
    """A confidence level in (0, 1)."""
    if isinstance(confidence, bool) or not isinstance(confidence, int | float | np.number):
        raise AnalysisError(f"confidence must be a number in (0, 1), got {confidence!r}")
    if not 0.0 < float(confidence) < 1.0:
        raise AnalysisError(f"confidence must be in (0, 1), got {confidence!r}")
    return float(confidence)


def checked_budget(budget: Any) -> int:
    """A budget of rollouts for the counterexample search: a whole number of at least two CMA-ES
    populations (:mod:`lyapunav.analysis.search`)."""
    budget = checked_steps(budget, "budget", "rollouts")
    if budget < 2 * POPULATION:
        raise AnalysisError(f"budget must be at least {2 * POPULATION} rollouts, got {budget}")
    return budget


def check_search(scenario: Scenario, horizon: int, budget: int) -> None:
    """The counterexample search within the limits of the analysis
    (:func:`lyapunav.analysis.evaluate.check_workload`)."""
    what = f"a budget of {budget:,} rollouts,"
    check_workload(budget, horizon, scenario, what, "choose a smaller budget")


def _checked_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise AnalysisError(f"{option('seed')} must be a whole number, got {seed!r}")
    return int(seed)


def _checked_flag(flag: Any, name: str) -> bool:
    if not isinstance(flag, bool | np.bool_):
        raise AnalysisError(f"{option(name)} must be True or False, got {flag!r}")
    return bool(flag)


def search_heading(theta: float | None) -> dict[str, Any]:
    """The options of a counterexample search's start heading: ``theta`` fixes it (as
    ``theta0``); None searches the headings too."""
    return {"theta0": 0.0 if theta is None else theta, "search_headings": theta is None}


# -- the options ----------------------------------------------------------------------------


class AnalysisOptions(BaseModel):
    """Every option of an analysis, each checked once when the model is built (module docstring).

    Build it with keywords (``AnalysisOptions(grid_step=0.5, horizon=100)``), then pass it down
    (``lyapunav.analyze(agent, options=options)``); it is frozen.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", use_attribute_docstrings=True)

    grid_step: float = 0.1
    """The spacing of the grid of starts in x and y, m (Sec. 2.3: 0.1 m)."""
    horizon: int = 200
    """n, the steps of the closed loop from each start (Eq. 19)."""
    theta0: float = 0.0
    """The start heading of every grid start, rad (Sec. 2.3: 0)."""
    value: str = "reward"
    """What L is built from: ``reward`` (Sec. 2.3) or ``critic``, Q(s, pi(s)) (Figure 4)."""
    max_reward: float | None = None
    """MaxReward of Eq. 19; None: the scenario's (100 on the paper's map)."""
    conventions: Conventions = DEFAULT_CONVENTIONS
    """``strict``: a terminated rollout stays where it ended, infeasible starts are not counted;
    ``paper``: Figure 4 literally, all n steps whatever happens, infeasible starts counted."""
    chunk_size: int = DEFAULT_CHUNK
    """Starts per compiled call; larger grids run chunk by chunk."""
    progress: bool | None = None
    """Show a progress bar; None: when the grid takes more than one chunk."""
    headings: tuple[float, ...] | None = None
    """The heading sweep, rad: given as a count K (theta0 + 2 pi k / K) or a list; None: none."""
    horizon_profile: bool = False
    """Also Eq. 19 at every n <= horizon, from the same rollout."""
    random_starts: int | None = None
    """N random starts over the feasible area for the Clopper-Pearson certificate; None: none."""
    confidence: float = 0.99
    """The confidence of the certificate, in (0, 1)."""
    random_headings: bool = False
    """The random starts over the headings too (else at theta0)."""
    counterexamples: int | None = None
    """The budget (rollouts) of the counterexample search; None: no search."""
    search_headings: bool | None = None
    """The search over headings too; None: when the grid or the random starts cover headings."""
    seed: int = 0
    """The seed of the random starts and of the search."""

    def __init__(self, **options: Any) -> None:
        """The options from keywords; a bad one raises :class:`OptionError`."""
        try:
            super().__init__(**options)
        except ValidationError as exc:
            raise _option_error(exc) from None

    # -- the checks of the options alone ---------------------------------------------------
    @field_validator("grid_step", mode="plain")
    @classmethod
    def _grid_step(cls, value: Any) -> float:
        return checked_grid_step(value, None, option("grid_step"))

    @field_validator("horizon", mode="plain")
    @classmethod
    def _horizon(cls, value: Any) -> int:
        return checked_horizon(value, option("horizon"))

    @field_validator("theta0", mode="plain")
    @classmethod
    def _theta0(cls, value: Any) -> float:
        return checked_number(value, option("theta0"))

    @field_validator("value", mode="plain")
    @classmethod
    def _value(cls, value: Any) -> str:
        if value not in VALUES:
            problem = f"must be one of {', '.join(VALUES)}, got {value!r}"
            raise AnalysisError(f"{option('value')} {problem}")
        return value

    @field_validator("conventions", mode="plain")
    @classmethod
    def _conventions(cls, value: Any) -> str:
        if value not in CONVENTIONS:
            problem = f"must be one of {', '.join(CONVENTIONS)}, got {value!r}"
            raise AnalysisError(f"{option('conventions')} {problem}")
        return value

    @field_validator("max_reward", mode="plain")
    @classmethod
    def _max_reward(cls, value: Any) -> float | None:
        return None if value is None else checked_max_reward(value, option("max_reward"))

    @field_validator("chunk_size", mode="plain")
    @classmethod
    def _chunk_size(cls, value: Any) -> int:
        return checked_steps(value, option("chunk_size"))

    @field_validator("headings", mode="plain")
    @classmethod
    def _headings(cls, value: Any, info: ValidationInfo) -> tuple[float, ...] | None:
        thetas = checked_headings(value, info.data.get("theta0", 0.0))
        return None if thetas is None else tuple(float(theta) for theta in thetas)

    @field_validator("random_starts", mode="plain")
    @classmethod
    def _random_starts(cls, value: Any) -> int | None:
        return None if value is None else checked_count(value, "random starts")

    @field_validator("confidence", mode="plain")
    @classmethod
    def _confidence(cls, value: Any) -> float:
        return checked_confidence(value)

    @field_validator("counterexamples", mode="plain")
    @classmethod
    def _counterexamples(cls, value: Any) -> int | None:
        return None if value is None else checked_budget(value)

    @field_validator("seed", mode="plain")
    @classmethod
    def _seed(cls, value: Any) -> int:
        return _checked_seed(value)

    @field_validator("horizon_profile", "random_headings", mode="plain")
    @classmethod
    def _flag(cls, value: Any, info: ValidationInfo) -> bool:
        return _checked_flag(value, info.field_name)

    @field_validator("progress", "search_headings", mode="plain")
    @classmethod
    def _optional_flag(cls, value: Any, info: ValidationInfo) -> bool | None:
        return None if value is None else _checked_flag(value, info.field_name)

    # -- building --------------------------------------------------------------------------
    @classmethod
    def given(cls, options: AnalysisOptions | None, **keywords: Any) -> AnalysisOptions:
        """``options`` where given, else the options of the ``keywords``: the two ways an API
        function takes them. With ``options``, the keywords must be left at their defaults."""
        if options is None:
            return cls(**keywords)
        if not isinstance(options, AnalysisOptions):
            raise OptionError(f"options must be AnalysisOptions, got {type(options).__name__}")
        changed = [name for name, value in keywords.items() if not _is_default(name, value)]
        if changed:
            raise OptionError(
                f"give the options as keywords or as options=, not both ({', '.join(changed)})",
                changed[0],
                keywords[changed[0]],
            )
        return options

    # -- what the pipeline reads -----------------------------------------------------------
    @property
    def critic(self) -> bool:
        """Whether L is built from the critic's Q(s, pi(s)) (Figure 4)."""
        return self.value == "critic"

    @property
    def start_headings(self) -> tuple[float, ...]:
        """The headings the grid runs at: the sweep's, or theta0 alone."""
        return (self.theta0,) if self.headings is None else self.headings

    @property
    def search_theta(self) -> float | None:
        """The fixed start heading of the counterexample search; None: over the headings
        (``search_headings``, by default when the grid or the random starts cover headings)."""
        over = self.search_headings
        if over is None:
            over = self.headings is not None or (
                self.random_starts is not None and self.random_headings
            )
        return None if over else self.theta0

    # -- the options on a map --------------------------------------------------------------
    def for_scenario(self, scenario: Scenario) -> AnalysisOptions:
        """The options of an analysis on ``scenario``: the grid step within its area, the grid,
        the random starts and the search within the limits of the analysis, before any work;
        MaxReward the scenario's unless given."""
        name = option("grid_step")
        check_step_fits(self.grid_step, scenario, name)
        headings = len(self.start_headings)
        check_grid_workload(
            scenario, self.grid_step, headings, self.horizon, self.random_starts, name
        )
        return self.for_search(scenario) if self.counterexamples is not None else self._on(scenario)

    def for_search(self, scenario: Scenario) -> AnalysisOptions:
        """The options of the counterexample search alone on ``scenario``: a budget within the
        limits of the analysis; MaxReward the scenario's unless given."""
        if self.counterexamples is None:
            raise OptionError(
                f"{option('counterexamples')} is needed: the budget of the search",
                "counterexamples",
            )
        check_search(scenario, self.horizon, self.counterexamples)
        return self._on(scenario)

    def _on(self, scenario: Scenario) -> AnalysisOptions:
        if self.max_reward is not None:
            return self
        return self.model_copy(update={"max_reward": scenario.max_reward})


def _is_default(name: str, value: Any) -> bool:
    """Whether ``value`` is the default of option ``name`` (an unknown name is not)."""
    field = AnalysisOptions.model_fields.get(name)
    if field is None:
        return False
    default = field.default
    return value is default or (
        type(value) is type(default) and isinstance(value, int | float | str) and value == default
    )


def _option_error(exc: ValidationError) -> OptionError:
    """The first problem of a validation as one line naming the option."""
    error = exc.errors()[0]
    name = str(error["loc"][0]) if error["loc"] else None
    cause = error.get("ctx", {}).get("error")
    if isinstance(cause, LyapunavError):
        message = str(cause)
    elif error["type"] == "extra_forbidden":
        known = ", ".join(AnalysisOptions.model_fields)
        message = f"{name!r} is not an option of an analysis (the options: {known})"
    else:
        message = f"{option(name or 'options')}: {error['msg']}"
    return OptionError(message, name, error.get("input"))


__all__ = [
    "DEFAULT_CHUNK",
    "VALUES",
    "AnalysisOptions",
    "OptionError",
    "check_search",
    "checked_budget",
    "checked_confidence",
    "checked_count",
    "checked_grid_step",
    "checked_max_reward",
    "checked_number",
    "search_heading",
]

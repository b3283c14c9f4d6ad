"""The conventions of an analysis and the rule of its outcomes, named in every result.

**Conventions** (SPEC.md, Lyapunov analysis, Decisions):

- ``strict`` (the default): a rollout that terminates (collision or exit) before n steps stays at
  its final state, so s_n is where it ended; infeasible starts are reported apart, not counted.
- ``paper``: Figure 4 literally: the closed loop runs all n steps whatever happens, and the
  infeasible starts are counted in the statistics and the verdict, as the paper's tables imply
  (agent J's max L = 99.9826 = 100 - 5/288 is the L at (0, 0), an obstacle point).

Both give each start the same navigation outcome, from how its rollout with termination ended
(:data:`~lyapunav.rollout.OUTCOME_RULE`); analyses saved before that rule (format versions 1-2)
used :data:`LEGACY_OUTCOME_RULE`, and the strict conventions.
"""

from __future__ import annotations

from typing import Literal, get_args

from lyapunav.rollout import OUTCOME_RULE

#: The conventions of an analysis (module docstring).
Conventions = Literal["strict", "paper"]
CONVENTIONS: tuple[str, ...] = get_args(Conventions)
#: The conventions of the analyses that do not name theirs (files of format versions 1-2).
DEFAULT_CONVENTIONS: Conventions = "strict"
#: What each convention means, in the words results state it with.
CONVENTION_MEANINGS = {
    "strict": "a rollout that terminates before n steps stays at its final state; infeasible "
    "starts are reported apart and not counted",
    "paper": "Figure 4 literally: the closed loop runs all n steps whatever happens; infeasible "
    "starts are counted in the statistics and the verdict",
}
#: The outcome rule of the analysis files of format versions 1-2: ``goal`` if the rollout came
#: within the goal radius before it ended, even if it then collided or left; else how it ended.
LEGACY_OUTCOME_RULE = "goal-first"
#: What each outcome rule means, in the words results state it with.
OUTCOME_RULES = {
    OUTCOME_RULE: "collision or exit if the rollout ended so, even after passing the goal; else "
    "goal if it came within the goal radius; else none",
    LEGACY_OUTCOME_RULE: "goal if it came within the goal radius before it ended, even if it then "
    "collided or left the area; else how it ended (analysis files of format versions 1-2)",
}

#: What the files of format versions 1-2 were analyzed with, which they do not name.
LEGACY_PARAMETERS = {"conventions": DEFAULT_CONVENTIONS, "outcome_rule": LEGACY_OUTCOME_RULE}


def freezes(conventions: Conventions) -> bool:
    """Whether a terminated rollout stays at its final state under ``conventions``."""
    return conventions == "strict"


def other_conventions(conventions: Conventions) -> Conventions:
    """The conventions that are not ``conventions``: ``paper`` for ``strict`` and the reverse."""
    return "paper" if conventions == "strict" else "strict"


def counts_infeasible(conventions: Conventions) -> bool:
    """Whether the infeasible starts are counted in the verdict under ``conventions``."""
    return conventions == "paper"


__all__ = [
    "CONVENTIONS",
    "CONVENTION_MEANINGS",
    "DEFAULT_CONVENTIONS",
    "other_conventions",
    "LEGACY_OUTCOME_RULE",
    "LEGACY_PARAMETERS",
    "OUTCOME_RULES",
    "Conventions",
    "counts_infeasible",
    "freezes",
]

"""The guided training of a reproduction as its report shows it: what ``improve`` started from,
its rounds as a table (what each retrained, the best agent after it, its violating starts and
goal share), why it stopped, and the figures study.json keeps (``parameters.improve``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from lyapunav.analysis.result import LyapunovAnalysis
from lyapunav.guided.improve import ImproveResult
from lyapunav.report.study import StudySection

#: The report's anchor and title of the guided training's rounds.
GUIDED_SECTION = ("guided", "Guided training")
HEADER = ("round", "retrained", "focus starts", "best agent after it", "violating starts",
          "goal", "time (s)")  # fmt: skip


def guided_parameters(
    result: ImproveResult, before: str, after: str, out: Path, steps: int
) -> dict[str, Any]:
    """What study.json and reproduce.json say of the guided training (``steps``: per retrained
    agent and round)."""
    return {
        "from": before,
        "agent": after,
        "folder": result.folder.relative_to(out).as_posix(),
        "rounds": len(result.rounds),
        "steps_per_agent_and_round": steps,
        "polish_rounds": sum(entry["plan"]["phase"] == "polish" for entry in result.rounds),
        "polish_steps": next(
            (entry["steps"] for entry in result.rounds if entry["plan"]["phase"] == "polish"), 0
        ),
        "environment_steps": sum(
            entry["plan"]["seeds"] * entry["steps"] for entry in result.rounds
        ),
        "stop": result.stop,
        "stable": bool(result.best.analysis.stable),
        "elapsed_s": result.elapsed_s,
    }


def guided_section(
    result: ImproveResult, before: str, start: LyapunovAnalysis, guided: dict[str, Any]
) -> StudySection:
    """The report's section of the guided training: a paragraph and its rounds as a table."""
    statistics = start.statistics
    metrics = {
        "counted": int(statistics["counted"]),
        "violating": int(statistics["violating"]),
        "goal": int(statistics["outcomes_all_feasible"]["goal"]),
        "feasible": int(sum(statistics["outcomes_all_feasible"].values())),
    }
    rows = [("start", "-", "-", before, _violating(metrics), _goal(metrics), "-")]
    best = metrics
    for entry in result.rounds:
        chosen = {candidate["name"]: candidate for candidate in entry["candidates"]}
        best = chosen.get(entry["best"], best) if entry["improved"] else best
        rows.append(
            (
                str(entry["round"]),
                _retrained(entry["runs"])
                + (", polish" if entry["plan"]["phase"] == "polish" else ""),
                f"{entry['focus_starts']:,}",
                entry["best"],
                _violating(best),
                _goal(best),
                f"{entry['round_s']:.0f}",
            )
        )
    text = (
        f"improve continued {before}, the best of the trained agents (meeting the navigation "
        "objectives first, then the fewest violating starts, then the most goal-or-exit starts), "
        f"for {guided['rounds']} round{'s' if guided['rounds'] != 1 else ''} of "
        f"{guided['steps_per_agent_and_round']:,} environment steps per retrained agent"
        f"{_polish(guided)} ({guided['environment_steps']:,} in all, "
        f"{guided['elapsed_s']:.0f} s); why it "
        f"stopped: {guided['stop']}.",
        "Each round retrains agents from the best so far, on episodes that start in part at its "
        "violating starts and at the feasible starts from which it does not navigate, some within "
        "a trust region around it (the weight w of the actor's loss), and keeps the best of their "
        f"best-stable and last agents; the result, {guided['agent']}, is judged below as the "
        "other agents are.",
    )
    return StudySection(*GUIDED_SECTION, text, HEADER, tuple(rows))


def _polish(guided: dict[str, Any]) -> str:
    """The polish rounds of the paragraph (none: nothing)."""
    count = guided["polish_rounds"]
    if not count:
        return ""
    rounds = f"{count} of them polish rounds" if count > 1 else "one of them a polish round"
    return f", {rounds} of {guided['polish_steps']:,} at a tenth of the actor's learn rate"


def _retrained(runs: list[dict[str, Any]]) -> str:
    """The agents a round retrained: ``4 at w = 30, 100, 300, 100``, ``1 at w = 100, 1 free``."""
    anchored = [run for run in runs if run["anchor_weight"] > 0]
    weights = [f"{run['anchor_weight']:g}" for run in anchored for _ in run["seeds"]]
    free = sum(len(run["seeds"]) for run in runs if run["anchor_weight"] <= 0)
    parts = [f"{len(weights)} at w = {', '.join(weights)}"] if weights else []
    return ", ".join(parts + ([f"{free} free"] if free else []))


def _violating(metrics: dict[str, Any]) -> str:
    return f"{metrics['violating']:,} of {metrics['counted']:,}"


def _goal(metrics: dict[str, Any]) -> str:
    feasible = metrics["feasible"]
    return "-" if not feasible else f"{100 * metrics['goal'] / feasible:.1f}%"


__all__ = ["GUIDED_SECTION", "guided_parameters", "guided_section"]

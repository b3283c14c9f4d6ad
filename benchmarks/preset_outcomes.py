"""What a training preset reaches, seed by seed: train K seeds (one population), then judge each
seed's agents on a grid of the map (default the paper's: 0.1 m, n = 200, theta0 = 0, strict
conventions) and report the navigation outcomes over the feasible starts, how the rollouts ended
(SPEC.md: ``collision`` or ``exit`` if the rollout ended so, even after passing the goal; else
``goal``; else ``none``), the share that passed the goal radius, and the violating starts.

This is the measurement that chooses presets. The target of a default preset (issue 16): every
seed's ``best-stable`` agent reaches the goal from at least 90% of the feasible starts, on the
paper's map and on ``detour``. Run, for example::

    python benchmarks/preset_outcomes.py --preset tuned --scenario paper --seeds 8
    python benchmarks/preset_outcomes.py --preset direction --scenario detour --seeds 8
    python benchmarks/preset_outcomes.py --preset tuned --scenario open --seeds 4
    python benchmarks/preset_outcomes.py --set agent.noise.variance=0.3 ...

``--scenario open`` is the paper's map without obstacles. The table per seed and the summary per
agent kind (mean, spread, worst seed, seeds at >= 90% goal) are printed, and written with
``--json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from lyapunav import Scenario, analyze
from lyapunav.guided import runs
from lyapunav.rollout import OUTCOMES
from lyapunav.training.presets import parse_override
from lyapunav.training.xla import use_fast_cpu_settings

#: Share of the feasible starts from which an agent must reach the goal (issue 16's target).
GOAL_TARGET = 0.9


def open_field() -> Scenario:
    """The paper's scenario without obstacles."""
    data = Scenario.paper().to_dict()
    data["name"] = "open-field"
    data["obstacles"] = {"points": [], "segment": [], "rectangle": []}
    return Scenario.from_dict(data, source="open-field")


def judged(agent, scenario: Scenario, grid_step: float, horizon: int) -> dict:
    """An agent's row: outcome shares of the feasible starts, reached share, violating starts."""
    result = analyze(agent, scenario, grid_step=grid_step, horizon=horizon, progress=False)
    counts = result.statistics["outcomes_all_feasible"]
    feasible = sum(counts.values())
    shares = {name: counts[name] / feasible for name in OUTCOMES}
    reached = result.reached_count()
    return {
        **shares,
        "reached": None if reached is None else reached / feasible,
        "feasible": feasible,
        "violating": int(result.statistics["violating"]),
        "counted": int(result.statistics["counted"]),
        "verdict": result.verdict,
    }


def summary(rows: list[dict], kind: str) -> dict:
    """The spread over the seeds of one agent kind's goal share."""
    goals = [row["goal"] for row in rows if row["kind"] == kind]
    return {
        "kind": kind,
        "seeds": len(goals),
        "goal_mean": statistics.fmean(goals),
        "goal_stdev": statistics.stdev(goals) if len(goals) > 1 else 0.0,
        "goal_min": min(goals),
        "goal_max": max(goals),
        "seeds_at_target": sum(goal >= GOAL_TARGET for goal in goals),
    }


def print_rows(rows: list[dict], summaries: list[dict]) -> None:
    print("| seed | agent | steps | goal | exit | collision | none | passed goal | violating |")
    print("|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        reached = "-" if row["reached"] is None else f"{100 * row['reached']:.1f}%"
        print(
            f"| {row['seed']} | {row['kind']} | {row['steps']:,} | {100 * row['goal']:.1f}% | "
            f"{100 * row['exit']:.1f}% | {100 * row['collision']:.1f}% | "
            f"{100 * row['none']:.1f}% | {reached} | {row['violating']:,} |"
        )
    print()
    print("| agent | seeds | goal: mean | spread (sd) | worst seed | best seed | at >= 90% |")
    print("|---|---|---|---|---|---|---|")
    for item in summaries:
        print(
            f"| {item['kind']} | {item['seeds']} | {100 * item['goal_mean']:.1f}% | "
            f"{100 * item['goal_stdev']:.1f} | {100 * item['goal_min']:.1f}% | "
            f"{100 * item['goal_max']:.1f}% | {item['seeds_at_target']} of {item['seeds']} |"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="tuned")
    parser.add_argument("--scenario", default="paper", help="'paper', 'detour', 'open' or a file")
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, help="environment steps per agent")
    parser.add_argument("--set", action="append", default=[], dest="settings")
    parser.add_argument("--agents", default="best-stable,best,last", help="agent kinds to judge")
    parser.add_argument("--grid-step", type=float, default=0.1)
    parser.add_argument("--horizon", type=int, default=200)
    parser.add_argument("--out", help="run folder (default: a temporary one)")
    parser.add_argument("--json", help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    use_fast_cpu_settings()

    scenario = open_field() if args.scenario == "open" else Scenario.resolve(args.scenario)
    overrides = dict(parse_override(text) for text in args.settings)
    if args.steps:
        overrides["training.max_total_steps"] = args.steps
    kinds = [kind.strip() for kind in args.agents.split(",") if kind.strip()]
    with tempfile.TemporaryDirectory() as temporary:
        out = Path(args.out) if args.out else Path(temporary) / "run"
        started = time.perf_counter()
        result = runs.train(
            args.preset,
            scenario,
            out=out,
            seeds=args.seeds,
            seed=args.seed,
            overrides=overrides,
            chunk_steps=5000,
            checkpoint_every=0,
            tensorboard=False,
        )
        seconds = time.perf_counter() - started
        rows = []
        for status in result.agents:
            for kind in kinds:
                agent = result.load(status.seed, kind)
                row = judged(agent, scenario, args.grid_step, args.horizon)
                steps = int(agent.metadata.get("steps", status.total_steps))
                rows.append({"seed": status.seed, "kind": kind, "steps": steps, **row})
    summaries = [summary(rows, kind) for kind in kinds]
    print(
        f"preset {args.preset}, scenario '{scenario.name}', {args.seeds} seeds from {args.seed}, "
        f"judged on the {args.grid_step:g} m grid at n = {args.horizon}; trained in {seconds:.0f} s"
    )
    print_rows(rows, summaries)
    if args.json:
        document = {"args": vars(args), "seconds": seconds, "rows": rows, "summaries": summaries}
        Path(args.json).write_text(json.dumps(document, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Stability-guided training against unguided training, same seeds, same budget.

For each seed: train an agent for ``--initial-steps`` steps, then ``lyapunav improve`` it with
its schedule (rounds of ``--steps`` steps per agent, focused on the violation zones and the starts
that do not navigate of the 0.1 m analysis) within ``--minutes`` of wall time per seed, initial
training included (issue 16's target: stable, strict, with >= 99% goal from 6 of 8 seeds within
20 minutes each). ``--improve-seeds``, ``--anchor-weight``, ``--anchored-share`` and ``--rounds``
fix what the schedule would choose. The unguided reference is the same
seed's run continued without guidance for the same number of environment steps as the guided
agent used in all (initial + every retraining agent of every round that ran). Both are judged on
the paper's grid (0.1 m, n = 200): the verdict, the violating area, the goal / exit / collision
shares of the feasible starts, and the wall time (``--no-unguided`` skips the reference). The
preset is the default (``td3``); ``--preset wide`` runs the paper's tanh x pi actor. Each
round's agents (anchored and free) train as one run, in one compiled program. Run, for example::

    python benchmarks/guided_training.py --seeds 0,1,2,3,4,5,6,7 --out guided

The result table is printed and written to ``<out>/guided.json``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

from lyapunav.guided.improve import DEFAULT_STEPS
from lyapunav.training.presets import DEFAULT_PRESET, parse_override
from lyapunav.training.xla import use_fast_cpu_settings

#: The goal share of a stable guided agent, per seed (issue 16's target: 6 of 8 seeds).
GOAL_TARGET = 0.99


def judged_row(name: str, agent_dir: Path, folder: Path, steps: int, wall: float) -> dict:
    from lyapunav import load_agent
    from lyapunav.guided.judging import judge

    judged = judge(name, load_agent(agent_dir), 0.1, 200, folder)
    return {**judged.to_dict(), "environment_steps": steps, "wall_s": wall}


def given(args: argparse.Namespace) -> dict:
    """improve's arguments that were given (its defaults and its schedule otherwise)."""
    options = {
        "anchor_weight": args.anchor_weight,
        "anchored_share": args.anchored_share,
        "seeds": args.improve_seeds,
        "rounds": args.rounds,
        "headings": args.headings,
    }
    return {name: value for name, value in options.items() if value is not None}


def retraining_steps(rounds: list[dict]) -> int:
    """The agent steps of every retraining agent of every round that ran (each round's own)."""
    return sum(entry["steps"] * len(run["seeds"]) for entry in rounds for run in entry["runs"])


def done(row: dict) -> bool:
    """Issue 16's target per seed: stable (strict, exact start classes) with >= 99% goal."""
    return row["verdict"] == "stable" and (row["goal_share"] or 0) >= GOAL_TARGET


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default=DEFAULT_PRESET)
    parser.add_argument("--set", action="append", default=[], dest="settings")
    parser.add_argument("--seeds", default="0,1", help="comma-separated seeds")
    parser.add_argument("--initial-steps", type=int, default=150_000)
    parser.add_argument("--start-kind", default="best-stable", help="last, best or best-stable")
    parser.add_argument("--rounds", type=int, default=None, help="improve's default")
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="per agent and round")
    parser.add_argument("--improve-seeds", type=int, default=None, help="default: scheduled")
    parser.add_argument(
        "--minutes", type=float, default=20.0, help="wall time per seed, initial training included"
    )
    parser.add_argument("--headings", type=int, default=None, help="improve --headings K")
    parser.add_argument("--focus-share", type=float, default=0.5)
    parser.add_argument("--anchor-weight", type=float, default=None, help="improve's default")
    parser.add_argument("--anchored-share", type=float, default=None, help="improve's default")
    parser.add_argument(
        "--improve-set", action="append", default=[], help="preset overrides of the retraining"
    )
    parser.add_argument(
        "--no-unguided", action="store_true", help="skip the unguided reference (saves its time)"
    )
    parser.add_argument("--out", default="guided")
    args = parser.parse_args(argv)
    use_fast_cpu_settings()
    from lyapunav.guided import runs
    from lyapunav.guided.improve import improve

    out = Path(args.out)
    overrides = dict(parse_override(text) for text in args.settings)
    seeds = [int(part) for part in args.seeds.split(",")]
    rows = []
    for seed in seeds:
        began = time.perf_counter()
        initial = runs.train(
            args.preset,
            "paper",
            out=out / f"seed-{seed}" / "initial",
            seeds=[seed],
            overrides={**overrides, "training.max_total_steps": args.initial_steps},
            tensorboard=False,
        )
        initial_wall = time.perf_counter() - began
        start = initial.agent_dir(seed, args.start_kind)
        began = time.perf_counter()
        guided = improve(
            start,
            out=out / f"seed-{seed}" / "improved",
            steps=args.steps,
            focus_share=args.focus_share,
            seed=1000 * (seed + 1),
            minutes=max(args.minutes - initial_wall / 60, 1e-3),
            overrides=dict(parse_override(text) for text in args.improve_set),
            **given(args),
            log=print,
        )
        guided_wall = initial_wall + time.perf_counter() - began
        budget = args.initial_steps + retraining_steps(guided.rounds)
        judging = out / f"seed-{seed}" / "judged"
        rows.append(
            judged_row(
                f"seed {seed} initial {args.start_kind}",
                start,
                judging / "initial",
                args.initial_steps,
                initial_wall,
            )
        )
        rows.append(
            {
                **guided.best.to_dict(),
                "name": f"seed {seed} guided ({guided.best.name})",
                "environment_steps": budget,
                "wall_s": guided_wall,
                "rounds": len(guided.rounds),
                "stop": guided.stop,
            }
        )
        if not args.no_unguided:
            rows.extend(unguided_rows(seed, initial, budget, initial_wall, out))
        reached = write_result(out, args, rows)  # after each seed: a cut run keeps its seeds
    print_table(rows)
    print(
        f"guided: stable with >= {GOAL_TARGET:.0%} goal within {args.minutes:g} min from "
        f"{reached} of {len(seeds)} seeds"
    )
    return 0


def unguided_rows(seed: int, initial, budget: int, initial_wall: float, out: Path) -> list[dict]:
    """The unguided reference: the same run continued, without focus, to the same budget."""
    from lyapunav.guided import runs

    unguided_dir = out / f"seed-{seed}" / "unguided"
    shutil.copytree(initial.run_dir, unguided_dir)
    began = time.perf_counter()
    runs.resume(unguided_dir, overrides={"training.max_total_steps": budget}, tensorboard=False)
    wall = initial_wall + time.perf_counter() - began
    judging = out / f"seed-{seed}" / "judged"
    return [
        judged_row(
            f"seed {seed} unguided {kind}",
            unguided_dir / f"seed-{seed}" / kind,
            judging / f"unguided-{kind}",
            budget,
            wall,
        )
        for kind in ("last", "best-stable")
    ]


def write_result(out: Path, args: argparse.Namespace, rows: list[dict]) -> int:
    """guided.json with the rows so far; the seeds that met the target."""
    guided_rows = [row for row in rows if " guided (" in row["name"]]
    reached = sum(done(row) and row["wall_s"] <= 60 * args.minutes for row in guided_rows)
    document = {"args": vars(args), "rows": rows, "seeds_at_target": reached}
    (out / "guided.json").write_text(json.dumps(document, indent=2))
    return reached


def print_table(rows: list[dict]) -> None:
    header = ("agent", "verdict", "violating", "area m2", "goal", "exit", "collision", "steps")
    print(" | ".join(header) + " | wall s | rounds")
    for row in rows:
        cells = [
            row["name"],
            row["verdict"],
            f"{row['violating']}/{row['counted']}",
            f"{row['violating_area_m2']:.2f}",
            *(f"{100 * (row[key] or 0):.1f}%" for key in ("goal_share", "exit_share")),
            f"{100 * (row['collision_share'] or 0):.1f}%",
            f"{row['environment_steps']:,}",
            f"{row['wall_s']:.0f}",
            str(row.get("rounds", "-")),
        ]
        print(" | ".join(cells))


if __name__ == "__main__":
    sys.exit(main())

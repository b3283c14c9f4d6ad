"""Stability-guided training against unguided training, same seeds, same budget.

For each seed: train an agent for ``--initial-steps`` steps, then ``lyapunav improve`` it
(``--rounds`` rounds of ``--steps`` steps for ``--improve-seeds`` agents each, focused on the
violation zones and collision starts of the 0.1 m analysis). The unguided reference is the same
seed's run continued without guidance for the same number of environment steps as the guided
agent used in all (initial + every retraining agent of every round that ran). Both are judged on
the paper's grid (0.1 m, n = 200): the verdict, the violating area, the goal / exit / collision
shares of the feasible starts, and the wall time. The preset is ``direction`` (``wide`` with the
direction encoding of the steering, :mod:`lyapunav.networks`); ``--preset wide`` runs the paper's
tanh x pi actor. Run, for example::

    python benchmarks/guided_training.py --seeds 0,1 --rounds 4 --out guided

The result table is printed and written to ``<out>/guided.json``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

from lyapunav.training.presets import parse_override
from lyapunav.training.xla import use_fast_cpu_settings


def judged_row(name: str, agent_dir: Path, folder: Path, steps: int, wall: float) -> dict:
    from lyapunav import load_agent
    from lyapunav.guided.improve import judge

    judged = judge(name, load_agent(agent_dir), 0.1, 200, folder)
    return {**judged.to_dict(), "environment_steps": steps, "wall_s": wall}


def trust_region(args: argparse.Namespace) -> dict:
    """improve's trust-region arguments that were given (its defaults otherwise)."""
    given = {"anchor_weight": args.anchor_weight, "anchored_share": args.anchored_share}
    return {name: value for name, value in given.items() if value is not None}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="direction")
    parser.add_argument("--set", action="append", default=[], dest="settings")
    parser.add_argument("--seeds", default="0,1", help="comma-separated seeds")
    parser.add_argument("--initial-steps", type=int, default=150_000)
    parser.add_argument("--start-kind", default="best-stable", help="last, best or best-stable")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=50_000, help="per agent and round")
    parser.add_argument("--improve-seeds", type=int, default=2)
    parser.add_argument("--focus-share", type=float, default=0.5)
    parser.add_argument("--anchor-weight", type=float, default=None, help="improve's default")
    parser.add_argument("--anchored-share", type=float, default=None, help="improve's default")
    parser.add_argument(
        "--improve-set", action="append", default=[], help="preset overrides of the retraining"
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
            rounds=args.rounds,
            steps=args.steps,
            focus_share=args.focus_share,
            seeds=args.improve_seeds,
            seed=1000 * (seed + 1),
            overrides=dict(parse_override(text) for text in args.improve_set),
            **trust_region(args),
            log=print,
        )
        guided_wall = initial_wall + time.perf_counter() - began
        budget = args.initial_steps + len(guided.rounds) * args.steps * args.improve_seeds
        # the unguided reference: the same run continued, without focus, to the same budget
        unguided_dir = out / f"seed-{seed}" / "unguided"
        shutil.copytree(initial.run_dir, unguided_dir)
        began = time.perf_counter()
        runs.resume(unguided_dir, overrides={"training.max_total_steps": budget}, tensorboard=False)
        unguided_wall = initial_wall + time.perf_counter() - began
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
            }
        )
        for kind in ("last", "best-stable"):
            rows.append(
                judged_row(
                    f"seed {seed} unguided {kind}",
                    unguided_dir / f"seed-{seed}" / kind,
                    judging / f"unguided-{kind}",
                    budget,
                    unguided_wall,
                )
            )
    print_table(rows)
    (out / "guided.json").write_text(json.dumps({"args": vars(args), "rows": rows}, indent=2))
    return 0


def print_table(rows: list[dict]) -> None:
    header = ("agent", "verdict", "violating", "area m2", "goal", "exit", "collision", "steps")
    print(" | ".join(header) + " | wall s")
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
        ]
        print(" | ".join(cells))


if __name__ == "__main__":
    sys.exit(main())

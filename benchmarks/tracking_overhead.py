"""The cost of stability tracking during training, in one process.

Trains the same agents (preset, scenario, seeds, steps) with the stability tracked every K
episodes (a 0.5 m grid, n = 200, between chunks) and without, interleaved, after a warm-up run
of each that compiles everything, and reports the wall time of each and their ratio.

Run: ``python benchmarks/tracking_overhead.py [--steps 30000] [--seeds 1] [--every 50]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from lyapunav.training.xla import use_fast_cpu_settings


def timed(steps: int, seeds: int, every: int, preset: str) -> tuple[float, int]:
    from lyapunav.guided import runs
    from lyapunav.guided.tracking import TrackingSpec

    with tempfile.TemporaryDirectory() as folder:
        started = time.perf_counter()
        result = runs.train(
            preset,
            "paper",
            out=Path(folder) / "run",
            seeds=seeds,
            overrides={"training.max_total_steps": steps},
            tracking=TrackingSpec(every=every),
            checkpoint_every=0,
            tensorboard=False,
        )
        seconds = time.perf_counter() - started
        tracked = sum(
            1
            for line in (result.run_dir / f"seed-{result.agents[0].seed}" / "progress.csv")
            .read_text()
            .splitlines()[1:]
            if line.split(",")[-5]
        )
    return seconds, tracked


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=30_000, help="per agent")
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--every", type=int, default=50)
    parser.add_argument("--preset", default="tuned")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    use_fast_cpu_settings()
    timed(2000, args.seeds, args.every, args.preset)  # warm-up: compile both paths
    timed(2000, args.seeds, 0, args.preset)
    walls: dict[str, list[float]] = {"tracked": [], "plain": []}
    analyses = 0
    for _ in range(args.repeats):
        seconds, analyses = timed(args.steps, args.seeds, args.every, args.preset)
        walls["tracked"].append(seconds)
        walls["plain"].append(timed(args.steps, args.seeds, 0, args.preset)[0])
    tracked, plain = (statistics.median(walls[name]) for name in ("tracked", "plain"))
    print(
        f"{args.seeds} agent(s), {args.steps:,} steps each, preset {args.preset}; medians of "
        f"{args.repeats}: tracked every {args.every} episodes ({analyses} analyses per agent) "
        f"{tracked:.1f} s, untracked {plain:.1f} s, ratio {tracked / plain:.3f}"
    )
    print(f"all: {walls}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

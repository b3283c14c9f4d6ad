"""What a training preset reaches: train K seeds, then navigation outcomes from the 121 integer
starts (x, y in 0..10, theta0 = 0) over 200 steps, for each seed's ``last`` and ``best`` agent.

This is the measurement that chose the ``tuned`` preset. Run, for example::

    python benchmarks/preset_outcomes.py --preset tuned --scenario paper --seeds 4
    python benchmarks/preset_outcomes.py --preset tuned --scenario open --seeds 4
    python benchmarks/preset_outcomes.py --preset paper --steps 30000 --seeds 2
    python benchmarks/preset_outcomes.py --set agent.noise.variance=0.3 ...

``--scenario open`` is the paper's map without obstacles. Outcomes (SPEC.md): ``goal`` (came
within the goal radius), ``exit``, ``collision`` (a start already in collision counts here too:
x = 0 or y = 0 lies on the paper's boundary) or ``none`` (still in the area after 200 steps).
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import lyapunav
from lyapunav import Scenario
from lyapunav.guided import runs
from lyapunav.rollout import OUTCOMES
from lyapunav.training.presets import parse_override
from lyapunav.training.xla import use_fast_cpu_settings


def open_field() -> Scenario:
    """The paper's scenario without obstacles."""
    data = Scenario.paper().to_dict()
    data["name"] = "open-field"
    data["obstacles"] = {"points": [], "segment": [], "rectangle": []}
    return Scenario.from_dict(data, source="open-field")


def integer_starts() -> np.ndarray:
    """The 121 starts x, y in 0..10 (integers), theta0 = 0."""
    xs = np.arange(0.0, 11.0)
    grid = np.stack(np.meshgrid(xs, xs, indexing="ij"), axis=-1).reshape(-1, 2)
    return np.concatenate([grid, np.zeros((len(grid), 1))], axis=1).astype(np.float32)


def outcomes(agent, scenario: Scenario) -> dict[str, int]:
    found = collections.Counter(lyapunav.simulate(agent, integer_starts(), 200, scenario).outcome)
    return {name: int(found.get(name, 0)) for name in OUTCOMES}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="tuned")
    parser.add_argument("--scenario", default="paper", help="'paper', 'open' or a TOML file")
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, help="environment steps per agent")
    parser.add_argument("--set", action="append", default=[], dest="settings")
    parser.add_argument("--out", help="run folder (default: a temporary one)")
    parser.add_argument("--json", help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    use_fast_cpu_settings()

    scenario = open_field() if args.scenario == "open" else Scenario.resolve(args.scenario)
    overrides = dict(parse_override(text) for text in args.settings)
    if args.steps:
        overrides["training.max_total_steps"] = args.steps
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
            for kind in ("last", "best"):
                counts = outcomes(result.load(status.seed, kind), scenario)
                rows.append({"seed": status.seed, "kind": kind, **counts})
                print(
                    f"seed {status.seed} {kind:<4} episodes {status.episodes:>6} "
                    f"steps {status.total_steps:>8} avg return {status.average_return:>10.4g} "
                    f"({status.stop_reason}): "
                    + ", ".join(f"{name} {counts[name]}" for name in OUTCOMES)
                )
    print(f"{args.seeds} agents trained in {seconds:.0f} s on '{scenario.name}'")
    if args.json:
        Path(args.json).write_text(json.dumps({"seconds": seconds, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Cost of the analysis beyond the grid, side by side in one run.

On the paper's grid (141 x 141 starts, n = 200) with an actor of the paper's size (Table 2:
4-50-50-1, tanh x pi; random Glorot weights):

1. the heading sweep at 8 headings, all 8 x 19,881 starts in one compiled run, against the
   single-heading analysis: target at most 8 x (single) + 10%, i.e. a ratio sweep / (8 x single)
   of at most 1.10;
2. the horizon profile (Eq. 19 at every n <= 200, from the same rollout) against the analysis it
   comes from, at one heading and at 8: target at most +20%, a ratio of at most 1.20.

Both the compiled evaluation (:func:`lyapunav.analysis.evaluate.evaluate_starts`, what the budgets
are
about) and ``analyze()`` end to end (statistics and zones included) are timed, in interleaved
rounds so that load drifts hit every variant alike; wall and CPU time (all threads of the
process: the work done, less sensitive to other processes on a shared machine).

Run: ``python benchmarks/beyond_grid.py`` (``--help`` for options). Absolute times on shared
machines drift; the ratios are measured in the same run on the same machine.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import jax
import numpy as np

from lyapunav import Scenario, analyze
from lyapunav.analysis.evaluate import balanced_chunk, evaluate_starts
from lyapunav.analysis.grid import grid_starts, start_grid
from lyapunav.analysis.options import DEFAULT_CHUNK
from lyapunav.policies import MLPPolicy

HORIZON = 200
HEADINGS = 8


def timed(function) -> tuple[float, float]:
    """(wall, CPU) seconds of one call."""
    wall, cpu = time.perf_counter(), time.process_time()
    jax.block_until_ready(function())
    return time.perf_counter() - wall, time.process_time() - cpu


def interleaved(functions: dict, repeats: int) -> dict[str, list[tuple[float, float]]]:
    """Each function once per round, rounds repeated; a warm-up call (compilation) first."""
    for function in functions.values():
        function()
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in functions}
    for _ in range(repeats):
        for name, function in functions.items():
            times[name].append(timed(function))
    return times


def _summary(pairs: list[tuple[float, float]]) -> dict[str, float]:
    walls, cpus = [wall for wall, _ in pairs], [cpu for _, cpu in pairs]
    return {
        "wall_min_s": min(walls),
        "wall_median_s": statistics.median(walls),
        "cpu_min_s": min(cpus),
        "cpu_median_s": statistics.median(cpus),
    }


def _ratio(numerator: dict, denominator: dict, scale: float = 1.0) -> dict[str, float]:
    return {
        key: numerator[key] / (scale * denominator[key])
        for key in ("wall_min_s", "wall_median_s", "cpu_min_s", "cpu_median_s")
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3, help="timed rounds")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random actor")
    parser.add_argument("--grid-step", type=float, default=0.1)
    parser.add_argument("--chunk-size", type=int, default=DEFAULT_CHUNK)
    parser.add_argument(
        "--skip-end-to-end", action="store_true", help="time the compiled part only"
    )
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args()

    scenario = Scenario.paper()
    policy = MLPPolicy.random(args.seed)
    x, y = start_grid(scenario, args.grid_step)
    single = grid_starts(x, y, 0.0)
    thetas = [2 * np.pi * k / HEADINGS for k in range(HEADINGS)]
    swept = np.concatenate([grid_starts(x, y, theta) for theta in thetas])

    def compiled_part(starts, profile: bool):
        chunk = balanced_chunk(starts.shape[0], args.chunk_size)
        return lambda: evaluate_starts(
            policy, scenario, starts, HORIZON, False, chunk, progress=False, profile=profile
        )

    def end_to_end(headings, profile: bool):
        def run():
            result = analyze(
                policy,
                scenario,
                args.grid_step,
                HORIZON,
                headings=headings,
                horizon_profile=profile,
                chunk_size=args.chunk_size,
                progress=False,
            )
            return result.statistics, result.zones

        return run

    functions = {
        "1 heading": compiled_part(single, False),
        f"{HEADINGS} headings": compiled_part(swept, False),
        "1 heading + profile": compiled_part(single, True),
        f"{HEADINGS} headings + profile": compiled_part(swept, True),
    }
    if not args.skip_end_to_end:
        functions |= {
            "analyze(), 1 heading": end_to_end(None, False),
            f"analyze(), {HEADINGS} headings": end_to_end(HEADINGS, False),
            "analyze(), 1 heading + profile": end_to_end(None, True),
            f"analyze(), {HEADINGS} headings + profile": end_to_end(HEADINGS, True),
        }
    print(f"device: {jax.devices()[0]}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
    print(f"{x.size} x {y.size} starts, n = {HORIZON}, {HEADINGS} headings, {args.repeats} rounds")
    times = interleaved(functions, args.repeats)
    measured = {name: _summary(pairs) for name, pairs in times.items()}
    for name, row in measured.items():
        print(
            f"  {name:38s} wall min {row['wall_min_s']:.3f} s, median {row['wall_median_s']:.3f}"
            f" s; CPU min {row['cpu_min_s']:.3f} s"
        )
    ratios = {}
    for prefix in ("", "analyze(), "):
        if f"{prefix}1 heading" not in measured:
            continue
        one, many = measured[f"{prefix}1 heading"], measured[f"{prefix}{HEADINGS} headings"]
        ratios[f"{prefix}sweep / ({HEADINGS} x single) [<= 1.10]"] = _ratio(many, one, HEADINGS)
        ratios[f"{prefix}profile / analysis, 1 heading [<= 1.20]"] = _ratio(
            measured[f"{prefix}1 heading + profile"], one
        )
        ratios[f"{prefix}profile / analysis, {HEADINGS} headings [<= 1.20]"] = _ratio(
            measured[f"{prefix}{HEADINGS} headings + profile"], many
        )
    print("ratios (wall min, wall median, CPU min, CPU median):")
    for name, ratio in ratios.items():
        print(
            f"  {name:52s} {ratio['wall_min_s']:.3f}  {ratio['wall_median_s']:.3f}  "
            f"{ratio['cpu_min_s']:.3f}  {ratio['cpu_median_s']:.3f}"
        )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump({"times": measured, "ratios": ratios}, handle, indent=2)


if __name__ == "__main__":
    main()

"""Speed of the Lyapunov analysis (Sec. 2.3, Figure 4, Eq. 19), side by side in one run.

1. The paper's grid (141 x 141 starts, n = 200 steps, collision and exit checks, goal, rewards)
   with an actor of the paper's size (Table 2: 4-50-50-1, tanh x pi; random Glorot weights),
   against the bare actor-plus-motion rollout over the same starts (no collision, exit or reward
   work), compiled the same way. Target: at most 1.3x.
2. A literal implementation of Figure 4's pseudocode (a Python loop per start and per step, the
   actor called per step, the Gymnasium environment for the motion and the break conditions) on a
   sample of starts, extrapolated to the grid. Target: ours at least 300x faster.
3. The 0.01 m grid (1401 x 1401 starts) in chunks with a progress bar, zones and statistics
   included, in a child process whose peak memory (max RSS, the JAX runtime included) is
   reported. Target: under 2 GiB.

Run: ``python benchmarks/analysis_speed.py`` (``--help`` for options). Absolute times on shared
machines drift; the ratios are measured in the same run on the same machine.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from lyapunav import Scenario, analyze, dynamics
from lyapunav.analysis.evaluate import _evaluate, float32_below
from lyapunav.analysis.grid import grid_positions, grid_starts, start_grid
from lyapunav.env.navigation import NavigationEnv
from lyapunav.policies import MLPPolicy
from lyapunav.rollout import start_terminations

HORIZON = 200


def bare_rollout(scenario: Scenario, actor_apply):
    """The reference: observation, actor and motion only (Eqs. 4-10, 16), no checks, no reward."""

    def run(actor_params, starts):
        def advance(state, _):
            action = actor_apply(actor_params, dynamics.observe(scenario, state))
            return dynamics.step(scenario, state, action), None

        return jax.lax.scan(advance, starts, None, length=HORIZON)[0]

    return jax.jit(run)


def timed(function) -> tuple[float, float]:
    """(wall, CPU) seconds of one call: CPU time (all threads of the process) is the work done,
    less sensitive than wall time to other processes on a shared machine."""
    wall, cpu = time.perf_counter(), time.process_time()
    jax.block_until_ready(function())
    return time.perf_counter() - wall, time.process_time() - cpu


def interleaved(functions: dict, repeats: int) -> dict[str, list[tuple[float, float]]]:
    """Each function once per round, rounds repeated, so that load drifts hit them alike."""
    for function in functions.values():
        jax.block_until_ready(function())  # compile and warm up
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in functions}
    for _ in range(repeats):
        for name, function in functions.items():
            times[name].append(timed(function))
    return times


def literal_figure_4(scenario: Scenario, policy, starts: np.ndarray) -> tuple[float, float]:
    """Figure 4 line by line: per start, reward(s0); per step, the actor's action and the motion
    (with the environment's break conditions); then reward(s_n). Returns (seconds, steps)."""
    env = NavigationEnv(scenario)
    env.reset(options={"state": starts[0]})
    policy.act(np.zeros((1, 4), np.float32))  # compile both before timing
    env.step(np.zeros(1, np.float32))
    steps = 0
    began = time.perf_counter()
    for start in starts:
        observation, _ = env.reset(options={"state": start})
        lyapunov_start = scenario.max_reward - float(dynamics.reward(scenario, start[:2]))
        for _ in range(HORIZON):
            action = policy.act(observation[None])
            observation, _, terminated, _, _ = env.step(action)
            steps += 1
            if terminated:
                break
        increment = (scenario.max_reward - lyapunov_start) - float(
            dynamics.reward(scenario, observation[:2])
        )
        assert np.isfinite(increment)
    return time.perf_counter() - began, steps


def fine_grid(step: float, seed: int, chunk: int) -> dict:
    """The child process of part 3: the whole analysis of the fine grid, with a progress bar."""
    policy = MLPPolicy.random(seed)
    began = time.perf_counter()
    result = analyze(policy, grid_step=step, horizon=HORIZON, chunk_size=chunk, progress=True)
    elapsed = time.perf_counter() - began
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "grid": [int(result.x.size), int(result.y.size)],
        "seconds": elapsed,
        "peak_rss_gib": peak_kib / 2**20,
        "verdict": result.verdict,
        "violating": result.statistics["violating"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=7, help="timed rounds of part 1")
    parser.add_argument("--literal-starts", type=int, default=60, help="sample of part 2")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random actor")
    parser.add_argument("--fine-step", type=float, default=0.01, help="grid step of part 3, m")
    parser.add_argument("--chunk-size", type=int, default=32768)
    parser.add_argument("--skip-fine", action="store_true", help="leave out part 3")
    parser.add_argument("--fine-only", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args()
    if args.fine_only:
        print(json.dumps(fine_grid(args.fine_step, args.seed, args.chunk_size)))
        return

    scenario = Scenario.paper()
    policy = MLPPolicy.random(args.seed)
    x, y = start_grid(scenario, 0.1)
    starts = grid_starts(x, y, 0.0)
    device_starts = jnp.asarray(starts)
    positions = grid_positions(x, y)
    start_termination = jnp.asarray(start_terminations(scenario, positions))
    exact_value = jnp.asarray(float32_below(dynamics.start_reward(scenario, positions)))
    bare = bare_rollout(scenario, policy.actor_apply)
    kwargs = {"scenario": scenario, "actor_apply": policy.actor_apply, "critic_apply": None}

    functions = {
        "bare actor + motion": lambda: bare(policy.actor_params, device_starts),
        "analysis, compiled part": lambda: _evaluate(
            policy.actor_params,
            (),
            device_starts,
            start_termination,
            exact_value,
            **kwargs,
            horizon=HORIZON,
        ),
        "analyze(), end to end": lambda: analyze(policy, scenario, 0.1, HORIZON).statistics,
    }
    print(f"device: {jax.devices()[0]}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
    print(f"part 1: {x.size} x {y.size} starts, n = {HORIZON}, {args.repeats} rounds")
    times = interleaved(functions, args.repeats)
    bare_wall = [wall for wall, _ in times["bare actor + motion"]]
    bare_cpu = [cpu for _, cpu in times["bare actor + motion"]]
    report: dict = {"grid": [int(x.size), int(y.size)], "horizon": HORIZON, "part1": {}}
    for name, pairs in times.items():
        walls, cpus = [wall for wall, _ in pairs], [cpu for _, cpu in pairs]
        row = {
            "wall_min_s": min(walls),
            "wall_median_s": statistics.median(walls),
            "ratio_wall_min": min(walls) / min(bare_wall),
            "ratio_wall_median": statistics.median(walls) / statistics.median(bare_wall),
            "ratio_cpu_min": min(cpus) / min(bare_cpu),
        }
        report["part1"][name] = row
        print(
            f"  {name:26s} wall min {row['wall_min_s']:.4f} s, median "
            f"{row['wall_median_s']:.4f} s; x bare: wall {row['ratio_wall_min']:.3f} (min), "
            f"{row['ratio_wall_median']:.3f} (median), CPU {row['ratio_cpu_min']:.3f} (min)"
        )
    result = analyze(policy, scenario, 0.1, HORIZON)
    mean_end = float(result.end_step[~result.infeasible].mean())
    print(f"  (mean end step of the feasible starts: {mean_end:.1f}; verdict {result.verdict})")

    sample = np.random.default_rng(args.seed).choice(len(starts), args.literal_starts, False)
    literal_s, literal_steps = literal_figure_4(scenario, policy, starts[sample])
    extrapolated = literal_s / args.literal_starts * len(starts)
    ours = statistics.median(wall for wall, _ in times["analyze(), end to end"])
    report["part2"] = {
        "sample_starts": args.literal_starts,
        "seconds": literal_s,
        "steps": literal_steps,
        "us_per_step": literal_s / literal_steps * 1e6,
        "extrapolated_s": extrapolated,
        "ours_s": ours,
        "speedup": extrapolated / ours,
    }
    print(
        f"part 2: Figure 4 literally, {args.literal_starts} starts ({literal_steps} steps, "
        f"{literal_s / literal_steps * 1e6:.0f} us/step) in {literal_s:.2f} s -> "
        f"{extrapolated:.1f} s for the grid; ours {ours:.3f} s: {extrapolated / ours:.0f}x faster"
    )

    if not args.skip_fine:
        command = [sys.executable, __file__, "--fine-only", "--seed", str(args.seed)]
        command += ["--fine-step", str(args.fine_step), "--chunk-size", str(args.chunk_size)]
        print(f"part 3: grid step {args.fine_step} m in chunks of {args.chunk_size} starts")
        output = subprocess.run(command, check=True, stdout=subprocess.PIPE, text=True).stdout
        fine = json.loads(output.strip().splitlines()[-1])
        fine["peak_rss_gib"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20
        report["part3"] = fine
        print(
            f"  {fine['grid'][0]} x {fine['grid'][1]} starts in {fine['seconds']:.1f} s "
            f"({fine['seconds'] / ours:.0f}x the paper grid), peak memory "
            f"{fine['peak_rss_gib']:.2f} GiB (max RSS of the child process)"
        )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(report, handle, indent=2)


if __name__ == "__main__":
    main()

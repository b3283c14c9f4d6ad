"""Speed of ``analyze`` on actors trained or kept elsewhere, side by side in one run: the paper's
grid (141 x 141 starts, n = 200 steps, theta0 = 0, the reward as the value) for

1. the native agent (``agents/stable-direction``, loaded from its folder);
2. its ONNX export read back (``lyapunav.policies.onnx_policy``): MLP-shaped, so converted to
   the compiled path (an :class:`~lyapunav.policies.MLPPolicy`). Target: the native speed;
3. the same ONNX file through onnxruntime (``runtime="onnxruntime"``): a host callback per step
   for all starts;
4. a Stable-Baselines3 TD3 zip (trained a few hundred steps on the environment, with our actor's
   two hidden layers of 50), read without unpickling (:func:`lyapunav.policies.sb3_policy`): a
   compiled MLP policy too. Target: the native speed. Another agent, so its verdict is its own
   and its grid is not compared.

Each is timed end to end (``analyze()``, the result included) after one warm-up call (the
compilation, reported apart), in interleaved rounds so that load drifts hit them alike; the
ratios are to the native agent. Beside each: its verdict, and how far its Delta L grid is from
the native agent's (the compiled ONNX path gives the same arrays and operations: 0; onnxruntime
sums the layers in another order, and a start whose rollout then ends otherwise differs).

Run: ``python benchmarks/import_speed.py`` (``--help`` for options; needs the ``onnx`` and
``sb3`` extras; without SB3 its row is left out).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

from lyapunav import ENV_ID, analyze, load_agent
from lyapunav.onnx_export import export_actor
from lyapunav.policies import onnx_policy, sb3_policy

AGENT = Path(__file__).resolve().parents[1] / "agents" / "stable-direction"
HORIZON = 200
GRID_STEP = 0.1


def timed(function) -> tuple[float, float]:
    """(wall, CPU) seconds of one call."""
    wall, cpu = time.perf_counter(), time.process_time()
    function()
    return time.perf_counter() - wall, time.process_time() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3, help="timed rounds")
    parser.add_argument("--grid-step", type=float, default=GRID_STEP, help="m")
    parser.add_argument("--horizon", type=int, default=HORIZON)
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args()

    agent = load_agent(AGENT)
    with tempfile.TemporaryDirectory() as folder:
        path = export_actor(agent, Path(folder) / "actor.onnx")
        policies = {
            "native agent": agent,
            "ONNX, compiled": onnx_policy(path),
            "ONNX, onnxruntime": onnx_policy(path, runtime="onnxruntime"),
        }
        zip_path = sb3_td3_zip(Path(folder) / "td3.zip")
        if zip_path is not None:
            policies["SB3 TD3 zip"] = sb3_policy(zip_path)
        results, compile_s = {}, {}
        for name, policy in policies.items():
            wall, _ = timed(lambda p=policy, n=name: results.__setitem__(n, run(p, args)))
            compile_s[name] = wall
        times: dict[str, list[tuple[float, float]]] = {name: [] for name in policies}
        for _ in range(args.repeats):
            for name, policy in policies.items():
                times[name].append(timed(lambda p=policy: run(p, args)))

    print(f"device: {jax.devices()[0]}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
    own = results["native agent"]
    print(
        f"analyze(), {own.x.size} x {own.y.size} starts, n = {args.horizon}, "
        f"{args.repeats} rounds after a warm-up (first call: with compilation)"
    )
    native = statistics.median(wall for wall, _ in times["native agent"])
    report: dict = {"grid": [int(own.x.size), int(own.y.size)], "horizon": args.horizon}
    for name, pairs in times.items():
        walls, cpus = [wall for wall, _ in pairs], [cpu for _, cpu in pairs]
        result = results[name]
        same_agent = not name.startswith("SB3")
        differences = np.abs(result.lyapunov_increment - own.lyapunov_increment)
        largest = float(np.nanmax(differences)) if same_agent else float("nan")
        apart = int(np.count_nonzero(differences > 1e-5)) if same_agent else -1
        row = {
            "first_call_s": compile_s[name],
            "wall_min_s": min(walls),
            "wall_median_s": statistics.median(walls),
            "cpu_median_s": statistics.median(cpus),
            "x_native_median": statistics.median(walls) / native,
            "verdict": result.verdict,
            "violating": result.statistics["violating"],
            "largest_increment_difference": largest,
            "starts_beyond_1e-5": apart,
        }
        report[name] = row
        print(
            f"  {name:18s} first {row['first_call_s']:7.2f} s; wall min {row['wall_min_s']:.3f} "
            f"s, median {row['wall_median_s']:.3f} s ({row['x_native_median']:.2f}x native); "
            f"CPU {row['cpu_median_s']:.2f} s; {row['verdict']}, {row['violating']} violating, "
            f"Delta L within {largest:.1e} of the native ({apart} starts beyond 1e-5)"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")


def sb3_td3_zip(path: Path) -> Path | None:
    """A TD3 agent of Stable-Baselines3 trained briefly on the environment, saved as SB3 saves
    it; None without SB3."""
    try:
        import gymnasium as gym
        from stable_baselines3 import TD3
        from stable_baselines3.common.logger import Logger
    except ImportError:
        print("Stable-Baselines3 is not installed: its row is left out")
        return None
    model = TD3("MlpPolicy", gym.make(ENV_ID), policy_kwargs={"net_arch": [50, 50]}, seed=0)
    model.set_logger(Logger(folder=None, output_formats=[]))
    model.learn(300)
    model.save(path)
    return path


def run(policy, args):
    return analyze(policy, grid_step=args.grid_step, horizon=args.horizon, progress=False)


if __name__ == "__main__":
    main()

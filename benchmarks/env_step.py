"""Environment speed: one ``NavigationEnv.step``, and batched ``step`` + ``reward`` throughput.

The paper reports 1.9922e-4 s to get one observation during training in MATLAB (Sec. 3); the
target is at least 10x below that. Run: ``python benchmarks/env_step.py [--states 1000000]``.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import gymnasium as gym
import jax
import numpy as np

import lyapunav
from lyapunav import Scenario, dynamics
from lyapunav.env.navigation import NavigationEnv

PAPER_SECONDS_PER_OBSERVATION = 1.9922e-4


def time_env_steps(env: gym.Env, repeats: int, steps: int) -> float:
    """Median over ``repeats`` of the mean time of one step in a run of ``steps`` steps."""
    rng = np.random.default_rng(0)
    actions = rng.uniform(-math.pi, math.pi, size=(steps, 1)).astype(np.float32)
    per_step = []
    for _ in range(repeats):
        env.reset(options={"state": (7.0, 7.0, 0.0)})
        start = time.perf_counter()
        for action in actions:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset(options={"state": (7.0, 7.0, 0.0)})
        per_step.append((time.perf_counter() - start) / steps)
    return statistics.median(per_step)


def batched_throughput(count: int, repeats: int) -> float:
    """States per second of one jitted ``dynamics.step`` + ``dynamics.reward`` over ``count``."""
    scenario = Scenario.paper()

    @jax.jit
    def step_and_reward(states, actions):
        next_states = dynamics.step(scenario, states, actions)
        return next_states, dynamics.reward(scenario, next_states[..., :2])

    rng = np.random.default_rng(1)
    states = jax.device_put(rng.uniform(0.5, 13.5, (count, 3)).astype(np.float32))
    actions = jax.device_put(rng.uniform(-math.pi, math.pi, count).astype(np.float32))
    jax.block_until_ready(step_and_reward(states, actions))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(step_and_reward(states, actions))
        times.append(time.perf_counter() - start)
    return count / statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--states", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args()

    bare = NavigationEnv()
    time_env_steps(bare, 1, 200)  # compile and warm up
    bare_step = time_env_steps(bare, args.repeats, args.steps)
    made = gym.make(lyapunav.ENV_ID)
    time_env_steps(made, 1, 200)
    made_step = time_env_steps(made, args.repeats, args.steps)
    throughput = batched_throughput(args.states, args.repeats)

    print(f"device: {jax.devices()[0].device_kind}, jax {jax.__version__}")
    print(f"NavigationEnv.step, bare:            median {bare_step:.3e} s/step")
    print(f"NavigationEnv.step, gymnasium.make:  median {made_step:.3e} s/step")
    print(f"paper (MATLAB):                      {PAPER_SECONDS_PER_OBSERVATION:.3e} s/observation")
    print(
        f"  ratio paper / ours: bare {PAPER_SECONDS_PER_OBSERVATION / bare_step:.1f}x, "
        f"with wrappers {PAPER_SECONDS_PER_OBSERVATION / made_step:.1f}x (target >= 10x)"
    )
    print(f"batched step + reward over {args.states:,} states: {throughput:.3e} states/s")


if __name__ == "__main__":
    main()

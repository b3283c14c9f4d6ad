"""Training throughput: our compiled DDPG against Stable-Baselines3's DDPG, in one process.

Both train on the paper's scenario with the same algorithmic work per environment step: one
gradient step on a mini-batch of 128 after every step (train_freq=1, gradient_steps=1), an actor
of 50-50 hidden units, a critic of about the same size (ours: Table 1, 301 parameters; SB3's
Q-network [10, 10, 10] on the concatenated observation and action, 291 parameters), OU noise and
a 1e6 replay buffer. SB3 steps our Gymnasium environment (``lyapunav/Navigation-v0``); we step the
functional environment inside the compiled program. Compilation and SB3's first updates are warm-up,
not timed. Reported: environment steps per second (agent steps per second, summed over agents, for
the population), the median of ``--repeats`` interleaved measurements, and the ratios to SB3.

Targets: one agent >= 10x SB3; a population of 16 >= 15x SB3 in agent steps per second.

SB3's DDPG is also measured on our vector env (``gymnasium.make_vec``, N environments in one
compiled call, through the SB3 ``VecEnv`` adapter :func:`lyapunav.env.sb3_vec.sb3_vec_env`,
with ``VecMonitor`` for SB3's episode statistics) against the plain env (SB3's ``DummyVecEnv`` of
one ``Monitor``-wrapped env, what SB3 makes of a Gymnasium env): with 1 environment (the same
algorithm: the env's cost per step), and with ``--sb3-envs`` environments against a
``DummyVecEnv`` of as many plain envs (one gradient step per vector step, as SB3 does with
``train_freq=1, gradient_steps=1``: 1/N of the single env's updates per transition, so those two
compare collection, not the single-env algorithm). Reported in environment steps (transitions)
per second.

Run: ``python benchmarks/train_throughput.py [--repeats 3] [--population 16] [--sb3-envs 16]
[--json out.json]``. PyTorch gets one thread (``--torch-threads``): on this 2-core machine that is
SB3's fastest setting.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import gymnasium as gym
import jax
import numpy as np

import lyapunav
from lyapunav.env.sb3_vec import sb3_vec_env
from lyapunav.training.ddpg import DDPG
from lyapunav.training.presets import Preset
from lyapunav.training.xla import use_fast_cpu_settings

TARGET_SINGLE = 10.0
TARGET_POPULATION = 15.0


def ours(population: int, steps: int, chunk: int) -> tuple[callable, int]:
    """A timed run of our trainer: returns (run, agent steps per call) after warm-up."""
    trainer = DDPG(Preset.shipped("tuned"), "paper")
    holder = {"state": trainer.init_population(list(range(population)))}
    holder["state"], _ = trainer.run(holder["state"], chunk)  # compile + fill a batch
    jax.block_until_ready(holder["state"])

    def run() -> None:
        for _ in range(steps // chunk):
            holder["state"], log = trainer.run(holder["state"], chunk)
        jax.block_until_ready((holder["state"], log))

    return run, (steps // chunk) * chunk * population


def sb3_env(kind: str, num_envs: int):
    """What SB3's DDPG steps: ``plain``, our Gymnasium env (SB3 wraps it in a ``DummyVecEnv``
    of one ``Monitor``-wrapped env), or ``dummy`` (a ``DummyVecEnv`` of ``num_envs`` of them) or
    ``vector`` (our vector env, ``SAME_STEP`` autoreset, through the SB3 adapter)."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecMonitor

    if kind == "plain":
        return gym.make(lyapunav.ENV_ID)
    if kind == "dummy":
        return make_vec_env(lyapunav.ENV_ID, n_envs=num_envs, seed=0)
    same_step = gym.vector.AutoresetMode.SAME_STEP
    vector = gym.make_vec(lyapunav.ENV_ID, num_envs=num_envs, autoreset_mode=same_step)
    return VecMonitor(sb3_vec_env(vector))


def stable_baselines(
    steps: int, threads: int, kind: str = "plain", num_envs: int = 1
) -> tuple[callable, int]:
    """A timed run of SB3's DDPG on our environment (:func:`sb3_env`), after warm-up."""
    import torch
    from stable_baselines3 import DDPG as SB3DDPG
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise

    torch.set_num_threads(threads)
    env = sb3_env(kind, num_envs)
    model = SB3DDPG(
        "MlpPolicy",
        env,
        learning_rate=1e-3,
        buffer_size=1_000_000,
        learning_starts=128,
        batch_size=128,
        tau=1e-3,
        gamma=0.995,
        train_freq=1,
        gradient_steps=1,
        action_noise=OrnsteinUhlenbeckActionNoise(
            np.zeros(1), 0.1 * np.ones(1), theta=0.15, dt=0.1
        ),
        policy_kwargs={"net_arch": {"pi": [50, 50], "qf": [10, 10, 10]}},
        device="cpu",
        seed=0,
    )
    model.set_logger(Logger(folder=None, output_formats=[]))  # SB3's default makes a folder
    model.learn(1000)  # warm-up: buffer filling and the first updates

    def run() -> None:
        model.learn(steps, reset_num_timesteps=False)

    return run, steps


def measure(run, count: int) -> float:
    started = time.perf_counter()
    run()
    return count / (time.perf_counter() - started)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--population", type=int, default=16)
    parser.add_argument("--ours-steps", type=int, default=20_000, help="steps per repeat, 1 agent")
    parser.add_argument("--population-steps", type=int, default=3000, help="steps per agent")
    parser.add_argument("--sb3-steps", type=int, default=3000)
    parser.add_argument("--sb3-envs", type=int, default=16, help="N of the SB3 vector runs")
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    use_fast_cpu_settings()  # what `lyapunav train` uses; before JAX's first computation

    envs = args.sb3_envs
    runs = {
        "sb3": stable_baselines(args.sb3_steps, args.torch_threads),
        "sb3_vector_1": stable_baselines(args.sb3_steps, args.torch_threads, "vector", 1),
        f"sb3_dummy_{envs}": stable_baselines(args.sb3_steps, args.torch_threads, "dummy", envs),
        f"sb3_vector_{envs}": stable_baselines(args.sb3_steps, args.torch_threads, "vector", envs),
        "ours_1": ours(1, args.ours_steps, 2000),
        f"ours_{args.population}": ours(args.population, args.population_steps, 1000),
    }
    rates: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(args.repeats):  # interleaved, so that load changes hit every contender
        for name, (run, count) in runs.items():
            rates[name].append(measure(run, count))
    median = {name: statistics.median(values) for name, values in rates.items()}
    sb3 = median["sb3"]
    single, population = median["ours_1"], median[f"ours_{args.population}"]
    results = {
        "device": str(jax.devices()[0]),
        "cpu_count": os.cpu_count(),
        "sb3_steps_per_s": sb3,
        "ours_steps_per_s": single,
        "ours_population": args.population,
        "ours_population_agent_steps_per_s": population,
        "ratio_single": single / sb3,
        "ratio_population": population / sb3,
        "sb3_vector_1_steps_per_s": median["sb3_vector_1"],
        "sb3_envs": envs,
        f"sb3_dummy_{envs}_steps_per_s": median[f"sb3_dummy_{envs}"],
        f"sb3_vector_{envs}_steps_per_s": median[f"sb3_vector_{envs}"],
        "all_measurements": rates,
    }
    print(f"device: {results['device']}, {results['cpu_count']} CPUs, medians of {args.repeats}")
    print(f"{'trainer':<34}{'steps/s':>12}{'x SB3':>9}{'target':>9}")
    print(f"{'Stable-Baselines3 DDPG':<34}{sb3:>12,.0f}{1.0:>9.1f}")
    for label, rate, target in (
        ("lyapunav, 1 agent", single, TARGET_SINGLE),
        (f"lyapunav, {args.population} agents (agent steps)", population, TARGET_POPULATION),
    ):
        verdict = "ok" if rate / sb3 >= target else "MISSED"
        print(f"{label:<34}{rate:>12,.0f}{rate / sb3:>9.1f}{target:>8.0f}x {verdict}")
    print(f"\n{'SB3 DDPG on':<44}{'steps/s':>12}{'x plain, same N':>17}")
    for label, name, reference in (
        ("the plain env (DummyVecEnv of 1)", "sb3", "sb3"),
        ("the vector env, 1 env", "sb3_vector_1", "sb3"),
        (f"{envs} plain envs (DummyVecEnv of {envs})", f"sb3_dummy_{envs}", f"sb3_dummy_{envs}"),
        (f"the vector env, {envs} envs", f"sb3_vector_{envs}", f"sb3_dummy_{envs}"),
    ):
        ratio = median[name] / median[reference]
        print(f"{label:<44}{median[name]:>12,.0f}{ratio:>17.2f}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(results, handle, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())

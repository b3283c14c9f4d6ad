"""Training throughput: our compiled DDPG against Stable-Baselines3's DDPG and the JAX peers, in
one process.

All train on the paper's scenario with the same algorithmic work per environment step: one
gradient step on a mini-batch of 128 after every step (train_freq=1, gradient_steps=1), an actor
of 50-50 hidden units, a critic of about the same size (ours: Table 1, 301 parameters; the
others' Q-network [10, 10, 10] on the concatenated observation and action, 291 parameters), a 1e6
replay buffer and the same learn rates, discount and target smoothing. SB3 steps our Gymnasium
environment (``lyapunav/Navigation-v0``); we step the functional environment inside the compiled
program. Compilation and the first updates are warm-up, not timed. Reported: environment steps per
second (agent steps per second, summed over agents, for the populations), the median of
``--repeats`` interleaved measurements, and the ratios to SB3.

Targets: one agent >= 10x SB3; a population of 16 >= 15x SB3 in agent steps per second.

The JAX peers, where installed (each row is skipped with the reason printed when its library is
missing):

- **SBX** (``sbx-rl``, Stable-Baselines3 in JAX): its DDPG on our Gymnasium env, configured as
  SB3's (OU noise, one critic). SB3's loop, JAX networks and updates.
- **rejax** on the gymnax interface of the functional env (:mod:`lyapunav.env.gymnax_env`): the
  whole training compiled, as ours. rejax has no DDPG: its TD3 with DDPG's settings
  (``policy_delay=1``, no target policy noise), which keeps TD3's twin critics (its update
  unpacks two) and explores with Gaussian noise (std 0.1, the OU sigma of the others); actor and
  critic as SB3's (ReLU). One agent, and a population of ``--population`` agents (``jax.vmap``
  over seeds, as rejax trains many). rejax draws each mini-batch without replacement with
  ``jax.random.choice(p=...)`` over the whole buffer, a cost per gradient step that grows with
  the buffer's length: so also one agent with rejax's default buffer (131,072 transitions, more
  than the benchmark stores), fewer steps per repeat for rejax (``--rejax-steps``,
  ``--rejax-population-steps``).

SB3's DDPG is also measured on our vector env (``gymnasium.make_vec``, N environments in one
compiled call, through the SB3 ``VecEnv`` adapter :func:`lyapunav.env.sb3_vec.sb3_vec_env`,
with ``VecMonitor`` for SB3's episode statistics) against the plain env (SB3's ``DummyVecEnv`` of
one ``Monitor``-wrapped env, what SB3 makes of a Gymnasium env): with 1 environment (the same
algorithm: the env's cost per step), and with ``--sb3-envs`` environments against a
``DummyVecEnv`` of as many plain envs (one gradient step per vector step, as SB3 does with
``train_freq=1, gradient_steps=1``: 1/N of the single env's updates per transition, so those two
compare collection, not the single-env algorithm). Reported in environment steps (transitions)
per second.

Its environment, a virtual environment of its own (rejax 0.1.3 needs gymnax 0.0.9, whose step
returns the five values it unpacks; JAX, Flax, optax, numpy and Gymnasium as the project's tests
have them; PyTorch's CPU build), made outside the work tree, from the repository's root::

    python3 -m venv /tmp/lyapunav-bench
    /tmp/lyapunav-bench/bin/pip install -e '.[sb3,gymnax]' 'torch==2.13.0' \
        'stable-baselines3==2.9.2' 'sbx-rl==0.28.0' 'rejax==0.1.3' 'gymnax==0.0.9' \
        'jax==0.10.2' 'jaxlib==0.10.2' 'flax==0.12.8' 'optax==0.2.9' 'numpy==2.4.6' \
        'gymnasium==1.4.0'

Run: ``/tmp/lyapunav-bench/bin/python benchmarks/train_throughput.py [--repeats 3]
[--population 16] [--sb3-envs 16] [--json out.json]``. PyTorch gets one thread
(``--torch-threads``): on this 2-core machine that is SB3's fastest setting.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable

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

#: rejax's default replay buffer length (``ReplayBufferMixin.buffer_size``).
REJAX_DEFAULT_BUFFER = 131_072

#: SB3's and SBX's DDPG settings: the same work per step as ours (module docstring).
SB3_SETTINGS = {
    "learning_rate": 1e-3,
    "buffer_size": 1_000_000,
    "learning_starts": 128,
    "batch_size": 128,
    "tau": 1e-3,
    "gamma": 0.995,
    "train_freq": 1,
    "gradient_steps": 1,
    "policy_kwargs": {"net_arch": {"pi": [50, 50], "qf": [10, 10, 10]}},
    "seed": 0,
}

Run = tuple[Callable[[], None], int]  # (a timed run, agent steps per call)


def ours(population: int, steps: int, chunk: int) -> Run:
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


def ou_noise():
    from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise

    return OrnsteinUhlenbeckActionNoise(np.zeros(1), 0.1 * np.ones(1), theta=0.15, dt=0.1)


def warmed_up(model, steps: int) -> Run:
    """A timed run of ``steps`` steps of an SB3-style model, after its warm-up."""
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))  # SB3's default makes a folder
    model.learn(1000)  # warm-up: buffer filling and the first updates (and SBX's compilation)

    def run() -> None:
        model.learn(steps, reset_num_timesteps=False)

    return run, steps


def stable_baselines(steps: int, threads: int, kind: str = "plain", num_envs: int = 1) -> Run:
    """A timed run of SB3's DDPG on our environment (:func:`sb3_env`), after warm-up."""
    import torch
    from stable_baselines3 import DDPG as SB3DDPG

    torch.set_num_threads(threads)
    env = sb3_env(kind, num_envs)
    model = SB3DDPG("MlpPolicy", env, action_noise=ou_noise(), device="cpu", **SB3_SETTINGS)
    return warmed_up(model, steps)


def stable_baselines_jax(steps: int) -> Run:
    """A timed run of SBX's DDPG (``sbx-rl``) on our Gymnasium env, set as SB3's, after
    warm-up."""
    from sbx import DDPG as SBXDDPG

    env = gym.make(lyapunav.ENV_ID)
    model = SBXDDPG(
        "MlpPolicy", env, action_noise=ou_noise(), qf_learning_rate=1e-3, **SB3_SETTINGS
    )
    return warmed_up(model, steps)


def rejax_trainer(population: int, steps: int, chunk: int, buffer_size: int = 1_000_000) -> Run:
    """A timed run of rejax's TD3 as DDPG (module docstring) on the gymnax adapter, one agent or
    ``population`` of them in one ``jax.vmap``, ``chunk`` steps per compiled call, after
    warm-up."""
    import flax.linen as nn
    import rejax
    from rejax.networks import DeterministicPolicy, QNetwork

    from lyapunav.env.gymnax_env import LEGACY_STEP, NavigationGymnax

    if not LEGACY_STEP:
        raise ImportError("rejax 0.1.3 unpacks the five-value step of gymnax 0.0.x, not 1.x's six")
    env = NavigationGymnax()
    params = env.default_params
    algo = rejax.TD3.create(
        env=env,
        env_params=params,
        total_timesteps=chunk,  # one call of train: ``chunk`` steps
        eval_freq=chunk,
        skip_initial_evaluation=True,
        num_envs=1,
        learning_rate=1e-3,
        gamma=0.995,
        polyak=1.0 - 1e-3,
        buffer_size=buffer_size,
        fill_buffer=128,
        batch_size=128,
        exploration_noise=0.1,
        policy_delay=1,
        target_noise=0.0,
        target_noise_clip=0.0,
    )
    space = env.action_space(params)
    algo = algo.replace(
        actor=DeterministicPolicy(
            action_dim=1,
            action_range=(space.low, space.high),
            hidden_layer_sizes=(50, 50),
            activation=nn.relu,
        ),
        critic=QNetwork(hidden_layer_sizes=(10, 10, 10), activation=nn.relu),
        eval_callback=lambda algo, train_state, rng: (),  # no evaluation inside the timing
    )

    def train(train_state):
        return algo.train(train_state=train_state)[0]

    keys = jax.random.split(jax.random.key(0), population)
    if population == 1:
        train, state = jax.jit(train), jax.jit(algo.init_state)(keys[0])
    else:
        train, state = jax.jit(jax.vmap(train)), jax.jit(jax.vmap(algo.init_state))(keys)
    holder = {"state": train(state)}  # compile + fill the buffer
    jax.block_until_ready(holder["state"])

    def run() -> None:
        for _ in range(steps // chunk):
            holder["state"] = train(holder["state"])
        jax.block_until_ready(holder["state"])

    return run, (steps // chunk) * chunk * population


def measure(run: Callable[[], None], count: int) -> float:
    started = time.perf_counter()
    run()
    return count / (time.perf_counter() - started)


def optional(make: Callable[[], Run], name: str, skipped: dict[str, str]) -> Run | None:
    """The run of a contender whose library may be missing; None (and the reason) when it is."""
    try:
        return make()
    except ImportError as error:
        skipped[name] = str(error)
        return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--population", type=int, default=16)
    parser.add_argument("--ours-steps", type=int, default=20_000, help="steps per repeat, 1 agent")
    parser.add_argument("--population-steps", type=int, default=3000, help="steps per agent")
    parser.add_argument("--sb3-steps", type=int, default=3000)
    parser.add_argument("--sbx-steps", type=int, default=3000)
    parser.add_argument("--rejax-steps", type=int, default=2000, help="steps per repeat, 1 agent")
    parser.add_argument("--rejax-population-steps", type=int, default=200, help="per agent")
    parser.add_argument("--sb3-envs", type=int, default=16, help="N of the SB3 vector runs")
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    use_fast_cpu_settings()  # what `lyapunav train` uses; before JAX's first computation

    envs, population = args.sb3_envs, args.population
    runs = {
        "sb3": stable_baselines(args.sb3_steps, args.torch_threads),
        "sb3_vector_1": stable_baselines(args.sb3_steps, args.torch_threads, "vector", 1),
        f"sb3_dummy_{envs}": stable_baselines(args.sb3_steps, args.torch_threads, "dummy", envs),
        f"sb3_vector_{envs}": stable_baselines(args.sb3_steps, args.torch_threads, "vector", envs),
        "ours_1": ours(1, args.ours_steps, 2000),
        f"ours_{population}": ours(population, args.population_steps, 1000),
    }
    skipped: dict[str, str] = {}
    peers = {
        "sbx": lambda: stable_baselines_jax(args.sbx_steps),
        "rejax_1": lambda: rejax_trainer(1, args.rejax_steps, 1000),
        "rejax_1_default_buffer": lambda: rejax_trainer(
            1, args.rejax_steps, 1000, REJAX_DEFAULT_BUFFER
        ),
        f"rejax_{population}": lambda: rejax_trainer(
            population, args.rejax_population_steps, args.rejax_population_steps
        ),
    }
    for name, make in peers.items():
        run = optional(make, name, skipped)
        if run is not None:
            runs[name] = run
    rates: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(args.repeats):  # interleaved, so that load changes hit every contender
        for name, (run, count) in runs.items():
            rates[name].append(measure(run, count))
    median = {name: statistics.median(values) for name, values in rates.items()}
    sb3 = median["sb3"]
    single, many = median["ours_1"], median[f"ours_{population}"]
    results = {
        "device": str(jax.devices()[0]),
        "cpu_count": os.cpu_count(),
        "sb3_steps_per_s": sb3,
        "ours_steps_per_s": single,
        "ours_population": population,
        "ours_population_agent_steps_per_s": many,
        "ratio_single": single / sb3,
        "ratio_population": many / sb3,
        "sb3_vector_1_steps_per_s": median["sb3_vector_1"],
        "sb3_envs": envs,
        f"sb3_dummy_{envs}_steps_per_s": median[f"sb3_dummy_{envs}"],
        f"sb3_vector_{envs}_steps_per_s": median[f"sb3_vector_{envs}"],
        **{f"{name}_steps_per_s": median[name] for name in peers if name in median},
        **{f"ratio_{name}": median[name] / sb3 for name in peers if name in median},
        "skipped": skipped,
        "all_measurements": rates,
    }
    print(f"device: {results['device']}, {results['cpu_count']} CPUs, medians of {args.repeats}")
    print(f"{'trainer':<44}{'steps/s':>12}{'x SB3':>9}{'target':>9}")
    print(f"{'Stable-Baselines3 DDPG':<44}{sb3:>12,.0f}{1.0:>9.1f}")
    rows = (
        ("SBX DDPG (sbx-rl, SB3 in JAX)", "sbx", None),
        ("rejax TD3 as DDPG, 1 agent", "rejax_1", None),
        ("rejax TD3 as DDPG, 1 agent, 131,072 buffer", "rejax_1_default_buffer", None),
        (f"rejax TD3 as DDPG, {population} agents (agent steps)", f"rejax_{population}", None),
        ("lyapunav, 1 agent", "ours_1", TARGET_SINGLE),
        (f"lyapunav, {population} agents (agent steps)", f"ours_{population}", TARGET_POPULATION),
    )
    for label, name, target in rows:
        if name in skipped:
            print(f"{label:<44}  skipped: {skipped[name]}")
            continue
        rate = median[name]
        verdict = (
            ""
            if target is None
            else f"{target:>8.0f}x " + ("ok" if rate / sb3 >= target else "MISSED")
        )
        print(f"{label:<44}{rate:>12,.0f}{rate / sb3:>9.1f}{verdict}")
    for peer, label in (("sbx", "SBX"), ("rejax_1", "rejax")):
        if peer in median:
            print(f"lyapunav, 1 agent: {single / median[peer]:.1f}x {label}'s steps/s")
    if f"rejax_{population}" in median:
        ratio = many / median[f"rejax_{population}"]
        print(f"lyapunav, {population} agents: {ratio:.1f}x rejax's agent steps/s")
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

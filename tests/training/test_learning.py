"""The learning test: the default preset learns to navigate the paper's map, from every seed.

Two seeds train together, as a user trains them: ``lyapunav train --seeds 2 --steps 100000`` in
a subprocess, with the command's own CPU settings (the suite's processes run without them), the
default preset (``td3``), the default scenario (the paper's) and the default stability tracking
(every 50 episodes, 0.5 m grid), which the preset's ``training.tracked_focus`` follows: 100,000
environment steps each (a third of the preset's budget). Each seed's ``best-stable`` agent, the
one the training keeps, is then judged as ``benchmarks/preset_outcomes.py`` judges presets, on
a 0.5 m grid at n = 200 (strict conventions, the outcome of how each rollout ended, SPEC.md): it
must end at the goal from at least 80% of the feasible starts. An untrained agent ends there from
almost none. Measured with the tracked focus at 0.9 (279 s of training, both cores busy with
other work): the ``best-stable`` agents 92.2% and 94.7% (from 94,852 and 96,269 steps), the
``last`` 95.7% and 95.5%; at 0.75: 95.3% and 96.9%, the ``last`` 96.2% and 96.7%. Before,
without the focus and the tracking, the ``last`` agents: 83-92% (heading ignored), 85.1% and
86.5% reading it, and in the suite's process, without the command's settings, 84.5-89.4%
on two machines (CPUs differ in the last bits of XLA's arithmetic, and a training's trajectory
with them, so the margin covers a fresh draw of both seeds). With the whole budget (300,000
steps) the preset's ``best-stable`` agents reach the goal from 97.4-99.9% of the 0.1 m grid's
feasible starts, 8 seeds of 8 (README).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import pytest

import lyapunav
from lyapunav.training.presets import DEFAULT_PRESET, Preset

SEEDS = 2
STEPS = 100_000
THRESHOLD = 0.80


def goal_share(agent, scenario) -> float:
    """The share of the feasible starts of a 0.5 m grid whose rollout ends at the goal."""
    result = lyapunav.analyze(agent, scenario, grid_step=0.5, horizon=200, progress=False)
    counts = result.statistics["outcomes_all_feasible"]
    return counts["goal"] / sum(counts.values())


@pytest.mark.slow
def test_the_default_preset_navigates_the_papers_map_from_every_seed(tmp_path):
    assert Preset.resolve(None).name == DEFAULT_PRESET == "td3"
    scenario = lyapunav.Scenario.paper()
    out = tmp_path / "run"
    command = [sys.executable, "-m", "lyapunav", "train", "--seeds", str(SEEDS), "--steps"]
    command += [str(STEPS), "--out", str(out), "--checkpoint-every", "0"]
    environment = {name: value for name, value in os.environ.items() if name != "XLA_FLAGS"}
    subprocess.run([*command, "--no-tensorboard", "--quiet"], check=True, env=environment)
    followed = json.loads((out / "run.json").read_text())["tracked_focus"]
    assert followed["share"] == Preset.resolve(None).training.tracked_focus > 0
    last = [lyapunav.load_agent(out / f"seed-{seed}" / "last") for seed in range(SEEDS)]
    assert [agent.metadata["steps"] for agent in last] == [STEPS] * SEEDS
    agents = [lyapunav.load_agent(out / f"seed-{seed}" / "best-stable") for seed in range(SEEDS)]
    assert all(0 < agent.metadata["steps"] <= STEPS for agent in agents)
    assert all(agent.scenario == scenario for agent in agents)  # the default scenario
    networks = agents[0].networks
    actor, critic = networks.init(jax.random.key(0))
    untrained = lyapunav.Agent(actor, critic, scenario, networks=networks)
    assert goal_share(untrained, scenario) < 0.2
    shares = {seed: goal_share(agent, scenario) for seed, agent in enumerate(agents)}
    assert min(shares.values()) >= THRESHOLD, shares

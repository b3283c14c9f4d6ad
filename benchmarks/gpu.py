"""The GPU against the CPU, side by side in one process: population training and the analysis.

Each case runs on every device of ``--devices`` (default: the CPU and, where JAX finds one, the
GPU), compiled first (a warm-up call, not timed), then timed; the table gives both and the ratio
CPU time / GPU time (the speed-up).

1. **Training** (``--populations``, default 16, 64, 256): that many agents of the default preset
   (``td3``) on the paper's map in one compiled program (``DDPG.run``, a population as ``train
   --seeds K`` trains it), agent steps per second (summed over the agents) over ``--chunks``
   chunks of ``--chunk-steps`` steps, after one warm-up chunk. The replay buffers hold
   ``--buffer`` transitions each (Table 3's 1e6 would need 11 GB for 256 agents). Target on one
   GPU: >= 100,000 agent steps per second for 256 agents.
2. **The paper's grid** (0.1 m, 141 x 141 starts, n = 200, strict conventions) with the shipped
   agent (``agents/stable-direction``): seconds, median of ``--repeats``. Target: < 0.1 s.
3. **The 0.01 m grid** (1401 x 1401 starts) at theta0 = 0: seconds.
4. **An 8-heading sweep at 0.05 m** (281 x 281 x 8 starts): seconds.
5. ``--fine-sweep``: **the 0.01 m grid at 8 headings** (15.7 million rollouts), on the GPU only
   (about 8 times case 3 on the CPU: most of an hour on 2 cores). Target: < 60 s.

Run, on a machine with an NVIDIA GPU and ``pip install 'lyapunav[cuda]'``::

    python benchmarks/gpu.py --fine-sweep --json gpu.json

Without a GPU it measures the CPU alone (the ratios then say "not measured"). ``--cases`` picks
cases by name (training, paper, fine, sweep, fine-sweep).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import jax
import numpy as np

from lyapunav import Scenario, analyze, load_agent
from lyapunav.training.ddpg import DDPG
from lyapunav.training.presets import Preset

AGENT = Path(__file__).resolve().parents[1] / "agents" / "stable-direction"
#: Analysis cases: (name, grid step in m, headings or None).
GRIDS = {"paper": (0.1, None), "fine": (0.01, None), "sweep": (0.05, 8), "fine-sweep": (0.01, 8)}


def devices(names: list[str]) -> dict[str, jax.Device]:
    """The devices asked for that JAX finds, by name (cpu, gpu); the others are reported."""
    found = {}
    for name in names:
        try:
            found[name] = jax.devices({"cpu": "cpu", "gpu": "cuda"}[name])[0]
        except RuntimeError:
            print(f"{name}: JAX finds no such device here; its rows say 'not measured'")
    return found


def training_rate(population: int, args: argparse.Namespace) -> float:
    """Agent steps per second of ``population`` agents in one compiled program."""
    preset = Preset.shipped("td3").with_overrides({"agent.experience_buffer_length": args.buffer})
    trainer = DDPG(preset, Scenario.paper())
    state = trainer.init_population(list(range(population)))
    state, _ = trainer.run(state, args.chunk_steps)  # compiles; the warm-up chunk
    jax.block_until_ready(state)
    began = time.perf_counter()
    for _ in range(args.chunks):
        state, log = trainer.run(state, args.chunk_steps)
    jax.block_until_ready((state, log))
    return population * args.chunk_steps * args.chunks / (time.perf_counter() - began)


def analysis_seconds(grid_step: float, headings: int | None, args: argparse.Namespace) -> float:
    """Seconds of one analysis of the shipped agent (median of ``--repeats``, after a warm-up)."""
    agent = load_agent(AGENT)
    options = {"grid_step": grid_step, "horizon": 200, "headings": headings, "progress": False}
    if args.chunk_size:
        options["chunk_size"] = args.chunk_size
    analyze(agent, **options)  # compiles
    times = []
    for _ in range(args.repeats):
        began = time.perf_counter()
        analyze(agent, **options)
        times.append(time.perf_counter() - began)
    return statistics.median(times)


def measure(case: str, device_name: str, args: argparse.Namespace) -> list[dict]:
    rows = []
    if case == "training":
        for population in args.populations:
            rate = training_rate(population, args)
            rows.append({"case": f"training, {population} agents", "device": device_name,
                         "value": rate, "unit": "agent steps/s"})  # fmt: skip
            print(f"{device_name}: {population} agents: {rate:,.0f} agent steps/s", flush=True)
        return rows
    grid_step, headings = GRIDS[case]
    seconds = analysis_seconds(grid_step, headings, args)
    name = f"{grid_step:g} m grid" + (f", {headings} headings" if headings else "")
    print(f"{device_name}: {name}: {seconds:.3f} s", flush=True)
    return [{"case": name, "device": device_name, "value": seconds, "unit": "s"}]


def shown(value: float | None, unit: str) -> str:
    if value is None:
        return "not measured"
    return f"{value:.3f} s" if unit == "s" else f"{value:,.0f} {unit}"


def table(rows: list[dict]) -> list[dict]:
    """One line per case: the CPU's and the GPU's figure and the speed-up."""
    cases: dict[str, dict] = {}
    for row in rows:
        cases.setdefault(row["case"], {"case": row["case"], "unit": row["unit"]})
        cases[row["case"]][row["device"]] = row["value"]
    print("| case | CPU | GPU | GPU speed-up |")
    print("|---|---|---|---|")
    for entry in cases.values():
        cpu, gpu, unit = entry.get("cpu"), entry.get("gpu"), entry["unit"]
        speedup = None
        if cpu is not None and gpu is not None:
            speedup = cpu / gpu if unit == "s" else gpu / cpu
        entry["speedup"] = speedup
        ratio = "not measured" if speedup is None else f"{speedup:.1f}x"
        print(f"| {entry['case']} | {shown(cpu, unit)} | {shown(gpu, unit)} | {ratio} |")
    return list(cases.values())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--devices", default="cpu,gpu")
    parser.add_argument("--cases", default="training,paper,fine,sweep")
    parser.add_argument(
        "--fine-sweep", action="store_true", help="also the 0.01 m grid at 8 headings (GPU only)"
    )
    parser.add_argument("--populations", default="16,64,256")
    parser.add_argument("--chunk-steps", type=int, default=500)
    parser.add_argument("--chunks", type=int, default=2)
    parser.add_argument("--buffer", type=int, default=200_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--chunk-size",
        type=int,
        default=0,
        help="starts per compiled analysis call (0: the default)",
    )
    parser.add_argument("--json", help="also write the rows to this file")
    args = parser.parse_args(argv)
    args.populations = [int(part) for part in args.populations.split(",")]
    cases = args.cases.split(",") + (["fine-sweep"] if args.fine_sweep else [])
    unknown = [case for case in cases if case != "training" and case not in GRIDS]
    if unknown:
        parser.error(f"--cases: unknown {', '.join(unknown)}")
    found = devices(args.devices.split(","))
    rows = []
    for case in cases:
        for name, device in found.items():
            if case == "fine-sweep" and name == "cpu":
                continue
            with jax.default_device(device):
                rows.extend(measure(case, name, args))
    lines = table(rows)
    if args.json:
        document = {"args": vars(args), "devices": {k: str(v) for k, v in found.items()},
                    "jax": jax.__version__, "rows": lines}  # fmt: skip
        Path(args.json).write_text(json.dumps(document, indent=2, default=np.asarray))
    return 0


if __name__ == "__main__":
    sys.exit(main())

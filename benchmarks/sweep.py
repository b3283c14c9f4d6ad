"""A sweep on a local Ray against the same trials one after another.

Writes a 4-trial sweep (a grid over two batch sizes and two discount factors of a preset, one
seed per trial, ``--steps`` environment steps, judged on the paper's grid), then runs
``lyapunav sweep`` on it in fresh processes, on Ray (``cpus = 1`` per trial: as many at once as
the machine has cores) and with ``--serial``, ``--repeats`` times each, alternating, and reports
the wall times, their ratio, and whether both found the same figures for every trial.

Needs Ray (``pip install 'lyapunav[ray]'``). Run:
``python benchmarks/sweep.py [--steps 20000] [--preset tuned] [--repeats 1] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SWEEP = """
name = "benchmark"
presets = ["{preset}"]
seeds = [0]
steps = {steps}

[space]
"agent.mini_batch_size" = [32, 64]
"agent.discount_factor" = [0.99, 0.995]

[analysis]
grid_step = 0.1
horizon = 200

[resources]
cpus = 1
"""


def timed_sweep(sweep_file: Path, out: Path, serial: bool) -> tuple[float, dict]:
    """The wall time of ``lyapunav sweep`` in a fresh process, and its sweep.json."""
    command = [sys.executable, "-m", "lyapunav", "sweep", str(sweep_file), "--out", str(out)]
    command += ["--quiet", *(["--serial"] if serial else [])]
    environment = {key: value for key, value in os.environ.items() if key != "XLA_FLAGS"}
    started = time.perf_counter()
    subprocess.run(command, check=True, env=environment, stdout=subprocess.DEVNULL)
    seconds = time.perf_counter() - started
    return seconds, json.loads((out / "sweep.json").read_text())


def figures(document: dict) -> list[tuple]:
    """Each trial's best agent's figures, in trial order."""
    found = []
    for entry in document["trials"]:
        best = (entry.get("result") or {}).get("best") or {}
        found.append((entry["status"], best.get("violating"), best.get("goal_share")))
    return found


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="per agent and trial")
    parser.add_argument("--preset", default="tuned")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--json", type=Path, help="write the figures here")
    args = parser.parse_args(argv)
    walls: dict[str, list[float]] = {"ray": [], "serial": []}
    found: dict[str, list] = {}
    with tempfile.TemporaryDirectory() as folder:
        sweep_file = Path(folder) / "sweep.toml"
        sweep_file.write_text(SWEEP.format(preset=args.preset, steps=args.steps))
        for repeat in range(args.repeats):
            for mode in ("ray", "serial"):
                out = Path(folder) / f"{mode}-{repeat}"
                seconds, document = timed_sweep(sweep_file, out, mode == "serial")
                walls[mode].append(seconds)
                found[mode] = figures(document)
                print(f"{mode}: {seconds:.1f} s, trials {found[mode]}", flush=True)
    ray, serial = statistics.median(walls["ray"]), statistics.median(walls["serial"])
    same = found["ray"] == found["serial"]
    print(
        f"4 trials of {args.steps:,} steps ({args.preset}), {os.cpu_count()} cores: "
        f"serial {serial:.1f} s, Ray {ray:.1f} s, speed-up {serial / ray:.2f}x; "
        f"the same figures: {same}"
    )
    if args.json is not None:
        result = {"steps": args.steps, "preset": args.preset, "cores": os.cpu_count(),
                  "walls": walls, "speedup": serial / ray, "same_figures": same}  # fmt: skip
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())

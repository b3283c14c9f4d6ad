"""The main job, ``lyapunav reproduce``, as a new user runs it, against its targets.

Runs ``lyapunav reproduce [--quick] --out DIR`` in a fresh process (without a persistent
compilation cache, as for a user), then reads what it wrote and checks the targets of the
main job: with ``--quick``, at most 10 minutes of wall time on a 2-core machine, at least one
agent that meets the navigation objectives (goal or exit from >= 90% of the feasible starts),
one round of ``improve`` and its before/after in the summary, and a report of at most 5 MB;
without ``--quick``, at most 60 minutes and an agent that is stable with >= 99% goal (its report,
of 9 agents, is not held to the size). Prints the
stages' times, each agent's row (verdict under each convention, violating starts, goal, exit,
collision) and the summary; exits 1 when a target is missed. With ``--browser`` it also opens
the report in headless Chromium offline (the browser test's ``report_in_browser``, from the
tests' helpers; needs playwright and Debian's chromium) and checks that it loads without a
console error or a request, with every figure and both surfaces of every agent drawn.

Run: ``python benchmarks/reproduce_study.py --quick --out /tmp/quick [--browser] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

MB = 1_000_000
TARGETS = {
    True: {"minutes": 10, "report_mb": 5, "goal_or_exit": 0.90},
    False: {"minutes": 60, "goal": 0.99},
}


def run(out: Path, quick: bool) -> float:
    """The wall time of ``lyapunav reproduce`` in a fresh process, without a persistent
    compilation cache (as the command runs for a user: it compiles every program)."""
    command = [sys.executable, "-m", "lyapunav", "reproduce", "--out", str(out)]
    command += ["--quick"] if quick else []
    environment = {
        key: value
        for key, value in os.environ.items()
        if key not in ("JAX_COMPILATION_CACHE_DIR", "XLA_FLAGS")
    }
    started = time.perf_counter()
    subprocess.run(command, check=True, env=environment)
    return time.perf_counter() - started


def judged(out: Path, quick: bool, wall_s: float) -> dict:
    """What the run reached, against its targets."""
    comparison = json.loads((out / "comparison.json").read_text())
    reproduction = json.loads((out / "reproduce.json").read_text())
    rows = comparison["agents"]
    size = (out / "report.html").stat().st_size
    targets = TARGETS[quick]
    checks = {"wall time": wall_s <= 60 * targets["minutes"]}
    if quick:
        checks["report size"] = size <= targets["report_mb"] * MB
        checks["an agent navigates"] = any(
            row["navigation_share"] >= targets["goal_or_exit"] for row in rows
        )
        guided = reproduction["improve"]
        checks["one round of improve"] = guided is not None and guided["rounds"] >= 1
        checks["before/after in the summary"] = any(
            text.startswith("Guided training") for text in comparison["summary"]
        )
    else:
        checks["a stable agent with 99% goal"] = any(
            row["stable"] and row["outcomes"]["goal"] >= targets["goal"] for row in rows
        )
    return {
        "quick": quick,
        "wall_s": wall_s,
        "timings": reproduction["timings"],
        "report_bytes": size,
        "agents": [
            {
                "name": row["name"],
                "verdict": row["verdict"],
                "other_verdict": (row.get("cross_check") or {}).get("verdict"),
                "violations": row["violations"],
                "counted": row["counted"],
                **{key: row["outcomes"][key] for key in ("goal", "exit", "collision", "none")},
            }
            for row in rows
        ],
        "summary": comparison["summary"],
        "improve": reproduction["improve"],
        "checks": checks,
    }


def browser_checks(out: Path, names: list[str]) -> dict[str, bool]:
    """The report as headless Chromium shows it, offline (``report_in_browser``)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from helpers import report_in_browser

    seen = report_in_browser(out / "report.html")
    return {
        "no console error, no request": seen["errors"] == [] and seen["requests"] == [],
        "both surfaces of every agent": seen["surfaces"] == seen["plots"] == 2 * len(names),
        "every figure loaded": all(natural > 0 for natural, _, _ in seen["images"]),
        "every agent in the summary table": all(name in seen["summary"] for name in names),
    }


def show(result: dict) -> None:
    print(f"wall time {result['wall_s']:.0f} s; report {result['report_bytes'] / MB:.2f} MB")
    print("stages: " + ", ".join(f"{k[:-2]} {v:.0f} s" for k, v in result["timings"].items()))
    print("| agent | verdict (strict) | verdict (paper) | violating | goal | exit | collision |")
    print("|---|---|---|---|---|---|---|")
    for row in result["agents"]:
        shares = " | ".join(f"{100 * row[key]:.1f}%" for key in ("goal", "exit", "collision"))
        print(
            f"| {row['name']} | {row['verdict']} | {row['other_verdict']} | "
            f"{row['violations']:,} of {row['counted']:,} | {shares} |"
        )
    print("\n".join(result["summary"]))
    for name, passed in result["checks"].items():
        print(f"{'pass' if passed else 'FAIL'}: {name}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, required=True, help="a new folder")
    parser.add_argument("--json", type=Path, help="write the result here")
    parser.add_argument("--browser", action="store_true", help="open the report in Chromium")
    args = parser.parse_args()
    wall_s = run(args.out, args.quick)
    result = judged(args.out, args.quick, wall_s)
    if args.browser:
        names = [row["name"] for row in result["agents"]]
        result["checks"].update(browser_checks(args.out, names))
    show(result)
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0 if all(result["checks"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())

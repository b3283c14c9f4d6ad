"""``lyapunav analyze`` and ``lyapunav simulate``: the Lyapunov analysis and trajectories."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from lyapunav.analysis.analyze import analyze
from lyapunav.analysis.conventions import CONVENTION_MEANINGS, OUTCOME_RULES, freezes
from lyapunav.analysis.headings import parse_headings
from lyapunav.analysis.options import AnalysisOptions, OptionError
from lyapunav.analysis.result import LyapunovAnalysis
from lyapunav.analysis.search import Falsification
from lyapunav.analysis.store import is_analysis_folder
from lyapunav.cli.common import (
    AgentArgument,
    ConventionsOption,
    DeviceOption,
    ScenarioOption,
    option_error,
    policy_and_scenario,
)
from lyapunav.errors import AnalysisError
from lyapunav.files import check_output_folder, replaced_folder
from lyapunav.plots import (
    FIGURE_FORMATS,
    save_figure,
    trajectories_figure,
    trajectory_values_figure,
    write_analysis_figures,
)
from lyapunav.training.xla import select_device
from lyapunav.trajectories import Trajectories, checked_steps, simulate, trajectory_starts

console = Console()

StartOption = Annotated[
    list[str] | None,
    typer.Option(
        "--start",
        help="A start X,Y,THETA (m, m, rad; THETA may be left out: 0). Repeat for more.",
    ),
]


def parse_start(text: str) -> tuple[float, float, float]:
    """'X,Y,THETA' or 'X,Y' as three finite numbers."""
    parts = [part.strip() for part in text.split(",")]
    try:
        numbers = [float(part) for part in parts]
    except ValueError:
        numbers = []
    if len(numbers) == 2:
        numbers.append(0.0)
    if len(numbers) != 3 or not all(math.isfinite(number) for number in numbers):
        raise option_error(
            "--start", f"{text!r} is not X,Y,THETA (three numbers separated by commas)"
        )
    return tuple(numbers)


def _figure_path(out: Path) -> None:
    if out.suffix.lower() not in FIGURE_FORMATS:
        raise option_error("--out", f"must end in one of {', '.join(FIGURE_FORMATS)}")


def _value(entry: dict[str, Any]) -> str:
    if entry["value"] is None:
        return "-"
    x, y = entry["at"]
    return f"{entry['value']:.6g} at ({x:g}, {y:g})"


def summary_table(result: LyapunovAnalysis) -> Table:
    """The verdict and the statistics of an analysis, as the paper reports them (Sec. 3)."""
    statistics = result.statistics
    colour = "green" if result.stable else "red"
    table = Table(title="Lyapunov analysis (Eq. 19)", show_header=False)
    table.add_column(style="bold")
    table.add_column()
    parameters = result.parameters
    over = f" (over {result.headings.count} headings)" if result.headings is not None else ""
    table.add_row("verdict", f"[{colour}]{result.verdict}[/{colour}]{over}")
    table.add_row("scenario", f"{result.scenario.name} ({result.scenario.source})")
    table.add_row(
        "grid",
        f"{result.x.size} x {result.y.size} starts, step {parameters['grid_step']:g} m, "
        f"theta0 = {parameters['theta0']:g} rad",
    )
    table.add_row(
        "horizon, value",
        f"n = {parameters['horizon']} steps, {parameters['value']}, "
        f"MaxReward = {parameters['max_reward']:g}",
    )
    table.add_row("conventions", f"{result.conventions}: {CONVENTION_MEANINGS[result.conventions]}")
    table.add_row("outcome rule", f"{result.outcome_rule}: {OUTCOME_RULES[result.outcome_rule]}")
    counted_infeasible = " (counted)" if result.conventions == "paper" else ""
    table.add_row(
        "starts",
        f"{statistics['counted']} counted, {statistics['peak']} in the target peak (L <= 0), "
        f"{statistics['infeasible']} infeasible{counted_infeasible}",
    )
    fraction = statistics["violating_fraction"]
    table.add_row(
        "violating (L <= 0 or Delta L >= 0)",
        f"{statistics['violating']}"
        + (f" ({100 * fraction:.2f}% of counted)" if fraction is not None else "")
        + f", {statistics['zones']} zones, {statistics['violating_area_m2']:.4g} m^2",
    )
    table.add_row("max L", _value(statistics["lyapunov"]["max"]))
    table.add_row("min L", _value(statistics["lyapunov"]["min"]))
    table.add_row("max Delta L", _value(statistics["lyapunov_increment"]["max"]))
    table.add_row("min Delta L", _value(statistics["lyapunov_increment"]["min"]))
    outcomes = statistics["outcomes"]
    table.add_row("outcomes (counted)", ", ".join(f"{k} {v}" for k, v in outcomes.items()))
    if statistics.get("reached") is not None:
        share = statistics["reached_share_of_feasible"]
        table.add_row(
            "passed the goal radius",
            f"{statistics['reached']}"
            + (f" ({100 * share:.2f}% of feasible)" if share is not None else ""),
        )
    if statistics.get("mean_steps_to_goal") is not None:
        table.add_row("mean steps to goal", f"{statistics['mean_steps_to_goal']:.1f}")
    for label, text in beyond_rows(result):
        table.add_row(label, text)
    table.add_row("time", f"{result.elapsed_s:.2f} s")
    return table


def beyond_rows(result: LyapunovAnalysis) -> list[tuple[str, str]]:
    """The rows of the summary for the sections beyond the grid that the result holds."""
    rows = []
    if result.headings is not None:
        sweep = result.headings
        worst = sweep.worst_heading
        rows.append(
            (
                f"headings ({sweep.count})",
                f"verdict over all headings: {sweep.verdict}; "
                f"{int(result.violating.sum())} of {int(result.counted.sum())} positions "
                f"violate at some heading; worst heading theta0 = {sweep.theta[worst]:.4g} rad "
                f"({int(sweep.violating[worst].sum())} violating); outcomes over all "
                f"headings: {', '.join(f'{k} {v}' for k, v in sweep.outcomes().items())}",
            )
        )
    if result.profile is not None:
        rows.append(("horizon profile", result.profile.statement()))
    if result.certificate is not None:
        rows.append(("certificate", result.certificate.statement()))
    if result.counterexamples is not None:
        rows.append(("counterexamples", result.counterexamples.statement()))
    return rows


def zones_table(result: LyapunovAnalysis, count: int = 5) -> Table:
    """The worst violation zones."""
    table = Table(title=f"Violation zones (worst {min(count, len(result.zones))})")
    for column in ("zone", "cells", "area m^2", "x range", "y range", "worst Delta L", "at"):
        table.add_column(column)
    for zone in result.zones[:count]:
        x_min, x_max, y_min, y_max = zone.bbox
        table.add_row(
            str(zone.id),
            str(zone.cells),
            f"{zone.area_m2:.4g}",
            f"{x_min:g} .. {x_max:g}",
            f"{y_min:g} .. {y_max:g}",
            f"{zone.worst_increment:.6g}",
            f"({zone.worst_at[0]:g}, {zone.worst_at[1]:g})",
        )
    return table


def counterexample_table(result: Falsification, count: int = 10) -> Table:
    """The worst counterexamples to Eq. 19 that the search found."""
    table = Table(
        title=f"Counterexamples to Eq. 19 (worst {min(count, len(result.counterexamples))})"
    )
    for column in ("#", "x", "y", "theta", "L", "Delta L", "outcome", "end step"):
        table.add_column(column, justify="right")
    for rank, example in enumerate(result.counterexamples[:count], start=1):
        x, y, theta = example.start
        table.add_row(
            str(rank),
            f"{x:.4f}",
            f"{y:.4f}",
            f"{theta:.4f}",
            f"{example.lyapunov:.6g}",
            f"{example.lyapunov_increment:.6g}",
            example.outcome,
            str(example.end_step),
        )
    return table


#: The options of ``lyapunav analyze`` whose messages name their flag first (``--headings: ...``);
#: the others name it themselves (``grid_step (--grid-step) must be > 0 m``).
FLAGS = {
    "headings": "--headings",
    "random_starts": "--random-starts",
    "confidence": "--confidence",
    "counterexamples": "--counterexamples",
}


def analysis_options(flags: dict[str, str], **values: Any) -> AnalysisOptions:
    """A command's options, checked once before any work: a bad option of ``flags`` (by name)
    is one line after its flag, the others as :class:`AnalysisOptions` words them."""
    try:
        return AnalysisOptions(**values)
    except OptionError as exc:
        if exc.option not in flags:
            raise
        raise option_error(flags[exc.option], _flag_problem(exc)) from None


def _flag_problem(exc: OptionError) -> str:
    """The problem of an option as the command line words it after the flag."""
    if exc.option == "random_starts":
        return f"N must be > 0, got {exc.value}"
    return str(exc).removeprefix("headings: ")


#: Why ``--out`` is refused: it is not missing, empty, or an earlier analysis (replaced whole).
OUT_PROBLEM = (
    "--out is not empty and holds no earlier analysis (analysis.json) to replace; "
    "give a new or empty folder"
)


def analyze_command(
    agent: AgentArgument,
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the result and figures.")],
    scenario: ScenarioOption = None,
    grid_step: Annotated[float, typer.Option(help="Spacing of the grid of starts, m.")] = 0.1,
    horizon: Annotated[int, typer.Option(help="n, the steps of the closed loop (Eq. 19).")] = 200,
    theta0: Annotated[float, typer.Option(help="Start heading of every grid start, rad.")] = 0.0,
    value: Annotated[
        str, typer.Option(help="reward (Sec. 2.3) or critic (Q(s, pi(s)), Figure 4).")
    ] = "reward",
    max_reward: Annotated[
        float | None, typer.Option(help="MaxReward of Eq. 19 (default: the scenario's).")
    ] = None,
    conventions: ConventionsOption = "strict",
    start: Annotated[
        list[str] | None,
        typer.Option(
            "--start",
            help="Start X,Y,THETA of a trajectory drawn in the figures (Figures 8, 9, 14); "
            "repeat for more (default: a lattice of free starts).",
        ),
    ] = None,
    figure_format: Annotated[
        str, typer.Option("--format", help="Figure format: png, svg or pdf.")
    ] = "png",
    chunk_size: Annotated[int, typer.Option(help="Starts per compiled call.")] = 32768,
    headings: Annotated[
        str | None,
        typer.Option(
            help="Heading sweep: K (theta0 + 2 pi k / K) or a list of headings in rad, e.g. "
            "0,1.5708,3.1416; the verdict is then over all headings."
        ),
    ] = None,
    horizon_profile: Annotated[
        bool,
        typer.Option(
            "--horizon-profile", help="Also Eq. 19 at every n <= horizon, from the same rollout."
        ),
    ] = False,
    random_starts: Annotated[
        int | None,
        typer.Option(help="N random starts over the feasible area: a statistical certificate."),
    ] = None,
    confidence: Annotated[
        float | None,
        typer.Option(help="Confidence of the certificate, in (0, 1) (default 0.99)."),
    ] = None,
    random_headings: Annotated[
        bool,
        typer.Option("--random-headings", help="Random starts over the headings too."),
    ] = False,
    counterexamples: Annotated[
        int | None,
        typer.Option(help="Rollouts for a counterexample search seeded from the grid."),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the random starts and the search.")] = 0,
    device: DeviceOption = None,
) -> None:
    """The Lyapunov analysis (Sec. 2.3, Eq. 19); see ANALYZE_HELP."""
    select_device(device)

    suffix = f".{figure_format.lower().lstrip('.')}"
    if suffix not in FIGURE_FORMATS:
        raise option_error("--format", "must be one of png, svg, pdf")
    check_output_folder(out, is_analysis_folder, AnalysisError, OUT_PROBLEM)
    starts = [parse_start(text) for text in start or []]
    options = analysis_options(
        FLAGS,
        grid_step=grid_step,
        horizon=horizon,
        theta0=theta0,
        value=value,
        max_reward=max_reward,
        conventions=conventions,
        chunk_size=chunk_size,
        progress=True,
        horizon_profile=horizon_profile,
        seed=seed,
        **beyond_options(headings, random_starts, confidence, random_headings, counterexamples),
    )
    policy, chosen = policy_and_scenario(agent, scenario)
    result = analyze(policy, chosen, options=options)
    trajectories = simulate(
        policy,
        starts or trajectory_starts(result.scenario, options.theta0),
        options.horizon,
        result.scenario,
        freeze=freezes(options.conventions),
    )
    with replaced_folder(out, is_analysis_folder, AnalysisError, OUT_PROBLEM) as folder:
        result.save(folder)
        written = write_analysis_figures(result, folder, trajectories, suffix)
    console.print(summary_table(result))
    if result.zones:
        console.print(zones_table(result))
    if result.counterexamples is not None and result.counterexamples.found:
        console.print(counterexample_table(result.counterexamples))
    console.print(
        f"wrote {out}/analysis.json, analysis.npz and {len(written)} figures", soft_wrap=True
    )


def beyond_options(
    headings: str | None,
    random_starts: int | None,
    confidence: float | None,
    random_headings: bool,
    counterexamples: int | None,
) -> dict[str, Any]:
    """The options beyond the grid as given on the command line: ``--headings`` parsed, and
    the flags that need ``--random-starts`` refused without it (one line, exit status 2)."""
    if random_starts is None and (confidence is not None or random_headings):
        flag = "--confidence" if confidence is not None else "--random-headings"
        raise option_error(flag, "needs --random-starts N")
    values: dict[str, Any] = {
        "random_starts": random_starts,
        "random_headings": random_headings,
        "counterexamples": counterexamples,
    }
    if headings is not None:
        values["headings"] = parse_headings(headings)
    if confidence is not None:
        values["confidence"] = confidence
    return values


def simulate_command(
    agent: AgentArgument,
    start: StartOption = None,
    steps: Annotated[int, typer.Option(help="Steps of the closed loop.")] = 200,
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Figure of the trajectories (.png, .svg, .pdf).")
    ] = Path("trajectories.png"),
    values: Annotated[
        Path | None,
        typer.Option(help="Also draw reward and L along the trajectories (Figure 8) here."),
    ] = None,
    scenario: ScenarioOption = None,
    device: DeviceOption = None,
) -> None:
    """Closed-loop trajectories from given starts; see SIMULATE_HELP."""
    select_device(device)

    if not start:
        raise option_error("--start", "give at least one start X,Y,THETA")
    starts = [parse_start(text) for text in start]
    _figure_path(out)
    if values is not None and values.suffix.lower() not in (".png", ".svg", ".pdf"):
        raise option_error("--values", "must end in .png, .svg or .pdf")
    steps = checked_steps(steps, "--steps")
    policy, chosen = policy_and_scenario(agent, scenario)
    trajectories = simulate(policy, starts, steps, chosen)
    save_figure(trajectories_figure(trajectories), out)
    if values is not None:
        save_figure(trajectory_values_figure(trajectories), values)
    console.print(trajectories_table(trajectories))
    console.print(f"wrote {out}" + (f" and {values}" if values else ""), soft_wrap=True)


def trajectories_table(trajectories: Trajectories) -> Table:
    """Per start: outcome, end step, final state, L(s_0) and Delta L (Eq. 19)."""
    table = Table(title=f"Trajectories (n = {trajectories.steps} steps)")
    for column in ("start", "outcome", "ended at step", "final state", "L(s0)", "Delta L"):
        table.add_column(column)
    lyapunov = trajectories.lyapunov()[:, 0]
    increment = trajectories.lyapunov_increment()
    for index in range(trajectories.states.shape[0]):
        start = trajectories.states[index, 0]
        final = trajectories.final_states[index]
        table.add_row(
            f"({start[0]:g}, {start[1]:g}, {start[2]:g})",
            str(trajectories.outcome[index]),
            str(int(trajectories.end_step[index])),
            f"({final[0]:.3f}, {final[1]:.3f}, {final[2]:.3f})",
            f"{lyapunov[index]:.6g}",
            f"{increment[index]:.6g}",
        )
    return table


ANALYZE_HELP = (
    "The Lyapunov analysis (Sec. 2.3, Eq. 19) from every start of a grid over the area.\n\n"
    "Writes OUT/analysis.json, OUT/analysis.npz and the figures (Figures 8-19 and the outcome "
    "map) and prints the verdict: stable when every counted start has L > 0 and Delta L < 0. "
    "OUT must be new, empty or an earlier analysis, which is then replaced whole.\n\n"
    "--conventions strict (the default) keeps a rollout that collides or leaves the area where "
    "it ended and leaves the infeasible starts out of the verdict; --conventions paper follows "
    "Figure 4 literally (all n steps whatever happens, infeasible starts counted), as the "
    "paper's tables imply.\n\n"
    "Beyond the grid: --headings sweeps the start heading (one compiled run; the verdict is then "
    "over all headings), --horizon-profile gives Eq. 19 at every n up to the horizon, "
    "--random-starts N gives a Clopper-Pearson bound on the violating share of the feasible "
    "area, and --counterexamples BUDGET searches between the grid points for starts that break "
    "Eq. 19; each adds its section to analysis.json and its figures."
)
SIMULATE_HELP = (
    "Closed-loop trajectories from given starts (Figures 9 and 14), where each ended and why; "
    "with --values also the reward and L along them (Figure 8)."
)


def register(root: typer.Typer) -> None:
    root.command("analyze", help=ANALYZE_HELP)(analyze_command)
    root.command("simulate", help=SIMULATE_HELP)(simulate_command)

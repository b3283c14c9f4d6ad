"""Run a sweep: its trials on Ray Tune (local by default, or a cluster), or one after another.

The sweep folder::

    <out>/sweep.json               the sweep file as resolved, every trial, its status and figures
    <out>/trials/trial-<nnn>/      each trial (lyapunav.sweeps.trial)
    <out>/ray/                     Ray Tune's own records of the last run
    <out>/compiled/                the XLA programs compiled by the sweep's processes, shared
    <out>/study.json, report.html  the report: the trials' table, the best trials compared
                                   (lyapunav.sweeps.report), rebuilt after every run

Ray runs each pending trial as a function trial with the sweep's resources (``cpus``, ``gpus``:
a share of a GPU is allowed), in parallel as far as they go; a worker runs trial after trial
(Ray's actor reuse), and every process reads and keeps the compiled programs in ``compiled/``,
so that a program is compiled once for the sweep rather than once per trial. A trial that fails
is recorded with its error and the others go on. ``resume``: the finished trials are kept; the
others run again, a killed one from its training checkpoint. The trials are known by their
number in the sweep file's expansion, so ``resume`` refuses a sweep file that expands
differently.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from lyapunav.errors import PresetError, located
from lyapunav.files import atomic_write, read_document, require_empty_folder, to_json
from lyapunav.sweeps.report import write_sweep_report
from lyapunav.sweeps.spec import SweepSpec, Trial, load_sweep, trials
from lyapunav.sweeps.trial import TRIAL_FILE, TRIAL_FORMAT, finished, run_trial
from lyapunav.training.xla import share_compiled_programs, use_fast_cpu_settings

SWEEP_FILE = "sweep.json"
SWEEP_FORMAT = "lyapunav-sweep"
FORMAT_VERSION = 1
#: The sweep's XLA programs, compiled once for all its processes (JAX's persistent cache).
COMPILED = "compiled"

Log = Callable[[str], None]


def run_sweep(
    sweep_file: str | Path,
    out: str | Path,
    *,
    resume: bool = False,
    address: str | None = None,
    serial: bool = False,
    log: Log | None = None,
) -> dict[str, Any]:
    """Run the sweep of ``sweep_file`` into ``out``; returns what sweep.json holds.

    ``serial``: the trials one after another in this process, without Ray; ``address``: the Ray
    cluster to join (default: a local Ray on this machine)."""
    say = log or (lambda _: None)
    spec, out = load_sweep(sweep_file), Path(out)
    planned = trials(spec)
    if resume:
        _check_same_trials(out, spec, planned)
    else:
        require_empty_folder(
            out, PresetError, "not empty (resume it with --resume, or choose another)"
        )
    _write(out, spec, planned, {})
    pending = [trial for trial in planned if not finished(out / "trials" / trial.name)]
    done = len(planned) - len(pending)
    say(f"{len(planned)} trials, {done} finished before, {len(pending)} to run")
    began = time.perf_counter()
    share_compiled_programs(out / COMPILED)
    errors = (
        _serial(spec, pending, out, say) if serial else _on_ray(spec, pending, out, address, say)
    )
    document = _write(out, spec, planned, errors, time.perf_counter() - began)
    report = write_sweep_report(out, document, rows(document), spec.compare)
    say("no trial finished: no report" if report is None else f"wrote {report}")
    return document


def _serial(spec: SweepSpec, pending: list[Trial], out: Path, say: Log) -> dict[str, str]:
    errors = {}
    for trial in pending:
        try:
            run_trial(spec, trial, out / "trials" / trial.name, say)
        except Exception as exc:  # a failed trial is recorded; the others go on
            errors[trial.name] = _error_line(exc)
            say(f"{trial.name}: failed: {errors[trial.name]}")
    return errors


def _on_ray(
    spec: SweepSpec, pending: list[Trial], out: Path, address: str | None, say: Log
) -> dict[str, str]:
    """The pending trials as Ray Tune function trials; the errors of those that failed."""
    try:
        import ray
        from ray import tune
    except ImportError:
        problem = "needs Ray: pip install 'lyapunav[ray]' (or --serial, one trial after another)"
        raise PresetError(located("lyapunav sweep", None, problem)) from None
    if not pending:
        return {}
    try:
        ray.init(address=address, ignore_reinit_error=True, include_dashboard=False,
                 log_to_driver=False, configure_logging=False)  # fmt: skip
    except (ConnectionError, RuntimeError, ValueError) as exc:
        problem = f"cannot start or join Ray ({_error_line(exc)})"
        raise PresetError(
            located("--address" if address else "lyapunav sweep", None, problem)
        ) from None
    by_name = {trial.name: trial for trial in pending}
    trainable = tune.with_parameters(
        _ray_trial,
        spec_data=spec.model_dump(),
        out=str(out.resolve()),
        trials={name: trial.to_dict() for name, trial in by_name.items()},
    )
    resources = {"cpu": spec.resources.cpus, "gpu": spec.resources.gpus}
    tuner = tune.Tuner(
        tune.with_resources(trainable, resources),
        param_space={"trial": tune.grid_search(sorted(by_name))},
        tune_config=tune.TuneConfig(reuse_actors=True),  # a worker's compiled programs stay
        run_config=tune.RunConfig(
            name="tune",
            storage_path=str((out / "ray").resolve()),
            verbose=0,
            failure_config=tune.FailureConfig(max_failures=0, fail_fast=False),
        ),
    )
    results = tuner.fit()
    errors = {}
    for result in results:
        name = (result.config or {}).get("trial")
        if result.error is not None and name is not None:
            errors[name] = _error_line(result.error)
            say(f"{name}: failed: {errors[name]}")
    return errors


def _ray_trial(config: dict[str, Any], spec_data: dict, out: str, trials: dict) -> None:
    """One trial in a Ray worker (the fast CPU settings first, as the commands set them)."""
    from ray import tune

    use_fast_cpu_settings()
    share_compiled_programs(Path(out) / COMPILED)
    spec = SweepSpec.model_validate(spec_data)
    entry = trials[config["trial"]]
    trial = Trial(int(entry["name"].removeprefix("trial-")), entry["preset"], entry["overrides"])
    document = run_trial(spec, trial, Path(out) / "trials" / trial.name)
    best = document["best"]
    tune.report({"violating": best["violating"], "goal_share": best["goal_share"] or 0.0})


def _error_line(exc: BaseException) -> str:
    """An error as one line: its message's last line (Ray wraps a trial's error with its
    traceback), or its type."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return lines[-1] if lines else type(exc).__name__


def _check_same_trials(out: Path, spec: SweepSpec, planned: list[Trial]) -> None:
    document = read_document(out / SWEEP_FILE, SWEEP_FORMAT, {FORMAT_VERSION}, PresetError)
    before = [entry["trial"] for entry in document.get("trials", [])]
    if before != [trial.to_dict() for trial in planned]:
        problem = "the sweep file expands to other trials than the sweep being resumed"
        raise PresetError(located(out / SWEEP_FILE, "trials", problem))


def _write(
    out: Path,
    spec: SweepSpec,
    planned: list[Trial],
    errors: dict[str, str],
    wall_s: float | None = None,
) -> dict[str, Any]:
    """sweep.json: the resolved sweep file and every trial with its status and figures."""
    entries = []
    for trial in planned:
        folder = out / "trials" / trial.name
        entry: dict[str, Any] = {"trial": trial.to_dict(), "folder": str(folder)}
        if finished(folder):
            result = read_document(folder / TRIAL_FILE, TRIAL_FORMAT, {1}, PresetError)
            entry.update(status="finished", result=result)
        elif trial.name in errors:
            entry.update(status="failed", error=errors[trial.name])
        else:
            entry.update(status="pending")
        entries.append(entry)
    document = {
        "format": SWEEP_FORMAT,
        "format_version": FORMAT_VERSION,
        "sweep": spec.model_dump(),
        "trials": entries,
        "wall_s": wall_s,
    }
    atomic_write(out / SWEEP_FILE, to_json(document))
    return document


def rows(document: dict[str, Any]) -> list[dict[str, Any]]:
    """The sweep's table: one row per trial (its preset and the values of the sweep's space,
    status, its best agent's figures, the improved agent's, time), best first (the best-stable
    order of its best agent)."""
    table = []
    varied = document["sweep"]["space"]
    for entry in document["trials"]:
        trial, result = entry["trial"], entry.get("result") or {}
        best, improved = result.get("best") or {}, result.get("improved") or {}
        table.append(
            {
                "trial": trial["name"],
                "preset": trial["preset"],
                "overrides": {key: trial["overrides"][key] for key in varied},
                "status": entry["status"]
                if entry["status"] != "failed"
                else f"failed: {entry['error']}",
                "agent": best.get("name"),
                "verdict": best.get("verdict"),
                "navigates": best.get("navigates"),
                "violating": best.get("violating"),
                "counted": best.get("counted"),
                "goal_share": best.get("goal_share"),
                "improved_verdict": improved.get("verdict"),
                "improved_violating": improved.get("violating"),
                "improved_goal_share": improved.get("goal_share"),
                "wall_s": result.get("wall_s"),
            }
        )
    return sorted(table, key=_order)


def _order(row: dict[str, Any]) -> tuple:
    if row["violating"] is None:
        return (2, 0, 0.0, row["trial"])
    return (
        0 if row["navigates"] else 1,
        row["violating"],
        -(row["goal_share"] or 0.0),
        row["trial"],
    )

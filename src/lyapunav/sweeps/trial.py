"""One trial of a sweep: train its configuration's seeds as one population, judge each seed's
``best-stable`` agent (``last`` where tracking kept none), optionally improve the best;
resumable.

The trial folder::

    <trial>/run/                   the training run (lyapunav.guided.runs), its checkpoints
    <trial>/judged/seed-<k>/       each seed's best-stable agent, analyzed
    <trial>/improved/              improve's folder of the best agent (with [improve])
    <trial>/trial.json             written last: the trial is finished when it exists; each
                                   agent's figures, and its analysis and training progress
                                   (relative to the trial folder)

A trial started again (``lyapunav sweep --resume``, or Ray retrying it) keeps a finished trial
as it is, continues its training from the run's checkpoint, and judges and improves again what
came after it.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from lyapunav.agent import load_agent
from lyapunav.errors import CheckpointError
from lyapunav.files import atomic_write, read_document, to_json
from lyapunav.guided import runs
from lyapunav.guided.improve import improve
from lyapunav.guided.judging import Judged, judge
from lyapunav.guided.tracking import TrackingSpec
from lyapunav.sweeps.spec import ImproveSpec, SweepSpec, Trial
from lyapunav.training.checkpoints import checkpoint_folder

TRIAL_FILE = "trial.json"
TRIAL_FORMAT = "lyapunav-trial"

Log = Callable[[str], None]


def finished(folder: Path) -> bool:
    return (folder / TRIAL_FILE).is_file()


def run_trial(
    spec: SweepSpec, trial: Trial, folder: Path, log: Log | None = None
) -> dict[str, Any]:
    """Run (or finish) one trial in ``folder``; returns what trial.json holds."""
    say = log or (lambda _: None)
    if finished(folder):
        return read_document(folder / TRIAL_FILE, TRIAL_FORMAT, {1}, CheckpointError)
    began = time.perf_counter()
    result = _trained(spec, trial, folder / "run")
    judged = [
        judge(
            f"{trial.name}/seed-{seed}/{_kind(result, seed)}",
            load_agent(result.agent_dir(seed, _kind(result, seed))),
            spec.analysis.grid_step,
            spec.analysis.horizon,
            folder / "judged" / f"seed-{seed}",
            spec.analysis.conventions,
        )
        for seed in spec.seeds
    ]
    chosen = 0
    for index, candidate in enumerate(judged):
        if candidate.better_than(judged[chosen]):
            chosen = index
    best = judged[chosen]
    say(f"{trial.name}: best {best.name}: {best.analysis.verdict}")
    rows = [
        _row(one, f"judged/seed-{seed}", f"run/seed-{seed}/progress.csv")
        for seed, one in zip(spec.seeds, judged, strict=True)
    ]
    document: dict[str, Any] = {
        "format": TRIAL_FORMAT,
        "format_version": 1,
        **trial.to_dict(),
        "seeds": list(spec.seeds),
        "agents": rows,
        "best": rows[chosen],
        "improved": None,
    }
    if spec.improve is not None:
        document["improved"] = _improved(spec.improve, spec, best, folder / "improved", trial)
    document["wall_s"] = time.perf_counter() - began
    atomic_write(folder / TRIAL_FILE, to_json(document))
    return document


def _kind(result: runs.TrainResult, seed: int) -> str:
    """The agent a seed is judged by: its ``best-stable`` one, or ``last`` where the tracking
    kept none (a run shorter than the tracking's first snapshot)."""
    return "best-stable" if result.agent_dir(seed, "best-stable").is_dir() else "last"


def _trained(spec: SweepSpec, trial: Trial, run_dir: Path) -> runs.TrainResult:
    """The trial's training run: continued from its checkpoint, or trained afresh."""
    if checkpoint_folder(run_dir) is not None:
        return runs.resume(run_dir, tensorboard=False)
    overrides = dict(trial.overrides)
    if spec.steps is not None:
        overrides["training.max_total_steps"] = spec.steps
    return runs.train(
        trial.preset,
        spec.scenario,
        out=run_dir,
        seeds=list(spec.seeds),
        overrides=overrides,
        tracking=TrackingSpec(),  # as lyapunav train: best-stable on the 0.5 m grid
        tensorboard=False,
    )


def _improved(
    options: ImproveSpec, spec: SweepSpec, best: Judged, out: Path, trial: Trial
) -> dict[str, Any]:
    """improve's best agent from the trial's best (an interrupted improve starts again)."""
    if out.exists():
        shutil.rmtree(out)
    result = improve(
        best.agent,
        out=out,
        rounds=options.rounds,
        steps=options.steps,
        grid_step=spec.analysis.grid_step,
        horizon=spec.analysis.horizon,
        conventions=spec.analysis.conventions,
        seed=1000 * (trial.number + 1),
    )
    row = _row(result.best, "improved/best/analysis", None)
    return {**row, "rounds": len(result.rounds), "stop": result.stop}


def _row(judged: Judged, analysis: str, progress: str | None) -> dict[str, Any]:
    """A judged agent's figures as the sweep's table lists them, and where its analysis and
    training progress are (relative to the trial folder)."""
    entry = judged.to_dict()
    keep = ("name", "path", "verdict", "navigates", "violating", "counted", "feasible")
    shares = {key: entry.get(key) for key in entry if key.endswith("_share")}
    files = {"analysis": analysis, "progress": progress}
    return {**{key: entry.get(key) for key in keep}, **shares, **files}

"""The logs of a training run: per seed, ``progress.csv`` (one row per finished episode) and
TensorBoard event files (the scalars as Stable-Baselines3 names them), appended between chunks.

As in Stable-Baselines3, ``rollout/ep_rew_mean`` and ``rollout/ep_len_mean`` are the means of the
return and the length of the last episodes (here over the preset's score-averaging window, the
moving average of Table 4, rather than SB3's 100 episodes), and ``time/fps`` is the agent's
environment steps per second of wall time since this process started training it.

The trainer writes the columns of :data:`PROGRESS_COLUMNS`; a run's between-chunks hooks
(:mod:`lyapunav.training.hooks`) add columns of their own after them, filled on the rows of the
episodes they log, and scalars of their own.
"""

from __future__ import annotations

import csv
import time
import warnings
from collections import deque
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lyapunav.files import atomic_write
from lyapunav.rollout import NONE, OUTCOMES
from lyapunav.training.ddpg import StepLog
from lyapunav.training.hooks import LogEntry

#: The trainer's columns of progress.csv.
PROGRESS_COLUMNS = (
    "episode",
    "total_steps",
    "episode_steps",
    "return",
    "average_return",
    "sigma",
    "outcome",
    "reached_goal",
    "wall_time",
)


class RunWarning(UserWarning):
    """A run folder was repaired (damaged log lines dropped) or a never-checkpointed run was
    started afresh."""


def episode_end(outcome: int) -> str:
    """How a finished episode ended, as progress.csv names it: ``collision`` or ``exit``
    (:data:`~lyapunav.rollout.OUTCOMES`), or ``truncated``: still running (``NONE``) when it
    reached the step limit (Table 4), the only other way an episode ends."""
    return "truncated" if outcome == NONE else OUTCOMES[outcome]


def host_logs(log: StepLog, episodes_after: np.ndarray) -> dict[str, np.ndarray]:
    """A chunk's step logs as numpy, with the episode number of every finished episode."""
    host = {name: np.asarray(value) for name, value in log._asdict().items()}
    done = host["episode_done"].astype(np.int64)
    # Episode numbers count up to the counter after the chunk.
    host["episodes"] = episodes_after[None] - np.cumsum(done[::-1], axis=0)[::-1] + done
    return host


class ProgressLogs:
    """Per-seed progress.csv and TensorBoard writers, appended between chunks.

    ``hook_columns``: the columns of each hook, in the order of the hooks; ``resume_steps`` and
    ``episodes`` (per seed): where a resumed run continues (later rows and events are dropped).
    """

    def __init__(
        self,
        run_dir: Path,
        seeds: Sequence[int],
        tensorboard: bool,
        hook_columns: Sequence[tuple[str, ...]] = (),
        resume_steps: Sequence[int] | None = None,
        episodes: Sequence[int] | None = None,
        window: int = 100,
    ):
        self.run_dir, self.seeds, self.tensorboard = run_dir, seeds, tensorboard
        self.resume_steps, self.episodes = resume_steps, episodes
        self.lengths = [deque[int](maxlen=window) for _ in seeds]  # for rollout/ep_len_mean
        self._opened = time.perf_counter()
        self._first_totals: np.ndarray | None = None  # for time/fps
        self.columns = PROGRESS_COLUMNS + tuple(name for names in hook_columns for name in names)
        self.slots: list[slice] = []  # where each hook's cells go in a row
        start = len(PROGRESS_COLUMNS)
        for names in hook_columns:
            self.slots.append(slice(start, start + len(names)))
            start += len(names)
        self._files: list[Any] = []
        self._writers: list[Any] = []

    def open(self) -> None:
        for index, seed in enumerate(self.seeds):
            folder = self.run_dir / f"seed-{seed}"
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / "progress.csv"
            if self.episodes is not None:
                truncate_csv(path, self.episodes[index], self.columns)
            new = not path.exists()
            if not new:
                self.lengths[index].extend(_episode_lengths(path))
            handle = path.open("a", newline="", encoding="utf-8")
            if new:
                csv.writer(handle).writerow(self.columns)
            self._files.append(handle)
            if self.tensorboard:
                from tensorboardX import SummaryWriter

                purge = None if self.resume_steps is None else int(self.resume_steps[index])
                self._writers.append(
                    SummaryWriter(str(folder / "tensorboard"), purge_step=purge, flush_secs=30)
                )
        self._opened = time.perf_counter()

    def write(
        self,
        logs: dict[str, np.ndarray],
        totals: np.ndarray,
        wall: float,
        found: Sequence[Mapping[int, LogEntry]] = (),
    ) -> None:
        """Rows and scalars for a chunk; ``totals`` are the step counters before it; ``found``:
        per hook, its entries per member, on the row of their episode."""
        steps = np.cumsum(logs["active"], axis=0) + totals[None]
        if self._first_totals is None:
            self._first_totals = np.array(totals)
        seconds = max(time.perf_counter() - self._opened, 1e-9)
        for index in range(len(self.seeds)):
            rows = np.flatnonzero(logs["episode_done"][:, index])
            writer = csv.writer(self._files[index])
            entries = self._entries(found, index)
            for row in rows:
                cells = self._row(logs, row, index, int(steps[row, index]), wall)
                episode = int(logs["episodes"][row, index])
                for slot, entry in entries:
                    if entry.episode == episode:
                        cells[slot] = entry.cells
                writer.writerow(cells)
            self._files[index].flush()
            lengths = []
            for row in rows:
                self.lengths[index].append(int(logs["episode_steps"][row, index]))
                lengths.append(float(np.mean(self.lengths[index])))
            if self._writers:
                _scalars(self._writers[index], logs, rows, index, steps, lengths)
                fps = (int(steps[-1, index]) - int(self._first_totals[index])) / seconds
                self._writers[index].add_scalar("time/fps", int(fps), int(steps[-1, index]))
                for _, entry in entries:
                    _entry_scalars(self._writers[index], entry)

    def write_start(self, found: Sequence[Mapping[int, LogEntry]], wall: float) -> None:
        """Rows of their own for what the hooks found before any training (the agent a run
        continues): its episode and step counter, the hooks' cells, nothing of the trainer's."""
        for index in range(len(self.seeds)):
            entries = self._entries(found, index)
            if not entries:
                continue
            cells: list[Any] = [""] * len(self.columns)
            cells[0], cells[1] = entries[0][1].episode, entries[0][1].total_steps
            cells[PROGRESS_COLUMNS.index("wall_time")] = f"{wall:.2f}"
            for slot, entry in entries:
                cells[slot] = entry.cells
            csv.writer(self._files[index]).writerow(cells)
            self._files[index].flush()
            if self._writers:
                for _, entry in entries:
                    _entry_scalars(self._writers[index], entry)

    def close(self) -> None:
        for handle in self._files:
            handle.close()
        for writer in self._writers:
            writer.close()

    def _entries(
        self, found: Sequence[Mapping[int, LogEntry]], index: int
    ) -> list[tuple[slice, LogEntry]]:
        return [
            (slot, by_member[index])
            for slot, by_member in zip(self.slots, found, strict=True)
            if index in by_member
        ]

    def _row(self, logs, row: int, index: int, total_steps: int, wall: float) -> list[Any]:
        return [
            int(logs["episodes"][row, index]),
            total_steps,
            int(logs["episode_steps"][row, index]),
            f"{float(logs['episode_return'][row, index]):.6g}",
            f"{float(logs['average_return'][row, index]):.6g}",
            f"{float(logs['sigma'][row, index]):.6g}",
            episode_end(int(logs["outcome"][row, index])),
            int(logs["reached_goal"][row, index]),
            f"{wall:.2f}",
            *[""] * (len(self.columns) - len(PROGRESS_COLUMNS)),
        ]


def truncate_csv(path: Path, episodes: int, columns: Sequence[str]) -> None:
    """Keep the header and the rows up to episode ``episodes`` (rows after the checkpoint go).

    Lines that are not rows (blank, garbage, a row cut short by a kill) are dropped with a
    :class:`RunWarning` naming them; a damaged header is written anew.
    """
    if not path.exists():
        return
    lines = path.read_text("utf-8", errors="replace").splitlines()
    header = ",".join(columns)
    if lines and lines[0].split(",", 1)[0] == columns[0]:
        header, first = lines[0], 2
        lines = lines[1:]
    else:
        first = 1
    width = len(header.split(","))
    kept, damaged = [header], []
    for number, line in enumerate(lines, start=first):
        episode = _row_episode(line, width)
        if episode is None:
            damaged.append(number)
        elif episode <= episodes:
            kept.append(line)
    if damaged or first == 1:
        _warn_repaired(path, damaged, header_missing=first == 1)
    atomic_write(path, "".join(f"{line}\r\n" for line in kept))


def _warn_repaired(path: Path, damaged: list[int], header_missing: bool) -> None:
    problems = ["header missing, written anew"] if header_missing else []
    if damaged:
        shown = ", ".join(str(number) for number in damaged[:5]) + ", ..." * (len(damaged) > 5)
        lines = "line" if len(damaged) == 1 else "lines"
        problems.append(f"dropped {lines} {shown} (not a row: blank, garbage or cut short)")
    warnings.warn(f"{path}: repaired: {'; '.join(problems)}", RunWarning, stacklevel=3)


def _row_episode(line: str, width: int) -> int | None:
    """The episode of a progress.csv row, or None if the line is not a whole row."""
    cells = next(csv.reader([line]), [])
    if len(cells) != width:
        return None
    try:
        return int(cells[0]) if int(cells[1]) >= 0 else None
    except ValueError:
        return None


def _episode_lengths(path: Path) -> list[int]:
    """The episode lengths logged in a progress.csv (a resumed run's window goes on from them)."""
    with path.open(newline="", encoding="utf-8") as handle:
        return [int(row["episode_steps"]) for row in csv.DictReader(handle) if row["episode_steps"]]


def _scalars(writer, logs, rows, index: int, steps: np.ndarray, lengths: list[float]) -> None:
    for row, length_mean in zip(rows, lengths, strict=True):
        step = int(steps[row, index])
        writer.add_scalar("rollout/ep_rew", float(logs["episode_return"][row, index]), step)
        writer.add_scalar("rollout/ep_rew_mean", float(logs["average_return"][row, index]), step)
        writer.add_scalar("rollout/ep_len", int(logs["episode_steps"][row, index]), step)
        writer.add_scalar("rollout/ep_len_mean", length_mean, step)
        writer.add_scalar("rollout/goal", int(logs["reached_goal"][row, index]), step)
        writer.add_scalar("train/sigma", float(logs["sigma"][row, index]), step)
    learned = logs["learned"][:, index]
    if learned.any():
        step = int(steps[-1, index])
        for name in ("critic_loss", "actor_loss", "q_value"):
            writer.add_scalar(f"train/{name}", float(logs[name][learned, index].mean()), step)


def _entry_scalars(writer, entry: LogEntry) -> None:
    for tag, value in entry.scalars.items():
        writer.add_scalar(tag, float(value), entry.total_steps)

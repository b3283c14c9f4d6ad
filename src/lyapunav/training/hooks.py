"""Between-chunks hooks: host code that a training run calls between its compiled chunks.

The trainer knows nothing of what a hook does. Before the first chunk and after each one, a hook
may look at the population's state (the weight snapshots, :mod:`lyapunav.training.snapshots`),
change what the program is asked for (the next snapshot, the kept weights), fill columns of its
own in progress.csv and add TensorBoard scalars; it keeps its settings in run.json and what it
holds on the host in the checkpoint, and it may save agents of its own next to ``last`` and
``best``. The stability tracking (:mod:`lyapunav.guided.tracking`) is such a hook.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lyapunav.training.ddpg import DDPG, TrainState


@dataclass(frozen=True)
class LogEntry:
    """What a hook logs for one agent: the cells of its progress.csv columns on the row of
    episode ``episode``, and TensorBoard scalars (tag: value) at step ``total_steps``.

    An entry found before the first chunk (a run that continues an agent) gets a row of its own.
    """

    episode: int
    total_steps: int
    cells: tuple[str, ...]
    scalars: Mapping[str, float] = field(default_factory=dict)


class ChunkHook:
    """A between-chunks hook; this base does nothing, a hook overrides what it needs."""

    #: The progress.csv columns it fills (after the trainer's; empty on the rows it leaves).
    columns: tuple[str, ...] = ()

    def settings(self) -> dict[str, Any]:
        """Its entries of run.json: what rebuilds it when the run is resumed."""
        return {}

    def begin(self, state: TrainState, continues_agent: bool) -> TrainState:
        """The state of a new run before its first checkpoint (a resumed run's checkpoint holds
        it); ``continues_agent``: the population starts from a trained agent."""
        return state

    def after_chunk(
        self, state: TrainState, trainer: DDPG
    ) -> tuple[TrainState, dict[int, LogEntry]]:
        """Called before the first chunk of a process and after every chunk: the state to go on
        with, and what to log, per member index of the population."""
        return state, {}

    def checkpoint(self, seeds: Sequence[int]) -> dict[str, Any]:
        """Its entries of the checkpoint's state.json: what it holds on the host."""
        return {}

    def restore(self, document: Mapping[str, Any], seeds: Sequence[int], source: Path) -> None:
        """Take back what :meth:`checkpoint` wrote (a :class:`~lyapunav.errors.CheckpointError`
        naming ``source`` where it is invalid)."""

    def save_agents(
        self, state: TrainState, index: int, folder: Path, metadata: dict[str, Any]
    ) -> None:
        """Save its own agents of member ``index`` in the seed's ``folder`` (``metadata``: what
        the trainer saves with its agents)."""

    def notes(self, index: int) -> dict[str, Any]:
        """What it reports of member ``index`` (:attr:`lyapunav.training.run.AgentStatus.notes`)."""
        return {}

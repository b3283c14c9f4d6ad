"""Checkpoints of a training run: everything needed to continue it, written so that a crash at
any instant leaves a whole one.

``<run>/checkpoint/current`` names the current checkpoint folder, e.g. ``000007/``, which holds
``state.safetensors`` (the population's state, every seed stacked: weights, targets, Adam
states, replay buffers trimmed to their filled rows, noise, episodes, PRNG keys, counters, score
windows, best weights, the start sampler's state and the weight snapshots) and ``state.json``
(format, version, the checksum of the tensors, and what the run and its hooks hold on the host).

A checkpoint is a new numbered folder, its two files flushed to the disk, the JSON (written last)
holding the checksum of the tensors; then ``current`` is replaced atomically to name it, and only
then are the older folders removed: a crash or a kill at any instant leaves a whole checkpoint,
the previous or the new one. A ``checkpoint/`` holding ``state.json`` itself (the one-folder
layout of earlier versions) is read too.
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path
from typing import Any

import jax
import numpy as np
import safetensors.numpy

from lyapunav.errors import CheckpointError, located
from lyapunav.files import atomic_write, read_document, to_json
from lyapunav.training.ddpg import TrainState

CHECKPOINT_FORMAT = "lyapunav-checkpoint"
#: The version of a run folder's files (run.json and the checkpoint's state.json).
FORMAT_VERSION = 1
CHECKPOINT_DIR = "checkpoint"
#: The file in ``checkpoint/`` that names the current checkpoint folder.
CHECKPOINT_POINTER = "current"
STATE_TENSORS = "state.safetensors"
STATE_JSON = "state.json"
#: The tensor names of the state's fields that the file names otherwise (the format's names for
#: the start sampler's state and the weight snapshots).
TENSOR_PREFIXES = {"starts": "focus", "snapshots": "tracking"}
#: The tensors that a run sets from its run.json after restoring (the member settings): those of
#: an earlier version's checkpoint, which has none, start as zeros.
RESET_ON_RESTORE = "member/"


def _tensor_name(path: tuple[Any, ...]) -> str:
    name = jax.tree_util.keystr(path, simple=True, separator="/")
    field, separator, rest = name.partition("/")
    return TENSOR_PREFIXES.get(field, field) + separator + rest


def _named(tree: Any) -> list[tuple[str, Any]]:
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return [(_tensor_name(path), leaf) for path, leaf in leaves]


def state_tensors(state: TrainState) -> dict[str, np.ndarray]:
    """The population's state as named numpy arrays; the buffers trimmed to their filled rows."""
    tensors = {name: np.asarray(leaf) for name, leaf in _named(state)}
    filled = int(np.max(np.asarray(state.buffer.size)))
    tensors["buffer/data"] = np.ascontiguousarray(tensors["buffer/data"][:, :filled])
    return tensors


def restore_state(tensors: dict[str, np.ndarray], template: TrainState, source: Path) -> TrainState:
    """The inverse of :func:`state_tensors`, checked against a template of the expected shapes."""
    leaves = []
    for name, expected in _named(template):
        if name not in tensors and name.startswith(RESET_ON_RESTORE):
            leaves.append(jax.numpy.zeros(expected.shape, expected.dtype))  # set from run.json
            continue
        if name not in tensors:
            raise CheckpointError(located(source, None, f"tensor '{name}' missing"))
        array = tensors[name]
        if name == "buffer/data":
            capacity = expected.shape[1]
            if array.ndim != 3 or array.shape[1] > capacity:
                raise CheckpointError(located(source, None, f"tensor '{name}' too large"))
            padding = np.zeros((array.shape[0], capacity - array.shape[1], array.shape[2]))
            array = np.concatenate([array, padding.astype(array.dtype)], axis=1)
        if array.shape != expected.shape or array.dtype != expected.dtype:
            problem = (
                f"tensor '{name}' is {array.dtype}{list(array.shape)}, "
                f"expected {expected.dtype}{list(expected.shape)}"
            )
            raise CheckpointError(located(source, None, problem))
        leaves.append(jax.numpy.asarray(array))
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(template), leaves)


# -- checkpoint folders -------------------------------------------------------------------------


def checkpoint_folder(run_dir: str | Path) -> Path | None:
    """The folder of a run's current checkpoint (``checkpoint/<n>/``), or None if it has none.

    A ``checkpoint/`` without the pointer but with ``state.json`` is the one-folder layout of
    earlier versions, read as it is.
    """
    root = Path(run_dir) / CHECKPOINT_DIR
    pointer = root / CHECKPOINT_POINTER
    try:
        name = pointer.read_text("utf-8").strip()
    except FileNotFoundError:
        return root if (root / STATE_JSON).exists() else None
    except (OSError, UnicodeDecodeError) as exc:
        raise CheckpointError(located(pointer, None, f"cannot read ({exc})")) from None
    if not name.isdigit() or not (root / name).is_dir():
        raise CheckpointError(located(pointer, None, f"names no checkpoint folder ({name!r})"))
    return root / name


def _next_checkpoint_number(root: Path) -> int:
    """One more than any checkpoint folder there, complete or left half-written by a crash."""
    numbers = [int(p.name) for p in root.iterdir() if p.name.isdigit()] if root.is_dir() else []
    return max(numbers, default=0) + 1


def _remove_stale_checkpoints(root: Path, current: str) -> None:
    """Remove every checkpoint but ``current``: older folders, half-written ones, temporary
    files and the files of the one-folder layout."""
    for entry in root.iterdir():
        if entry.name == current or entry.name == CHECKPOINT_POINTER:
            continue
        if entry.name.isdigit() and entry.is_dir():
            shutil.rmtree(entry)
        elif entry.name in (STATE_JSON, STATE_TENSORS) or entry.name.startswith("."):
            entry.unlink()


def write_checkpoint(run_dir: Path, state: TrainState, entries: dict[str, Any]) -> None:
    """Write a new checkpoint folder, then point ``checkpoint/current`` at it, then remove the
    older ones (the module's order); ``entries``: what state.json holds after the checksum."""
    root = run_dir / CHECKPOINT_DIR
    folder = root / f"{_next_checkpoint_number(root):06d}"
    data = safetensors.numpy.save(state_tensors(state))
    atomic_write(folder / STATE_TENSORS, data, durable=True)
    document = {
        "format": CHECKPOINT_FORMAT,
        "format_version": FORMAT_VERSION,
        "tensors": {"file": STATE_TENSORS, "sha256": hashlib.sha256(data).hexdigest()},
        **entries,
    }
    atomic_write(folder / STATE_JSON, to_json(document), durable=True)
    atomic_write(root / CHECKPOINT_POINTER, f"{folder.name}\n", durable=True)
    _remove_stale_checkpoints(root, folder.name)


def read_checkpoint(run_dir: Path, template: TrainState) -> tuple[TrainState, dict[str, Any], Path]:
    """The current checkpoint's state (shaped as ``template``), its state.json and that file's
    path; it must exist and match its checksum and the template."""
    folder = checkpoint_folder(run_dir)
    if folder is None:
        raise CheckpointError(located(run_dir / CHECKPOINT_DIR, None, "missing"))
    source = folder / STATE_JSON
    document = read_document(source, CHECKPOINT_FORMAT, {FORMAT_VERSION}, CheckpointError)
    path = folder / str(document.get("tensors", {}).get("file", STATE_TENSORS))
    try:
        data = path.read_bytes()
    except OSError:
        raise CheckpointError(located(path, None, "missing")) from None
    if hashlib.sha256(data).hexdigest() != document["tensors"].get("sha256"):
        problem = "does not match the sha256 in state.json (changed or half-written)"
        raise CheckpointError(located(path, None, problem))
    try:
        tensors = safetensors.numpy.load(data)
    except Exception as exc:  # a damaged file
        problem = f"not a valid safetensors file ({exc})"
        raise CheckpointError(located(path, None, problem)) from None
    return restore_state(tensors, template, path), document, source

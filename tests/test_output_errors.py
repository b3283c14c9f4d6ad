"""A full disk or a read-only folder: one line naming the path and the operating system's error,
a non-zero exit status and nothing half-written, for the commands that write results.

The folders are real tmpfs mounts (a root-only operation: the tests skip where mounting is not
allowed), since root ignores file permissions and a chmod would not stop it.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from helpers import SMALL_TRAINING
from lyapunav.cli import main
from lyapunav.errors import OutputError
from lyapunav.files import atomic_write

#: A small, fast training run.
TRAIN = ["train", "--steps", "100", *SMALL_TRAINING, "--quiet", "--no-tensorboard"]


@contextlib.contextmanager
def _mounted(folder: Path, options: str) -> Iterator[Path]:
    folder.mkdir()
    mount = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)], capture_output=True
    )
    if mount.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mount.stderr.decode().strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=False)


def _fill(folder: Path) -> None:
    """Write until the file system is full."""
    with contextlib.suppress(OSError), (folder / "filler").open("wb") as handle:
        while True:
            handle.write(b"\0" * 4096)
            handle.flush()


@pytest.fixture(params=["full", "read-only"])
def broken(request, tmp_path, monkeypatch) -> Iterator[tuple[Path, str]]:
    """A folder on a full disk or on a read-only file system, and the error's words."""
    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))  # train sets it when unset
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    if request.param == "full":
        with _mounted(tmp_path / "disk", "size=64k") as folder:
            _fill(folder)
            yield folder, "No space left on device"
    else:
        with _mounted(tmp_path / "disk", "ro,size=64k") as folder:
            yield folder, "Read-only file system"


@pytest.mark.parametrize(
    "command",
    [
        ["scenario", "show", "--out", "{out}/map.png"],
        ["simulate", "steer-to-target", "--start", "2,3,0", "--out", "{out}/paths.png"],
        ["analyze", "steer-to-target", "--grid-step", "1", "--horizon", "20", "--out", "{out}/a"],
        [*TRAIN, "--out", "{out}/run"],
    ],
    ids=["scenario-show", "simulate", "analyze", "train"],
)
def test_one_line_naming_the_path(broken, command, capsys):
    folder, words = broken
    before = sorted(folder.iterdir())
    status = main([part.format(out=folder) for part in command])
    error = capsys.readouterr().err.strip().splitlines()
    assert status != 0
    assert error[-1].startswith(f"lyapunav: error: {folder}/"), error
    assert words in error[-1]
    assert "Traceback" not in "\n".join(error)
    assert sorted(folder.iterdir()) == before  # nothing half-written, no temporary files


def test_atomic_write_names_the_file_and_keeps_the_old_one(tmp_path, monkeypatch):
    path = atomic_write(tmp_path / "result.json", "old")

    def no_space(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", no_space)
    with pytest.raises(
        OutputError, match=r"result\.json: cannot write \(No space left on device\)"
    ):
        atomic_write(path, "new")
    assert path.read_text() == "old"
    assert [entry.name for entry in tmp_path.iterdir()] == ["result.json"]

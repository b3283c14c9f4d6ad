"""Atomic writes (results appear whole or not at all, DESIGN.md, Conventions), the one JSON
writer and the one validated-model loader of TOML files."""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
import tomllib
from collections.abc import Callable, Collection, Iterator, Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from pydantic import BaseModel, ValidationError

from lyapunav.errors import LyapunavError, OutputError, located

#: The pydantic model a configuration file is validated into.
Model = TypeVar("Model", bound=BaseModel)


@contextlib.contextmanager
def atomic_path(path: str | Path, durable: bool = False) -> Iterator[Path]:
    """Yield a temporary path in the same folder; on success rename it onto ``path``.

    On an exception the temporary file is removed and ``path`` is left as it was. An operating
    system error (a full disk, a read-only folder) raises :class:`~lyapunav.errors.OutputError`
    naming ``path``. ``durable``: the file is flushed to the disk before the rename and the
    rename after it, so that a power cut leaves the old or the new content, never an empty file.
    """
    path = Path(path)
    with writing(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(
            dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix or ".tmp"
        )
        os.close(handle)
        os.chmod(temporary, 0o666 & ~_umask())  # as an ordinary open() would, not mkstemp's 0600
    try:
        with writing(path):
            yield Path(temporary)
            if durable:
                fsync(temporary)
            os.replace(temporary, path)
            if durable:
                fsync(path.parent)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise


@contextlib.contextmanager
def writing(path: Path) -> Iterator[None]:
    """Turn an operating system error while writing ``path`` into a one-line OutputError."""
    try:
        yield
    except OSError as exc:
        raise OutputError(located(path, None, f"cannot write ({os_problem(exc)})")) from None


def os_problem(exc: OSError) -> str:
    """The operating system's words for an error, e.g. ``No space left on device``."""
    return exc.strerror or str(exc) or type(exc).__name__


def fsync(path: str | Path) -> None:
    """Flush a file's or a folder's content (its entries) to the disk."""
    if os.name == "nt" and os.path.isdir(path):  # Windows cannot open a folder; NTFS journals
        return
    descriptor = os.open(path, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | Path, data: bytes | str, durable: bool = False) -> Path:
    """Write bytes or UTF-8 text to ``path`` atomically (``durable``: see :func:`atomic_path`)."""
    with atomic_path(path, durable) as temporary:
        if isinstance(data, str):
            temporary.write_text(data, encoding="utf-8")
        else:
            temporary.write_bytes(data)
    return Path(path)


def to_json(data: Any, end: str = "\n") -> str:
    """The JSON text of one of the project's documents, indented by 2, followed by ``end``.

    Strict JSON, readable by any parser: a NaN or infinite number becomes null (an undefined
    L or Delta L of Eq. 19, a share of no starts); numpy scalars and arrays become numbers and
    lists; an object with ``to_dict`` (a scenario, an input scaling) is written as that dict and
    a path as its text. Anything else raises TypeError.
    """
    return json.dumps(_json_ready(data), indent=2, allow_nan=False) + end


def _json_ready(value: Any) -> Any:
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.generic):
        return _json_ready(value.item())
    if isinstance(value, Mapping):
        return {_json_key(key): _json_ready(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(item) for item in value]
    if isinstance(value, np.ndarray):
        return _json_ready(value.tolist())
    if hasattr(value, "to_dict"):
        return _json_ready(value.to_dict())
    if isinstance(value, Path):
        return str(value)
    if value is None or isinstance(value, str | int):
        return value
    raise TypeError(f"cannot store {type(value).__name__} in a JSON file")


def _json_key(key: Any) -> Any:
    """A mapping's key as JSON writes it: text and plain numbers as they are (json's own rules),
    numpy scalars as the Python value."""
    return key.item() if isinstance(key, np.generic) else key


def read_document(
    path: str | Path,
    expected_format: str,
    versions: Collection[int],
    error: type[LyapunavError],
    missing: str = "missing",
) -> dict[str, Any]:
    """Read the JSON document of one of the project's file formats and check its ``format`` and
    ``format_version``; any problem raises ``error`` with a one-line message naming the file."""
    path = Path(path)
    try:
        document = json.loads(path.read_text("utf-8"))
    except FileNotFoundError:
        raise error(located(path, None, missing)) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise error(located(path, None, f"not valid JSON ({exc})")) from None
    if not isinstance(document, dict) or document.get("format") != expected_format:
        raise error(located(path, "format", f"not a {expected_format} file"))
    if document.get("format_version") not in versions:
        readable = ", ".join(str(version) for version in sorted(versions))
        plural = "s" if len(versions) > 1 else ""
        problem = (
            f"unsupported version {document.get('format_version')!r} "
            f"(this lyapunav reads version{plural} {readable})"
        )
        raise error(located(path, "format_version", problem))
    return document


def read_toml(path: str | Path, error: type[LyapunavError]) -> dict[str, Any]:
    """Read a TOML file; an unreadable file or invalid TOML raises ``error`` naming the file."""
    path = Path(path)
    try:
        text = path.read_text("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise error(located(path, None, f"cannot read file ({exc})")) from None
    return parse_toml(text, str(path), error)


def parse_toml(text: str, source: str, error: type[LyapunavError]) -> dict[str, Any]:
    """Parse TOML text; invalid TOML raises ``error`` naming ``source``."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(located(source, None, f"not valid TOML ({exc})")) from None


def load_model(
    source: str | Path, model_type: type[Model], error: type[LyapunavError], text: str | None = None
) -> Model:
    """A validated pydantic model from the TOML file ``source``, or from its ``text`` where it
    was read already (a file shipped inside the package): the one loader of the project's
    configuration files (scenarios, presets). Unreadable or invalid TOML and an invalid value
    raise ``error`` with a one-line message naming the file and the key."""
    data = read_toml(source, error) if text is None else parse_toml(text, str(source), error)
    return validate_model(data, model_type, error, str(source))


def validate_model(
    data: Any, model_type: type[Model], error: type[LyapunavError], source: str = "<memory>"
) -> Model:
    """``model_type`` validated from plain data read from ``source``; the first problem raises
    ``error`` as one line (:func:`validation_problem`)."""
    try:
        return model_type.model_validate(data)
    except ValidationError as exc:
        raise error(validation_problem(exc, source)) from None


def validation_problem(exc: ValidationError, source: str) -> str:
    """The first pydantic error as one line, ``FILE: key 'a.b[0].c': problem``."""
    error = exc.errors()[0]
    where = ""
    for part in error["loc"]:
        where += f"[{part}]" if isinstance(part, int) else (f".{part}" if where else str(part))
    kind = error["type"]
    if kind == "missing":
        problem = "missing"
    elif kind == "extra_forbidden":
        problem = "unknown key"
    elif kind == "finite_number":
        problem = "must be a finite number"
    elif kind in ("float_type", "int_type"):
        problem = f"must be a number, got {error.get('input')!r}"
    else:
        problem = error["msg"].removeprefix("Value error, ")
        if "input" in error and not isinstance(error["input"], dict):
            problem += f" (got {error['input']!r})"
    return located(source, where or None, problem)


def require_empty_folder(out: Path, error: type[Exception], problem: str) -> None:
    """Raise ``error("<out>: <problem>")`` unless ``out`` is missing or an empty folder, so that
    a command never writes into earlier results."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise error(f"{out}: {problem}")


def inside(
    folder: str | Path, name: object, error: type[LyapunavError], source: str | Path, key: str
) -> Path:
    """``folder / name`` for a path ``name`` read from the file ``source`` (under ``key``).

    One of our files may only name files of its own folder: an absolute path, a ``..`` that
    climbs out or a symbolic link that leads out raises ``error`` naming the file and the key, so
    that neither reading nor writing beside a result ever reaches elsewhere.
    """
    if not isinstance(name, str) or not name.strip():
        raise error(located(source, key, f"must be a relative path, got {name!r}"))
    folder = Path(folder)
    relative = Path(name)
    try:
        outside = relative.is_absolute() or not (folder / relative).resolve().is_relative_to(
            folder.resolve()
        )
    except (OSError, ValueError, RuntimeError) as exc:  # a NUL byte, a symlink loop
        raise error(located(source, key, f"{name!r} is not a usable path ({exc})")) from None
    if outside:
        raise error(located(source, key, f"{name!r} points outside the folder {folder}"))
    return folder / relative


def read_marker(folder: str | Path, name: str, expected_format: str) -> dict[str, Any] | None:
    """The JSON document ``folder/name`` if it is one of ours of ``expected_format``, else None:
    how a command recognizes its own earlier result in an output folder."""
    try:
        document = json.loads((Path(folder) / name).read_text("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if isinstance(document, dict) and document.get("format") == expected_format:
        return document
    return None


def check_output_folder(
    out: str | Path, own: Callable[[Path], bool], error: type[LyapunavError], problem: str
) -> Path:
    """Raise ``error("<out>: <problem>")`` unless ``out`` is missing, an empty folder, or a
    folder that ``own`` recognizes as the command's earlier result (which is then replaced)."""
    out = Path(out)
    if out.is_dir() and (not any(out.iterdir()) or own(out)):
        return out
    if out.exists() or out.is_symlink():
        raise error(f"{out}: {problem}")
    return out


@contextlib.contextmanager
def replaced_folder(
    out: str | Path, own: Callable[[Path], bool], error: type[LyapunavError], problem: str
) -> Iterator[Path]:
    """Yield a new empty folder beside ``out`` to write a result into; on success it replaces
    ``out`` whole (the earlier result is renamed aside, the new one renamed in, the earlier one
    deleted), so no file of an earlier result stays beside the new one. On an exception the new
    folder is deleted and ``out`` is left as it was. ``out`` is checked with
    :func:`check_output_folder` first."""
    out = check_output_folder(out, own, error, problem)
    out.parent.mkdir(parents=True, exist_ok=True)
    temporary = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".new"))
    os.chmod(temporary, 0o777 & ~_umask())  # as an ordinary mkdir would, not mkdtemp's 0700
    try:
        yield temporary
        _swap(temporary, out)
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        raise


def _swap(new: Path, out: Path) -> None:
    """Rename ``new`` onto ``out``; an existing ``out`` is renamed aside first, then deleted."""
    if not out.exists():
        os.rename(new, out)
        return
    old = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".old"))
    os.rename(out, old / out.name)
    try:
        os.rename(new, out)
    except BaseException:
        os.rename(old / out.name, out)
        raise
    finally:
        shutil.rmtree(old, ignore_errors=True)

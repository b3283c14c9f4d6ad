"""The command line: thin, it parses, calls the API and prints (DESIGN.md).

Each group of commands lives in its own module of this package, which adds them with its
``register(app)``; :mod:`lyapunav.cli.common` holds what the commands share.
"""

from __future__ import annotations

import sys

import typer
from typer import exceptions as typer_exceptions

from lyapunav.cli import (
    analyze,
    compare,
    export,
    falsify,
    improve,
    reproduce,
    scenario,
    sweep,
    train,
)
from lyapunav.errors import LyapunavError
from lyapunav.files import os_problem
from lyapunav.version import __version__

app = typer.Typer(
    name="lyapunav",
    help=(
        "Train DDPG navigation agents and judge their stability with the Lyapunov analysis "
        "of Cabezas-Olivenza et al. (2023)."
    ),
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def _version(value: bool) -> None:
    if value:
        print(f"lyapunav {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Show the version and exit."
    ),
) -> None:
    """lyapunav: train, analyze and compare navigation agents."""


def _register_commands() -> None:
    """Each command module of this package adds its commands to the app."""
    for module in (analyze, compare, export, falsify, improve, reproduce, scenario, sweep, train):
        module.register(app)


_register_commands()


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``lyapunav`` console script; user errors exit with status 2."""
    try:
        # Without standalone mode, typer returns the code of a typer.Exit raised by a command.
        status = app(args=argv, prog_name="lyapunav", standalone_mode=False)
    except LyapunavError as exc:
        print(f"lyapunav: error: {exc}", file=sys.stderr)
        return 2
    except typer.Exit as exc:
        return exc.exit_code
    except OSError as exc:  # the machine's fault (a full disk, a read-only folder), not a bug
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"lyapunav: error: {where}{os_problem(exc)}", file=sys.stderr)
        return 2
    except (typer.Abort, KeyboardInterrupt):
        print("lyapunav: interrupted", file=sys.stderr)
        return 130
    except typer_exceptions.TyperException as exc:  # usage errors: typer's message and status
        if hasattr(exc, "show"):
            exc.show()
        else:
            print(f"lyapunav: error: {exc}", file=sys.stderr)
        return getattr(exc, "exit_code", 2)
    return status if isinstance(status, int) else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

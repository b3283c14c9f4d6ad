"""The project's one exception family for errors a user can cause (a bad file, a bad option).

Each message names the file, the field and the problem on one line; the command line prints it
and exits with status 2, without a traceback.
"""

from __future__ import annotations


class LyapunavError(ValueError):
    """An error caused by user input: printed as one line, exit status 2 at the command line."""


class ScenarioError(LyapunavError):
    """A scenario file or scenario value is invalid."""


class PresetError(LyapunavError):
    """A training preset file, a preset override or a training option is invalid."""


class AgentFileError(LyapunavError):
    """An agent file (agent.json + agent.safetensors) is missing, damaged or of another format."""


class CheckpointError(LyapunavError):
    """A training checkpoint cannot be resumed (missing, damaged or from another configuration)."""


def located(source: object, field: str | None, problem: str) -> str:
    """Format ``"<source>: <field>: <problem>"`` leaving out the parts that are unknown."""
    parts = [str(source)] if source else []
    if field:
        parts.append(f"key '{field}'")
    parts.append(problem)
    return ": ".join(parts)


def option(parameter: str) -> str:
    """How a message names an option: the API's parameter and the command line's flag, so that
    the user finds the one they gave (``grid_step (--grid-step)``)."""
    return f"{parameter} (--{parameter.replace('_', '-')})"


class AnalysisError(LyapunavError):
    """An analysis request or an analysis folder is invalid (bad option, policy or file)."""


class OutputError(LyapunavError):
    """A result cannot be written: the disk is full, the folder is read-only or not a folder."""

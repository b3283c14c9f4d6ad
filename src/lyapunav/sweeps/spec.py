"""Sweep files: the configurations a sweep trains and judges, as validated TOML.

A sweep is a grid or random search over presets, preset overrides (``--set`` keys) and,
within each configuration, seeds. Each *trial* is one configuration: its seeds train as one
population (one compiled program), then each seed's ``best-stable`` agent is analyzed, and
optionally the best of them improved (:mod:`lyapunav.sweeps.trial`). An example::

    name = "discounts"
    scenario = "paper"             # or a scenario TOML file (relative to this file)
    search = "grid"                # every combination; "random": `samples` draws
    presets = ["td3", "direction"]
    seeds = [0, 1]                 # per trial, one population
    steps = 100000                 # environment steps per agent (the preset's budget if unset)
    compare = 4                    # the best trials whose agents the report compares

    [overrides]                    # preset fields set in every trial
    "agent.experience_buffer_length" = 200000

    [space]                        # preset fields and their values (each a list)
    "agent.discount_factor" = [0.99, 0.995]

    [analysis]                     # how each trial's agents are judged
    grid_step = 0.1
    horizon = 200
    conventions = "strict"

    [improve]                      # optional: improve each trial's best agent
    rounds = 2
    steps = 25000

    [resources]                    # per trial, for Ray
    cpus = 1
    gpus = 0

A grid search has ``len(presets) * prod(len(values))`` trials; a random search draws ``samples``
configurations (a preset and one value per key, uniformly, with ``seed``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PositiveInt, model_validator

from lyapunav.analysis.conventions import DEFAULT_CONVENTIONS
from lyapunav.errors import PresetError
from lyapunav.files import load_model
from lyapunav.guided.improve import DEFAULT_STEPS
from lyapunav.training.presets import DEFAULT_PRESET

Value = bool | int | float | str


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class AnalysisSpec(_Strict):
    """How a trial's agents are judged (the paper's grid by default)."""

    grid_step: float = Field(0.1, gt=0, allow_inf_nan=False)
    horizon: PositiveInt = 200
    conventions: Literal["strict", "paper"] = DEFAULT_CONVENTIONS


class ImproveSpec(_Strict):
    """``lyapunav improve`` of each trial's best agent: its rounds and steps per agent."""

    rounds: PositiveInt = 2
    steps: PositiveInt = DEFAULT_STEPS


class ResourcesSpec(_Strict):
    """What Ray reserves for one trial."""

    cpus: float = Field(1.0, gt=0, allow_inf_nan=False)
    gpus: float = Field(0.0, ge=0, allow_inf_nan=False)


class SweepSpec(_Strict):
    """A sweep file (the module docstring)."""

    name: str = Field(min_length=1)
    scenario: str = "paper"
    search: Literal["grid", "random"] = "grid"
    samples: PositiveInt | None = None
    seed: int = Field(0, ge=0)
    presets: list[str] = Field(default_factory=lambda: [DEFAULT_PRESET], min_length=1)
    seeds: list[int] = Field(default_factory=lambda: [0], min_length=1)
    steps: PositiveInt | None = None
    compare: PositiveInt = 4
    overrides: dict[str, Value] = Field(default_factory=dict)
    space: dict[str, list[Value]] = Field(default_factory=dict)
    analysis: AnalysisSpec = AnalysisSpec()
    improve: ImproveSpec | None = None
    resources: ResourcesSpec = ResourcesSpec()

    @model_validator(mode="after")
    def _consistent(self) -> SweepSpec:
        if self.search == "random" and self.samples is None:
            raise ValueError("a random search needs samples = N")
        if self.search == "grid" and self.samples is not None:
            raise ValueError("samples is for search = 'random'")
        if len(set(self.seeds)) != len(self.seeds) or min(self.seeds) < 0:
            raise ValueError("seeds must be distinct whole numbers >= 0")
        for key, values in self.space.items():
            if not values:
                raise ValueError(f"space: '{key}' has no values")
        return self


@dataclass(frozen=True)
class Trial:
    """One configuration of a sweep: a preset and its overrides (its seeds are the sweep's)."""

    number: int
    preset: str
    overrides: dict[str, Value]

    @property
    def name(self) -> str:
        return f"trial-{self.number:03d}"

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "preset": self.preset, "overrides": dict(self.overrides)}


def load_sweep(path: str | Path) -> SweepSpec:
    """A sweep file, validated; its scenario and presets resolved relative to the file.
    Bad input raises :class:`~lyapunav.errors.PresetError` naming the file and the key."""
    path = Path(path)
    spec = load_model(path, SweepSpec, PresetError)
    return spec.model_copy(
        update={
            "scenario": _relative(spec.scenario, path),
            "presets": [_relative(name, path) for name in spec.presets],
        }
    )


def _relative(name: str, sweep_file: Path) -> str:
    """A file name relative to the sweep file; shipped names (no .toml) as they are."""
    if not name.endswith(".toml") or Path(name).is_absolute():
        return name
    return str((sweep_file.parent / name).resolve())


def trials(spec: SweepSpec) -> list[Trial]:
    """The sweep's trials, numbered in order: every combination (grid), or ``samples`` draws."""
    keys = sorted(spec.space)
    if spec.search == "grid":
        combinations = itertools.product(spec.presets, *(spec.space[key] for key in keys))
    else:
        generator = np.random.default_rng(spec.seed)
        combinations = [
            (
                spec.presets[int(generator.integers(len(spec.presets)))],
                *(spec.space[key][int(generator.integers(len(spec.space[key])))] for key in keys),
            )
            for _ in range(spec.samples or 0)
        ]
    return [
        Trial(number, preset, {**spec.overrides, **dict(zip(keys, values, strict=True))})
        for number, (preset, *values) in enumerate(combinations)
    ]

"""Training presets: the DDPG agent (Table 3), the networks' training options (Tables 1-2) and
the training options (Table 4), as validated TOML files.

Field names are MATLAB's option names in snake case (``TargetSmoothFactor`` ->
``target_smooth_factor``), so a preset reads like the paper's tables. Five presets ship
(:data:`SHIPPED`), each file's comments giving each departure from the paper and its reason:

- ``paper``: Tables 1-4 verbatim, the learn rate of 1 included. That is the printed value, almost
  surely not what trained the paper's agents: Adam with a step of 1 does not learn. Loading a
  preset whose learn rate is that large warns (:data:`LARGE_LEARN_RATE`).
- ``tuned``: learn rates, noise, reward scaling and input scaling chosen by measurement
  (``benchmarks/preset_outcomes.py``) so that agents learn this task; ``wide``: tuned with a
  64-unit critic;
- ``direction``: wide with an actor that outputs a direction; ``td3`` (the default,
  :data:`DEFAULT_PRESET`): direction with TD3's changes, starts over the area, a discount of
  0.995, the heading ignored, and most episodes starting where the tracked stability fails
  (``training.tracked_focus``).

Any field can be overridden with a dotted key (``actor.learn_rate=1e-3``); values are TOML values.
"""

from __future__ import annotations

import tomllib
import warnings
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from lyapunav.errors import PresetError, located
from lyapunav.files import load_model, validate_model

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Fraction = Annotated[float, Field(ge=0, le=1)]
Count = Annotated[int, Field(ge=1)]

SHIPPED = ("paper", "tuned", "wide", "direction", "td3")
#: The preset of ``lyapunav train`` and :func:`lyapunav.train` when none is given: the one that
#: navigates from most seeds (README, Training; measured with benchmarks/preset_outcomes.py).
DEFAULT_PRESET = "td3"
#: A learn rate at or above this is the paper's printed value or close to it: warn.
LARGE_LEARN_RATE = 0.1


class PresetWarning(UserWarning):
    """A preset value that is valid but will most likely not train (the paper's learn rate)."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class NoiseSpec(_Strict):
    """Ornstein-Uhlenbeck exploration noise (Table 3), MATLAB's ``rlOUActionNoise``.

    x <- x + mean_attraction_constant (mean - x) Ts + variance sqrt(Ts) N(0, 1), with Ts the
    agent's sample time; MATLAB's "Variance" is a standard deviation. After every agent step,
    variance <- max(variance (1 - variance_decay_rate), variance_min).
    """

    mean: float = 0.0
    mean_attraction_constant: NonNegative = 0.15
    variance: NonNegative = 0.1
    variance_decay_rate: Annotated[float, Field(ge=0, lt=1)] = 1e-5
    variance_min: NonNegative = 0.0
    #: The noise's value when an episode starts: its ``mean`` (MATLAB), or a draw from its
    #: stationary distribution (``stationary``), so that an episode's first actions are explored
    #: as much as its later ones (the OU noise otherwise needs tens of steps to spread out).
    episode_start: Literal["mean", "stationary"] = "mean"


class AgentSpec(_Strict):
    """The DDPG agent's options (Table 3)."""

    sample_time: Positive = 0.1
    target_smooth_factor: Annotated[float, Field(gt=0, le=1)] = 1e-3
    discount_factor: Fraction = 0.995
    mini_batch_size: Count = 128
    experience_buffer_length: Count = 1_000_000
    noise: NoiseSpec = NoiseSpec()
    #: Rewards are multiplied by this before they enter the buffer (the critic's target); the
    #: returns that training reports and stops on are the scenario's own (Eq. 13). 1 in the paper.
    reward_scale: Positive = 1.0
    #: Stored rewards are clipped to at most this (after scaling); 0 means no clipping. Eq. 13
    #: grows without bound at the target (5 / dist^2), which a critic cannot fit.
    reward_clip: NonNegative = 0.0
    #: Clearance shaping of the stored reward (not in the paper; 0: off): a transition that ends
    #: within ``clearance_margin`` m beyond the collision distance stores, besides the scaled
    #: reward, - clearance_penalty * (1 - (dist_obs - collision distance) / clearance_margin),
    #: capped at - clearance_penalty, so that the critic's Q falls towards the obstacles rather
    #: than only past the collision distance. The analysis's Lyapunov function stays Eq. 13's.
    clearance_margin: NonNegative = 0.0
    clearance_penalty: NonNegative = 0.0
    #: Transitions collected before the first gradient step (MATLAB's NumWarmStartSteps); 0:
    #: learning starts once the buffer holds one mini-batch, as in the paper. Retraining a trained
    #: agent from an empty buffer (lyapunav.training.launch.train_from) wants more: the first
    #: gradient steps otherwise fit the critic to a few hundred correlated transitions.
    warm_start_steps: Annotated[int, Field(ge=0)] = 0
    #: Weight w of a trust region on the actor: its loss gains w mean((pi(s) - pi_a(s))^2), pi_a
    #: the snapshot the host keeps (lyapunav.training.snapshots; the stability tracking keeps the
    #: best-stable one), or the agent a continued run started from while none is kept. 0: off, as
    #: in the paper. Fine-tuning a good agent needs it: without it the first gradient steps
    #: follow the critic's errors away from the agent.
    anchor_weight: NonNegative = 0.0
    #: TD3's three changes to DDPG (lyapunav.training.update), all off in the paper: a second
    #: critic, the target taking the smaller of the two target critics (clipped double
    #: Q-learning; the agent keeps the first critic) ...
    twin_critics: bool = False
    #: ... Gaussian noise of this standard deviation (rad) on the target actor's action in the
    #: critic's target, clipped to +- target_noise_clip (target policy smoothing; 0: off) ...
    target_policy_noise: NonNegative = 0.0
    target_noise_clip: NonNegative = 0.5
    #: ... and the actor and the targets updated on every policy_delay-th gradient step only.
    policy_delay: Count = 1
    #: Gradient steps per environment step, each on its own mini-batch (Stable-Baselines3's
    #: gradient_steps; 1 in the paper, MATLAB's NumStepsToLookAhead being another thing).
    gradient_steps: Count = 1

    @model_validator(mode="after")
    def _stationary_noise_exists(self) -> AgentSpec:
        attraction = self.noise.mean_attraction_constant * self.sample_time
        if self.noise.episode_start == "stationary" and not 0 < attraction < 2:
            raise ValueError(
                "noise.episode_start = 'stationary' needs 0 < mean_attraction_constant * "
                f"sample_time < 2 (got {attraction!r}): the noise has no stationary distribution"
            )
        return self


class NetworkTrainingSpec(_Strict):
    """A network's training options (Tables 1-2; MATLAB's ``rlOptimizerOptions``, Adam)."""

    learn_rate: Positive
    gradient_threshold: Positive = 1.0
    l2_regularization_factor: NonNegative = 0.01
    #: The width of the hidden layers; none: the paper's (Table 2: actor 50, Table 1: critic 10).
    hidden_units: Count | None = None


class InputsSpec(_Strict):
    """Fixed input normalization of both networks (:func:`lyapunav.networks.input_scaling`)."""

    observation_scaling: Literal["none", "area", "target"] = "none"
    #: How the networks represent the steering direction (:mod:`lyapunav.networks`, Action
    #: encoding): ``angle``, the paper's tanh x pi actor and scalar critic input, or
    #: ``direction``, an actor with 2 outputs whose atan2 is the angle and a critic that reads
    #: (cos, sin): only it can steer around an island obstacle from every start.
    action_encoding: Literal["angle", "direction"] = "angle"
    #: Whether the networks read the heading theta (the observation's third input): ``observed``
    #: (Tables 1-2) or ``ignored``, the weights of that input held at zero from the start
    #: (:mod:`lyapunav.training.optimizers`): the heading does not constrain the motion (Eqs. 4-8:
    #: the action sets the direction, and theta' depends on the action and RelPos only), so such
    #: an agent moves alike from every start heading, and the file it saves is an ordinary agent.
    heading: Literal["observed", "ignored"] = "observed"


class TrainingSpec(_Strict):
    """The training options (Table 4; MATLAB's ``rlTrainingOptions``)."""

    max_episodes: Count = 20_000
    max_steps_per_episode: Count = 1000
    score_averaging_window_length: Count = 50
    stop_training_criteria: Literal["AverageReward", "EpisodeReward", "EpisodeCount", "None"] = (
        "AverageReward"
    )
    stop_training_value: float = 200.0
    #: Total environment steps per agent; 0 means no limit (Stable-Baselines3's total_timesteps).
    max_total_steps: Annotated[int, Field(ge=0)] = 0
    #: Where episodes start: ``scenario``, the scenario's start distribution (Sec. 3: the paper's
    #: x0, y0 are integers in 0..10); ``area``, x0, y0 uniform over the whole area and theta0
    #: uniform in [0, 2 pi) (:meth:`lyapunav.Scenario.with_starts_over_area`), the positions
    #: that the analysis grid judges. Focused starts (``improve``) replace a share of either.
    starts: Literal["scenario", "area"] = "scenario"
    #: With ``starts = "area"``: the share of the episodes that start over the area, the others
    #: from the scenario's start distribution (1: all over the area).
    area_share: Fraction = 1.0
    #: The share of the episodes that start where the agent's latest tracked snapshot fails (0:
    #: off, as in the paper): the cells of the tracking grid's starts that break Eq. 19 or do not
    #: navigate, renewed at every tracked snapshot (:mod:`lyapunav.guided.refocus`; a fresh run
    #: with the stability tracking on; the other episodes start as ``starts`` says).
    tracked_focus: Fraction = 0.0

    @model_validator(mode="after")
    def _area_share_with_area_starts(self) -> TrainingSpec:
        if self.area_share != 1.0 and self.starts != "area":
            raise ValueError(
                f"area_share = {self.area_share!r} needs starts = 'area' (got {self.starts!r})"
            )
        return self


class Preset(_Strict):
    """A validated training preset."""

    name: str
    description: str = ""
    agent: AgentSpec = AgentSpec()
    actor: NetworkTrainingSpec
    critic: NetworkTrainingSpec
    inputs: InputsSpec = InputsSpec()
    training: TrainingSpec = TrainingSpec()

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def shipped(cls, name: str) -> Preset:
        """One of the presets that ship with lyapunav (:data:`SHIPPED`)."""
        if name not in SHIPPED:
            raise PresetError(
                located(name, None, f"no such preset (shipped: {', '.join(SHIPPED)})")
            )
        text = resources.files("lyapunav").joinpath(f"presets/{name}.toml").read_text("utf-8")
        return cls.from_toml_text(text, source=name)

    @classmethod
    def from_toml(cls, path: str | Path) -> Preset:
        return load_model(path, cls, PresetError)

    @classmethod
    def from_toml_text(cls, text: str, source: str = "<memory>") -> Preset:
        return load_model(source, cls, PresetError, text)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<memory>") -> Preset:
        return validate_model(data, cls, PresetError, source)

    @classmethod
    def resolve(cls, preset: Preset | str | Path | None) -> Preset:
        """A Preset from a Preset, a shipped name (``paper``, ``tuned``; a file of that name in the
        working folder comes first, a folder does not: ``--out td3`` is common), a path, or None:
        the default (``DEFAULT_PRESET``)."""
        if preset is None:
            return cls.shipped(DEFAULT_PRESET)
        if isinstance(preset, Preset):
            return preset
        if str(preset) in SHIPPED and not Path(str(preset)).is_file():
            return cls.shipped(str(preset))
        path = Path(preset)
        if not path.exists():
            problem = f"no such preset file (shipped presets: {', '.join(SHIPPED)})"
            raise PresetError(located(path, None, problem))
        return cls.from_toml(path)

    def to_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json")

    def with_overrides(self, overrides: dict[str, Any], source: str = "--set") -> Preset:
        """A copy with dotted keys replaced, validated: ``{"actor.learn_rate": 1e-3}``."""
        data = self.to_dict()
        for key, value in overrides.items():
            _assign(data, key, value, source)
        return Preset.from_dict(data, source=source)

    def warnings(self) -> list[str]:
        """Valid settings that will most likely not train (printed by the trainer)."""
        notes = []
        for name in ("actor", "critic"):
            rate = getattr(self, name).learn_rate
            if rate >= LARGE_LEARN_RATE:
                notes.append(
                    f"{name}.learn_rate = {rate:g} is the value printed in the paper (Tables 1-2), "
                    "almost surely not what trained its agents: Adam with this step does not learn "
                    f"(use --preset tuned or --set {name}.learn_rate=1e-3)"
                )
        return notes

    def warn(self) -> None:
        for note in self.warnings():
            warnings.warn(note, PresetWarning, stacklevel=2)


def _assign(data: dict[str, Any], key: str, value: Any, source: str) -> None:
    parts = key.split(".")
    node = data
    for depth, part in enumerate(parts[:-1]):
        child = node.get(part) if isinstance(node, dict) else None
        if not isinstance(child, dict):
            raise PresetError(located(source, ".".join(parts[: depth + 1]), "unknown section"))
        node = child
    if parts[-1] not in node or isinstance(node[parts[-1]], dict):
        raise PresetError(located(source, key, "unknown key"))
    node[parts[-1]] = value


def parse_override(text: str) -> tuple[str, Any]:
    """``"actor.learn_rate=1e-3"`` -> ``("actor.learn_rate", 0.001)``; values are TOML values,
    and a bare word is a string (``inputs.observation_scaling=area``)."""
    key, separator, raw = text.partition("=")
    key, raw = key.strip(), raw.strip()
    if not separator or not key or not raw:
        raise PresetError(located("--set", None, f"expected KEY=VALUE, got {text!r}"))
    try:
        return key, tomllib.loads(f"value = {raw}")["value"]
    except tomllib.TOMLDecodeError:
        return key, raw

"""``lyapunav improve``: rounds of analysis and focused retraining keep the best agent and
improve a deliberately undertrained one; improve.json and OUT/best hold what they found."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from helpers import GRID_STEP, HORIZON, SEEDS, SMALL, TRACKING, same_weights, undertrained
from lyapunav import load_agent, load_analysis
from lyapunav.cli import main
from lyapunav.errors import LyapunavError, PresetError
from lyapunav.guided.focus import capacity_for, focus_mask, focus_points
from lyapunav.guided.improve import DEFAULT_ROUNDS, DEFAULT_STEPS, improve, most_rounds
from lyapunav.guided.judging import CANDIDATE_KINDS, Judged, Judging, judge
from lyapunav.guided.retraining import (
    ANCHORED_NOISE_START,
    EPISODE_STEPS,
    ONE_CRITIC,
    retraining_overrides,
    retraining_runs,
)
from lyapunav.guided.schedule import (
    PHASE_ANCHORED_SHARE,
    RoundPlan,
    Schedule,
    refine_weights,
)
from lyapunav.guided.tracking import StabilityMetrics, TrackingSpec
from lyapunav.training.presets import Preset

#: The module's fixtures are expensive: its tests run on one worker (conftest.py).
pytestmark = pytest.mark.shared_setup(cost=110, group="undertrained")

ROUNDS = 2
#: Agent steps per seed and round: a few chunks of the shared trainer (cheap once compiled).
STEPS = 6000


@pytest.fixture(scope="module")
def start(tmp_path_factory) -> Path:
    """An agent trained for 1,000 steps only: far from stable (shared with test_tracking.py)."""
    return undertrained(tmp_path_factory)[0]


@pytest.fixture(scope="module")
def improved(start, tmp_path_factory):
    out = tmp_path_factory.mktemp("improve") / "out"
    lines: list[str] = []
    result = improve(
        start,
        out=out,
        rounds=ROUNDS,
        steps=STEPS,
        seeds=SEEDS,
        grid_step=GRID_STEP,
        horizon=HORIZON,
        tracking=TRACKING,
        log=lines.append,
    )
    return result, out, json.loads((out / "improve.json").read_text()), lines


def violating(folder: Path) -> int:
    return int(load_analysis(folder).statistics["violating"])


def metrics_of(entry: dict) -> StabilityMetrics:
    """The measures of an agent as improve.json lists them."""
    names = [field.name for field in dataclasses.fields(StabilityMetrics)]
    return StabilityMetrics(**{name: entry[name] for name in names})


def key(entry: dict) -> tuple[bool, int, int]:
    """The order improve keeps the best by: meeting the navigation objectives (goal or exit
    from 90% of the feasible starts), then fewest violating, then most goal-or-exit starts."""
    meets = entry["navigating"] / entry["feasible"] >= 0.9
    return not meets, entry["violating"], -entry["navigating"]


def test_improve_finds_a_better_agent_than_an_undertrained_one(improved):
    result, out, document, _ = improved
    # the start agent on the judging grid: it neither navigates nor keeps Eq. 19 everywhere
    start = StabilityMetrics.of(load_analysis(out / "round-1" / "analysis"), 0, 0).to_dict()
    assert start["violating"] > 0 and key(start)[0]
    assert key(document["best"]) < key(start)
    assert result.best.metrics.violating == document["best"]["violating"]
    assert result.best.name != "start"


def test_improve_json_lists_every_round_and_its_candidates(improved, start):
    result, out, document, lines = improved
    retraining = load_agent(start).metadata["preset"]
    noise = retraining["agent"]["noise"]
    assert document["format"] == "lyapunav-improve"
    assert document["settings"]["rounds"] == ROUNDS
    assert document["settings"]["steps_per_round"] == STEPS
    assert document["judging"] == {
        "grid_step": GRID_STEP,
        "horizon": HORIZON,
        "conventions": "strict",
        "headings": None,
        "counterexample_budget": 0,
    }
    assert document["settings"]["schedule"]["seeds"] == SEEDS
    assert document["stop"] == f"the most rounds ({ROUNDS})" and not document["done"]
    rounds = document["rounds"]
    assert [entry["round"] for entry in rounds] == list(range(1, ROUNDS + 1))
    start = StabilityMetrics.of(load_analysis(out / "round-1" / "analysis"), 0, 0).to_dict()
    best = {"name": "start", **start}
    capacity = 1  # the focus's room never shrinks: later rounds reuse the compiled trainers
    stalled, centre, polishing = 0, 100.0, False  # the first refine portfolio centres on 100
    for entry in rounds:
        number = entry["round"]
        folder = out / f"round-{number}"
        assert entry["continued"] == best["name"]
        focused_on = load_analysis(folder / "analysis")  # the agent it continued, judged
        assert focused_on.statistics["violating"] == best["violating"]
        assert entry["focus_starts"] == int(focus_mask(focused_on).sum()) > 0
        capacity = max(capacity, capacity_for(entry["focus_starts"]))
        # the schedule's plan for what it continued, with the seeds fixed; round r retrains
        # seeds r * SEEDS onwards, the first ceil(share) of them within the trust region
        plan = Schedule(seeds=SEEDS).plan(metrics_of(best), stalled, centre, polishing)
        assert entry["plan"] == plan.to_dict()
        # the polish phase's shorter, densely tracked rounds at a tenth of the learn rate
        rate, warm_start = retraining["actor"]["learn_rate"], min(STEPS // 5, 10_000)
        polished = (min(STEPS, warm_start + 5000), rate / 10, TRACKING.every // 10 or 1)
        expected = polished if plan.phase == "polish" else (STEPS, rate, TRACKING.every)
        assert (entry["steps"], entry["actor_learn_rate"], entry["track_every"]) == expected
        seeds = {number * SEEDS + index for index in range(SEEDS)}
        ordered = sorted(seeds)
        weights = dict(zip(ordered, plan.anchor_weights, strict=False))  # each anchored seed's
        assert len(weights) == math.ceil(SEEDS * PHASE_ANCHORED_SHARE[plan.phase])
        if plan.phase != "coarse":  # the portfolio: each agent at its own weight
            assert plan.anchor_weights == refine_weights(centre)[:SEEDS]
        for run in entry["runs"]:  # each seed in a run at its own weight (0: free)
            weight = run["anchor_weight"]
            assert all(weights.get(seed, 0.0) == weight for seed in run["seeds"])
            assert (run["name"] == "free") == (weight == 0.0)
        assert [seed for run in entry["runs"] for seed in run["seeds"]] == ordered
        # one retraining run (one program) for the round's seeds, each with its own anchor
        # weight and noise (run.json's members; the preset: the free seeds')
        config = json.loads((folder / "training" / "run.json").read_text())
        assert config["seeds"] == sorted(seeds)
        assert config["preset"]["agent"]["anchor_weight"] == 0.0
        agent_options = config["preset"]["agent"]  # DDPG's update, with the agent's one critic
        assert {name: agent_options[name] for name in ("twin_critics", "target_policy_noise",
                "policy_delay")} == {"twin_critics": False, "target_policy_noise": 0.0,
                                     "policy_delay": 1}  # fmt: skip
        assert config["preset"]["agent"]["noise"] == noise
        assert config["preset"]["training"]["max_total_steps"] == entry["steps"]
        assert config["preset"]["actor"]["learn_rate"] == entry["actor_learn_rate"]
        assert config["tracking"]["every"] == entry["track_every"]
        assert config["focus"]["capacity"] == capacity >= entry["focus_starts"]
        anchored = {
            str(anchored_seed): {
                "agent.anchor_weight": weight,
                "agent.noise.episode_start": ANCHORED_NOISE_START,
            }
            for anchored_seed, weight in weights.items()
        }
        assert config.get("members", {}) == anchored
        for run in entry["runs"]:  # each seed's agents record the preset it trained with
            for run_seed in run["seeds"]:
                trained = load_agent(folder / "training" / f"seed-{run_seed}" / "last")
                preset = trained.metadata["preset"]["agent"]
                assert preset["anchor_weight"] == run["anchor_weight"]
                episode_start = "mean" if run["name"] == "free" else ANCHORED_NOISE_START
                assert preset["noise"] == {**noise, "episode_start": episode_start}
        names = [candidate["name"] for candidate in entry["candidates"]]
        assert len(names) == len(set(names))
        for seed in seeds:  # every seed's last agent is a candidate
            assert f"round-{number}/seed-{seed}/last" in names
        for candidate in entry["candidates"]:
            _, seed, kind = candidate["name"].split("/")
            assert int(seed.removeprefix("seed-")) in seeds and kind in CANDIDATE_KINDS
            judged = folder / "candidates" / f"{seed}-{kind}"
            assert violating(judged) == candidate["violating"]
            assert Path(candidate["path"]) == folder / "training" / seed / kind
            assert candidate["navigating"] == candidate["goal"] + candidate["exit"]
        # the round keeps the better of what it continued and its candidates (earlier on a tie)
        continued = best
        for candidate in entry["candidates"]:
            if key(candidate) < key(best):
                best = candidate
        assert entry["best"] == best["name"]
        assert entry["improved"] == (best is not continued)
        stalled = 0 if entry["improved"] else stalled + 1
        # a navigating agent's rounds switch between refine and polish after a stalled one
        polishing = plan.phase != "coarse" and (plan.phase == "polish") == entry["improved"]
        if entry["improved"]:  # the next portfolio centres on the weight of the winner's seed
            winner = int(best["name"].split("/")[1].removeprefix("seed-"))
            centre = weights.get(winner, centre)
    assert document["best"]["name"] == best["name"] == result.best.name
    assert document["best"]["violating"] == best["violating"]
    assert any(line.startswith("start: ") for line in lines)
    assert f"round {ROUNDS}: best so far {best['name']}" in lines


def test_the_best_agent_and_its_analysis_are_saved(improved):
    result, out, document, _ = improved
    best = document["best"]
    agent = load_agent(out / "best")
    assert agent.scenario.to_dict() == SMALL.to_dict()
    assert agent.metadata["kind"] == "improved"
    assert agent.metadata["improved_from"] == best["name"]
    assert agent.metadata["judging"]["violating"] == best["violating"]
    assert same_weights(out / "best", Path(best["path"]))
    analysis = load_analysis(out / "best" / "analysis")
    assert analysis.parameters["grid_step"] == GRID_STEP
    assert analysis.parameters["horizon"] == HORIZON
    assert analysis.verdict == best["verdict"] and analysis.stable == document["stable"]
    source = load_agent(best["path"]).metadata  # the metrics carry the agent's counters
    metrics = StabilityMetrics.of(analysis, source["episodes"], source["steps"]).to_dict()
    assert metrics == {name: best[name] for name in metrics}
    statistics = analysis.statistics
    assert statistics["violating_area_m2"] == best["violating_area_m2"]
    assert statistics["zones"] == best["zones"]


def test_improve_refuses_bad_options_before_writing(start, tmp_path):
    for options, option in (
        ({"rounds": 0}, "--rounds"),
        ({"steps": 0}, "--steps"),
        ({"seeds": 0}, "--seeds"),
        ({"focus_share": 1.5}, "--focus-share"),
        ({"focus_share": float("nan")}, "--focus-share"),
        ({"seed": -1}, "--seed"),
        ({"seed": 2**32 - 2}, "--seed: round 10 could train seed"),
        ({"goal_share": 0.0}, "--goal-share"),
        ({"goal_share": 1.5}, "--goal-share"),
        ({"headings": 0}, "--headings: K must be a positive"),
        ({"counterexamples": -1}, "--counterexamples"),
        ({"minutes": -1.0}, "--minutes"),
        ({"patience": 0}, "--patience"),
        ({"anchor_weight": float("inf")}, "--anchor-weight"),
        ({"anchor_weight": float("nan")}, "--anchor-weight"),
        ({"anchored_share": float("nan")}, "--anchored-share"),
        ({"grid_step": 0.0}, "--grid-step must be > 0"),
        ({"grid_step": float("nan")}, "--grid-step must be finite"),
        ({"grid_step": 20.0}, "--grid-step 20 m is larger than the area"),
        ({"grid_step": 1e-4}, r"--grid-step 0.0001 m gives \d+ x \d+ starts"),
        ({"horizon": 0}, "--horizon must be a positive whole number"),
        ({"horizon": 10**7}, "--horizon must be at most 100,000"),
        ({"conventions": "figure-4"}, "conventions"),
        ({"tracking": TrackingSpec(5, 1e-4, 200)}, "--track-grid-step 0.0001 m gives"),
        ({"overrides": {"agent.bogus": 1}}, "agent.bogus"),
        ({"overrides": {"training.max_episodes": -5}}, "training.max_episodes"),
        ({"overrides": {"actor.hidden_units": 64}}, "networks.*differ from the preset"),
    ):
        with pytest.raises(LyapunavError, match=option) as error:
            improve(start, out=tmp_path / "never", **options)
        assert "\n" not in str(error.value)
        assert not (tmp_path / "never").exists(), option
    used = tmp_path / "used"
    used.mkdir()
    (used / "notes.txt").write_text("mine")
    with pytest.raises(PresetError, match="not empty"):
        improve(start, out=used)
    assert [path.name for path in used.iterdir()] == ["notes.txt"]


def test_a_time_budget_alone_caps_the_rounds():
    assert most_rounds(None, None) == DEFAULT_ROUNDS
    assert most_rounds(None, 20.0) is None  # no cap but the minutes (and the patience)
    assert most_rounds(3, 20.0) == 3 and most_rounds(3, None) == 3


# -- the command line -----------------------------------------------------------------------


@pytest.fixture
def _keep_xla_flags(monkeypatch):
    """The command sets XLA_FLAGS when unset; keep the test process's environment as it was."""
    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))


@pytest.mark.usefixtures("_keep_xla_flags")
def test_cli_improve(start, tmp_path, capsys):
    out = tmp_path / "cli"
    args = ["improve", str(start), "--rounds", "1", "--steps", str(STEPS), "--grid-step", "0.5",
            "--horizon", "60", "--track-every", "0", "--quiet", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert f"saved to {out / 'best'}" in printed.replace("\n", "")
    document = json.loads((out / "improve.json").read_text())
    assert [entry["round"] for entry in document["rounds"]] == [1]
    candidates = [candidate["name"] for candidate in document["rounds"][0]["candidates"]]
    # --track-every 0: no best-stable agents, the last agent of each seed is the candidate
    assert candidates == ["round-1/seed-2/last", "round-1/seed-3/last"]
    best = document["best"]
    assert load_agent(out / "best").metadata["improved_from"] == best["name"]
    assert load_analysis(out / "best" / "analysis").statistics["violating"] == best["violating"]
    # the folder is not empty now: refused with one line and exit status 2
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lyapunav: error: ")
    assert str(out) in err[0] and "not empty" in err[0]


@pytest.mark.usefixtures("_keep_xla_flags")
@pytest.mark.parametrize(
    ("extra", "named"),
    [
        (["--anchor-weight", "-1"], "--anchor-weight"),
        (["--set", "agent.anchor_weight=5.0"], "--anchor-weight"),
        (["--anchored-share", "1.5"], "--anchored-share"),
        (["--headings", "x"], "--headings"),
        (["--minutes", "0"], "--minutes"),
        (["--grid-step", "0"], "--grid-step must be > 0"),
        (["--horizon", "0"], "--horizon must be"),
        (["--track-grid-step", "0"], "--track-grid-step"),
        (["--track-every", "-1"], "--track-every"),
        (["--conventions", "figure-4"], "--conventions"),
    ],
)
def test_cli_improve_refuses_a_bad_trust_region(start, tmp_path, capsys, extra, named):
    out = tmp_path / "refused"
    assert main(["improve", str(start), "--quiet", "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lyapunav: error: ") and named in err[0]
    assert not out.exists()


def test_a_retraining_updates_with_one_critic_whatever_the_preset():
    """An agent keeps one critic: a TD3 agent's retraining would start its second critic afresh."""
    overrides = retraining_overrides(50_000)
    expected = {"agent.twin_critics": False, "agent.target_policy_noise": 0.0}
    assert {key: overrides[key] for key in ONE_CRITIC} == {**expected, "agent.policy_delay": 1}
    td3 = Preset.shipped("td3")
    assert td3.agent.twin_critics and not td3.with_overrides(overrides).agent.twin_critics


def test_retraining_episodes_are_short_and_learning_waits_a_fifth_of_the_steps():
    """Cut at EPISODE_STEPS (a truncation, so the targets bootstrap): the steps go to the starts
    that fail within a few steps rather than to hovering at the target."""
    overrides = retraining_overrides(DEFAULT_STEPS)
    assert overrides["training.max_steps_per_episode"] == EPISODE_STEPS == 60
    assert overrides["agent.warm_start_steps"] == DEFAULT_STEPS // 5 == 5000
    assert retraining_overrides(10**6)["agent.warm_start_steps"] == 10_000
    preset = Preset.shipped("td3").with_overrides(overrides)
    assert preset.training.max_steps_per_episode == 60


def test_a_share_of_each_rounds_seeds_retrains_within_the_trust_region():
    def runs(seeds, weights):
        return retraining_runs(10, RoundPlan("refine", seeds, weights))

    assert runs(2, (100.0,)) == [("anchored", 100.0, [10]), ("free", 0.0, [11])]
    assert runs(3, (5.0, 5.0)) == [("anchored", 5.0, [10, 11]), ("free", 0.0, [12])]
    assert runs(1, (100.0,)) == [("anchored", 100.0, [10])]
    assert runs(4, ()) == [("free", 0.0, [10, 11, 12, 13])]
    assert runs(4, (30.0, 100.0, 300.0, 100.0)) == [
        ("anchored", 30.0, [10]),
        ("anchored", 100.0, [11]),
        ("anchored", 300.0, [12]),
        ("anchored", 100.0, [13]),
    ]


# -- the heading sweep and the counterexample search -------------------------------------------


def test_improve_judges_and_focuses_on_the_heading_sweep(start, tmp_path):
    out = tmp_path / "headings"
    options = {"grid_step": GRID_STEP, "horizon": HORIZON, "tracking": TRACKING}
    result = improve(start, out=out, rounds=1, steps=STEPS, seeds=SEEDS, headings=2,
                     counterexamples=64, **options)  # fmt: skip
    document = json.loads((out / "improve.json").read_text())
    assert document["judging"]["headings"] == pytest.approx([0.0, math.pi])
    assert document["judging"]["counterexample_budget"] == 64
    focused_on = load_analysis(out / "round-1" / "analysis")
    assert focused_on.headings is not None and focused_on.headings.count == 2
    # every failing (position, heading) start, at its heading, is a focus start
    entry = document["rounds"][0]
    points = focus_points(focused_on)
    assert entry["focus_starts"] == points.shape[0] > int(focus_mask(focused_on).sum())
    assert set(np.unique(points[:, 2]).tolist()) == {0.0, np.float32(math.pi)}
    config = json.loads((out / "round-1" / "training" / "run.json").read_text())
    assert config["focus"]["starts"] == points.shape[0]
    assert config["tracking"]["headings"] == pytest.approx([0.0, math.pi])  # the sweep's
    # the navigation shares are over every feasible (position, heading) start
    best = document["best"]
    judged = load_analysis(out / "best" / "analysis")
    assert judged.headings.count == 2
    assert best["feasible"] == 2 * int((~judged.infeasible).sum())
    assert best["goal"] == judged.headings.outcomes()["goal"]
    assert best["violating"] == int(judged.headings.violating.any(axis=0).sum())
    assert result.best.name == best["name"]


@pytest.fixture(scope="module")
def shipped(tmp_path_factory) -> Judged:
    """The shipped agent judged on the paper's 0.5 m grid at theta0 = 0: stable, navigating."""
    agent = load_agent(Path(__file__).resolve().parents[2] / "agents" / "stable-direction")
    return judge("shipped", agent, 0.5, 200, tmp_path_factory.mktemp("shipped"))


def test_a_done_agent_must_also_pass_the_counterexample_search(shipped):
    assert shipped.analysis.stable and shipped.done(0.99) and shipped.counterexamples is None
    lines: list[str] = []
    over_headings = Judging(0.5, 200, headings=(0.0, math.pi), counterexamples=4096)
    searched = over_headings.searched(shipped, lines.append)
    points = searched.counterexamples
    assert points is not None and points.shape[1] == 3
    # over (x, y, theta) the search finds starts that break Eq. 19 (README: at other headings
    # the agent collides within a few steps); such an agent is not done, and they are listed
    assert searched.found_counterexamples and not searched.done(0.99)
    assert searched.to_dict()["counterexamples"] == points.tolist()
    assert len(set(np.round(points[:, 2], 3).tolist())) > 1  # the heading was searched too
    assert lines and lines[0].startswith("shipped: ")
    # searched once only; no search without a budget, or for an agent not done on the grid
    assert over_headings.searched(searched, lines.append) is searched
    assert Judging(0.5, 200).searched(shipped, lines.append) is shipped
    unstable = dataclasses.replace(shipped, analysis=dataclasses.replace(
        shipped.analysis, value_end=shipped.analysis.value_start - 1.0))  # fmt: skip
    assert not unstable.analysis.stable
    assert over_headings.searched(unstable, lines.append) is unstable

"""Helpers shared by several test modules."""

from __future__ import annotations

import copy
import shutil
import struct
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np
import pytest
import safetensors.numpy

from lyapunav import Scenario, load_agent
from lyapunav.analysis.analyze import analyze
from lyapunav.guided import runs
from lyapunav.guided.tracking import TrackingSpec
from lyapunav.policies import SteerToTarget
from lyapunav.training.launch import DEFAULT_CHUNK_STEPS
from lyapunav.training.presets import Preset

#: A small, fast training run's preset overrides, shared by the tests of training runs so that
#: they share one compiled trainer.
SMALL_RUN = {
    "agent.experience_buffer_length": 1000,
    "agent.mini_batch_size": 16,
    "training.max_steps_per_episode": 60,
    "training.max_total_steps": 400,
}
#: The same configuration for ``lyapunav train`` (with chunks of 100 steps, as those tests use).
SMALL_TRAINING = [
    "--set",
    "agent.experience_buffer_length=1000",
    "--set",
    "agent.mini_batch_size=16",
    "--max-steps-per-episode",
    "60",
    "--chunk-steps",
    "100",
]


class BrokenInBand:
    """Steers at the target, but returns ``bad`` (NaN or inf) where 6 < x < 8: finite at the
    probes of check_actions (the target and the area's corner), broken along the way."""

    def __init__(self, scenario, bad: float):
        self.steer = SteerToTarget(scenario)
        self.actor_params = {**self.steer.actor_params, "bad": jnp.float32(bad)}

    def actor_apply(self, params, observation):
        bearing = self.steer.actor_apply(params, observation)
        in_band = (observation[..., 0] > 6.0) & (observation[..., 0] < 8.0)
        return jnp.where(in_band, params["bad"], bearing)


def paper_data() -> dict:
    """The paper scenario as plain data (what a TOML file holds), for building variants."""
    return copy.deepcopy(Scenario.paper().to_dict())


def small_data() -> dict:
    """A 6 m x 6 m map: integer starts in 1..4, an obstacle at (3, 3), a wall along y = 0 (the
    small scenario of the end-to-end tests)."""
    data = paper_data()
    data.update(name="small", area={"x": [0.0, 6.0], "y": [0.0, 6.0]})
    data["target"] = {"x": 5.0, "y": 5.0, "theta": 0.0}
    data["obstacles"] = {
        "points": [[3.0, 3.0]],
        "segment": [{"start": [0.0, 0.0], "end": [6.0, 0.0], "spacing": 0.5}],
        "rectangle": [],
    }
    data["start"] = {"kind": "integer", "x": [1.0, 4.0], "y": [1.0, 4.0], "theta": [0.0, 6.28]}
    return data


SMALL = Scenario.from_dict(small_data(), source="small")


#: Shared by every run here and in test_improve.py, so that they share compiled programs: the
#: trainer (the same preset but for its limits, two seeds, chunks of 1,000 steps, which is what
#: improve() uses) and the analysis (0.5 m grid, n = 60).
SETTINGS = {
    "agent.experience_buffer_length": 2000,
    "agent.mini_batch_size": 32,
    "training.max_steps_per_episode": 60,
}
SEEDS = 2
CHUNK = DEFAULT_CHUNK_STEPS
GRID_STEP = 0.5
HORIZON = 60
TRACKING = TrackingSpec(every=5, grid_step=GRID_STEP, horizon=HORIZON)


def preset(steps: int) -> Preset:
    return Preset.shipped("tuned").with_overrides({**SETTINGS, "training.max_total_steps": steps})


def analysis_of(agent_dir: Path):
    return analyze(load_agent(agent_dir), grid_step=GRID_STEP, horizon=HORIZON, progress=False)


_UNDERTRAINED: dict[str, Path] = {}


def undertrained(tmp_path_factory) -> tuple[Path, Path]:
    """An agent trained for 1,000 steps only, and its analysis on the tracking grid (saved).

    Built once per test session: test_improve.py improves this agent, so that its first round
    focuses on this analysis (the same focus capacity: one compiled trainer).
    """
    if not _UNDERTRAINED:
        root = tmp_path_factory.mktemp("undertrained")
        result = runs.train(
            preset(1000),
            SMALL,
            out=root / "run",
            seeds=SEEDS,
            chunk_steps=CHUNK,
            checkpoint_every=0,
            tracking=TrackingSpec(every=0),
            tensorboard=False,
        )
        agent = result.agent_dir(0, "last")
        analysis_of(agent).save(root / "analysis")
        _UNDERTRAINED.update(agent=agent, analysis=root / "analysis")
    return _UNDERTRAINED["agent"], _UNDERTRAINED["analysis"]


def weights(folder: Path) -> dict[str, np.ndarray]:
    return safetensors.numpy.load_file(folder / "agent.safetensors")


def same_weights(one: Path, other: Path) -> bool:
    ours, theirs = weights(one), weights(other)
    return ours.keys() == theirs.keys() and all(
        np.array_equal(ours[name], theirs[name]) for name in ours
    )


def event_scalars(folder: Path) -> dict[str, list[tuple[int, float]]]:
    """The scalars of the TensorBoard event files in ``folder`` (TFRecord framing, read here)."""
    event_pb2 = pytest.importorskip("tensorboardX.proto.event_pb2")
    scalars: dict[str, list[tuple[int, float]]] = {}
    for path in sorted(folder.glob("events.out.tfevents.*")):
        data, position = path.read_bytes(), 0
        while position < len(data):
            (length,) = struct.unpack("<Q", data[position : position + 8])
            position += 12  # the length and its CRC
            event = event_pb2.Event()
            event.ParseFromString(data[position : position + length])
            position += length + 4  # the record and its CRC
            for value in event.summary.value:
                scalars.setdefault(value.tag, []).append((event.step, value.simple_value))
    return scalars


#: Debian's Chromium, which the browser tests (and benchmarks/reproduce_study.py) drive.
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"


def report_in_browser(
    html: Path, surface: str | None = None, shot: Path | None = None
) -> dict[str, Any]:
    """Open a report in headless Chromium, offline, as a reader would, scrolling to each 3-D
    surface until it is drawn, and say what it shows: the console errors, the requests that
    left the file, the surfaces and how many were drawn, the plots alive at the end, the images
    (natural width, shown width, alt), the page's width, the summary table's text, the conclusion's
    sentences, the navigation's position, whether a click enlarges a figure; with ``shot``, a
    screenshot of the element ``surface`` (waited for first). Needs playwright."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as driver:
        browser = driver.chromium.launch(
            executable_path=CHROMIUM,
            args=["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run"],
        )  # fmt: skip
        context = browser.new_context(offline=True, viewport={"width": 1280, "height": 900})
        page = context.new_page()
        errors, requests = [], []
        page.on("pageerror", lambda error: errors.append(str(error)))
        page.on("console", lambda line: errors.append(line.text) if line.type == "error" else 0)
        page.on("request", lambda request: requests.append(request.url))
        page.goto(html.as_uri())
        surfaces = page.evaluate(
            "Array.from(document.querySelectorAll(\"div[id^='surface-']\"), d => d.id)"
        )
        drawn = 0
        for name in surfaces:  # each drawn when it comes into view, as a reader scrolls
            page.locator(f"#{name}").scroll_into_view_if_needed()
            page.wait_for_selector(f"#{name} canvas", timeout=60_000)
            drawn += 1
        seen = {
            "errors": errors,
            "requests": [url for url in requests if not url.startswith(("file:", "data:"))],
            "surfaces": len(surfaces),
            "plots": drawn,
            "live": page.locator(".js-plotly-plot canvas").count(),
            "images": page.evaluate(
                "Array.from(document.images).map(i => [i.naturalWidth, i.clientWidth, i.alt])"
            ),
            "width": page.evaluate("document.querySelector('main').clientWidth"),
            "summary": page.locator("#summary + table").inner_text(),
            "conclusion": page.locator("#conclusion p").count(),
            "comparison": page.locator("#comparison + table").inner_text(),
            "nav": page.evaluate("getComputedStyle(document.querySelector('nav')).position"),
        }
        page.locator("img").first.click()
        seen["enlarged"] = page.locator("img.enlarged").count()
        if shot is not None and surface is not None:
            page.locator(surface.split(" ")[0]).scroll_into_view_if_needed()
            page.wait_for_selector(surface, timeout=60_000)
            page.locator(surface.split(" ")[0]).screenshot(path=str(shot))
        browser.close()
    return seen

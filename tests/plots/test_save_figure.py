"""Writing figures: PNG figures with a palette, small and true to the drawn figure."""

from __future__ import annotations

import io

import matplotlib.pyplot as plt
import numpy as np
from PIL import Image

from lyapunav import Scenario
from lyapunav.plots import save_figure, scenario_figure
from lyapunav.plots.maps import PNG_COLOURS


def test_a_png_figure_has_a_palette_and_keeps_its_colours(tmp_path):
    figure = scenario_figure(Scenario.paper())
    direct = io.BytesIO()
    figure.savefig(direct, dpi=150, bbox_inches="tight", format="png")
    path = save_figure(figure, tmp_path / "map.png")
    saved = Image.open(path)
    assert saved.mode == "P" and len(saved.getcolors(PNG_COLOURS)) <= PNG_COLOURS
    assert path.stat().st_size < 0.6 * len(direct.getvalue())
    ours = np.asarray(saved.convert("RGB"), float)
    theirs = np.asarray(Image.open(direct).convert("RGB"), float)
    assert ours.shape == theirs.shape
    assert tuple(ours[2, 2]) == (255.0, 255.0, 255.0)  # the white background stays white
    assert np.abs(ours - theirs).mean() < 2.0  # within 2 of 255 on average


def test_other_formats_are_written_as_they_are(tmp_path):
    figure, axes = plt.subplots()
    axes.plot([0, 1], [1, 0])
    assert save_figure(figure, tmp_path / "line.svg").read_text().lstrip().startswith("<?xml")

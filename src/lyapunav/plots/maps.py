"""The map of Figure 6, the environment's frames, and writing figures to files."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image

from lyapunav.files import atomic_path
from lyapunav.scenario import Scenario

FIGURE_FORMATS = (".png", ".svg", ".pdf")
#: The colours of a PNG figure's palette.
PNG_COLOURS = 256


def save_figure(figure: Figure, path: str | Path, dpi: int = 150) -> Path:
    """Write a figure atomically; the format follows the suffix (PNG, SVG or PDF).

    A PNG is written with a palette of :data:`PNG_COLOURS` colours chosen for the figure (no
    dithering): about a quarter of the bytes of matplotlib's true-colour PNG, which keeps a
    report of many figures small, and indistinguishable on these plots' flat colours and
    colour maps."""
    path = Path(path)
    kind = path.suffix[1:].lower()
    if path.suffix.lower() not in FIGURE_FORMATS:
        raise ValueError(f"{path}: figure format must be one of {', '.join(FIGURE_FORMATS)}")
    with atomic_path(path) as temporary:
        if kind == "png":
            drawn = io.BytesIO()
            figure.savefig(drawn, dpi=dpi, bbox_inches="tight", format="png")
            _palette_image(Image.open(drawn)).save(temporary, format="PNG")
        else:
            figure.savefig(temporary, dpi=dpi, bbox_inches="tight", format=kind)
    plt.close(figure)
    return path


def _palette_image(image: Image.Image) -> Image.Image:
    """The figure with a palette of :data:`PNG_COLOURS` colours (octree, no dithering), its
    near-white colours white again (the octree's averages move white paper to 251)."""
    palette = image.convert("RGB").quantize(
        PNG_COLOURS, Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE
    )
    colours = palette.getpalette() or []
    for start in range(0, len(colours), 3):
        if min(colours[start : start + 3]) >= 248:
            colours[start : start + 3] = [255, 255, 255]
    palette.putpalette(colours)
    return palette


def draw_scenario(axes: Axes, scenario: Scenario, *, outline: bool = True) -> None:
    """Draw the map as in Figure 6: obstacle points as blue crosses, the target as a green circle,
    the area outline (dashed, so that the exit, where no obstacle points stand, is visible)."""
    x_min, x_max, y_min, y_max = scenario.area
    if outline:
        axes.plot(
            [x_min, x_max, x_max, x_min, x_min],
            [y_min, y_min, y_max, y_max, y_min],
            color="0.6",
            linestyle="--",
            linewidth=0.8,
            label="area",
        )
    if len(scenario.obstacles):
        axes.plot(
            scenario.obstacles[:, 0],
            scenario.obstacles[:, 1],
            "x",
            color="tab:blue",
            markersize=5,
            label="obstacles",
        )
    target_x, target_y, _ = scenario.target
    axes.plot(
        target_x,
        target_y,
        "o",
        markersize=10,
        markerfacecolor="none",
        markeredgecolor="tab:green",
        markeredgewidth=2,
        label="target",
    )
    margin = 0.05 * max(x_max - x_min, y_max - y_min)
    axes.set_xlim(x_min - margin, x_max + margin)
    axes.set_ylim(y_min - margin, y_max + margin)
    axes.set_aspect("equal")
    axes.set_xlabel("x [m]")
    axes.set_ylabel("y [m]")


def scenario_figure(scenario: Scenario, start: tuple[float, float] | None = None) -> Figure:
    """Figure 6: the navigation map, with an optional sample start (red cross)."""
    figure, axes = plt.subplots(figsize=(6, 6))
    draw_scenario(axes, scenario)
    if start is not None:
        axes.plot(*start, "x", color="tab:red", markersize=10, markeredgewidth=2, label="start")
    axes.set_title(f"Scenario '{scenario.name}'")
    axes.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    return figure


class MapRenderer:
    """Frames of the environment (``render_mode="rgb_array"``): map, path and vehicle."""

    def __init__(self, scenario: Scenario, size_inches: float = 5.0, dpi: int = 80):
        self.figure = Figure(figsize=(size_inches, size_inches), dpi=dpi)

        self.canvas = FigureCanvasAgg(self.figure)
        self.axes = self.figure.add_subplot()
        draw_scenario(self.axes, scenario)
        (self.path_line,) = self.axes.plot([], [], "-", color="k", linewidth=1)
        (self.vehicle_marker,) = self.axes.plot([], [], "o", color="tab:red", markersize=6)
        self.heading = None
        self.arrow_length = 3 * scenario.speed * scenario.dt + 0.3

    def frame(self, path: np.ndarray, vehicle: np.ndarray) -> np.ndarray:
        """An (H, W, 3) uint8 image of the current episode."""
        self.path_line.set_data(path[:, 0], path[:, 1])
        self.vehicle_marker.set_data([vehicle[0]], [vehicle[1]])
        if self.heading is not None:
            self.heading.remove()
        self.heading = self.axes.annotate(
            "",
            xy=(
                vehicle[0] + self.arrow_length * np.cos(vehicle[2]),
                vehicle[1] + self.arrow_length * np.sin(vehicle[2]),
            ),
            xytext=(vehicle[0], vehicle[1]),
            arrowprops={"arrowstyle": "->", "color": "tab:red"},
        )
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        self.figure.clear()

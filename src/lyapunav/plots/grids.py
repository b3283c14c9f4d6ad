"""Pieces that the figures of an analysis share: a grid drawn as an image under the map, the
colour scale of L and Delta L, the range of values worth showing, a symmetric-log axis for the
values that span many decades, and labels placed so that their boxes do not overlap.

**Decision.** A signed quantity (Delta L always; L over a range that holds the target peak,
L <= 0) is drawn on a diverging colour map, white at 0, where the sign of Eq. 19 changes, with
the two signs scaled apart (so that a small positive Delta L, a violation, is as visible as a
large negative one). The 1 / dist_target^2 of Eq. 13 makes L and Delta L reach 1e11 and more
near the target: the whole-area surface of Delta L draws it on a symmetric-log axis
(:class:`SymLog`), the other figures clip to a range (the counted starts', :func:`interest_range`;
L no lower than -MaxReward).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib import colors
from matplotlib.axes import Axes
from matplotlib.backend_bases import RendererBase
from matplotlib.colorbar import Colorbar
from matplotlib.figure import Figure
from matplotlib.image import AxesImage
from matplotlib.text import Annotation, Text
from matplotlib.transforms import Bbox

from lyapunav.plots.maps import draw_scenario

if TYPE_CHECKING:
    from lyapunav.analysis.result import LyapunovAnalysis

#: The colour map of a signed quantity (white at 0) and that of a one-signed one.
DIVERGING = "RdBu_r"
SEQUENTIAL = "viridis"
#: Where a label may go around its anchor, tried in order (offsets in points): up right, down
#: right, up left, down left, then three times as far.
LABEL_OFFSETS = ((6, 6), (6, -6), (-6, 6), (-6, -6), (18, 18), (18, -18), (-18, 18), (-18, -18))
#: The free margin (points) that a label keeps around its box.
LABEL_GAP = 2.0


def interest_range(
    values: np.ndarray, counted: np.ndarray, floor: float | None = None
) -> tuple[float, float]:
    """The range of the counted values, its lower end raised to ``floor``, widened by 5%.

    For Delta L the floor is -MaxReward: a counted start has reward(s_0) < MaxReward, so
    Delta L < -MaxReward means that s_n lies in the target peak (reward(s_n) > MaxReward, the
    1 / dist_target^2 of Eq. 13 growing without bound), which is where the rest would be lost.
    """
    finite = values[counted & np.isfinite(values)]
    if finite.size == 0:
        return (-1.0, 1.0)
    low, high = float(finite.min()), float(finite.max())
    if floor is not None:
        low = min(max(low, floor), high)
    margin = 0.05 * (high - low) or 1.0
    return low - margin, high + margin


def finite_range(values: np.ndarray) -> tuple[float, float]:
    """The smallest and largest finite value, (-1, 1) without one."""
    finite = values[np.isfinite(values)]
    return (float(finite.min()), float(finite.max())) if finite.size else (-1.0, 1.0)


def half_cells(result: LyapunovAnalysis) -> tuple[float, float]:
    """Half the grid's spacing along x and y (0.5 m along an axis with a single start)."""
    x, y = result.x, result.y
    return (
        float(x[1] - x[0]) / 2 if x.size > 1 else 0.5,
        float(y[1] - y[0]) / 2 if y.size > 1 else 0.5,
    )


def grid_extent(result: LyapunovAnalysis) -> tuple[float, float, float, float]:
    """The area the grid's cells cover (each cell centred on its start), for ``imshow``."""
    x, y = result.x, result.y
    half_x, half_y = half_cells(result)
    return (x[0] - half_x, x[-1] + half_x, y[0] - half_y, y[-1] + half_y)


def cell_size(result: LyapunovAnalysis) -> float:
    """The grid's spacing (m), the larger of the two axes'; 0 for a single start."""
    steps = [abs(float(axis[1] - axis[0])) for axis in (result.x, result.y) if axis.size > 1]
    return max(steps, default=0.0)


def map_image(axes: Axes, result: LyapunovAnalysis, values: np.ndarray, **style: Any) -> AxesImage:
    """Grid values as an image under the map (origin at the lower left, cells centred)."""
    image = axes.imshow(
        values, origin="lower", extent=grid_extent(result), interpolation="nearest", **style
    )
    draw_scenario(axes, result.scenario)
    return image


def outline_cells(
    axes: Axes, result: LyapunovAnalysis, mask: np.ndarray, colour: str = "k"
) -> None:
    """A contour around the cells of ``mask`` (the violating starts), so that they stay visible
    where their colour is close to white (Delta L just above 0)."""
    if mask.any() and result.x.size > 1 and result.y.size > 1:
        axes.contour(
            result.x, result.y, mask.astype(float), levels=[0.5], colors=colour, linewidths=0.8
        )


def is_signed(quantity: str, low: float, high: float) -> bool:
    """Whether the quantity is drawn as signed: Delta L always, L over a range with both signs."""
    return quantity == "increment" or low < 0 < high


def colour_norm(quantity: str, low: float, high: float) -> colors.Normalize:
    """The colour scale of a quantity over [low, high]. A signed one's is centred on 0, each sign
    scaled to its own end (a one-signed Delta L range is mirrored, so that 0 stays white)."""
    if not is_signed(quantity, low, high):
        return colors.Normalize(vmin=low, vmax=high)
    span = max(abs(low), abs(high)) or 1.0
    vmin = low if low < 0 else -span
    vmax = high if high > 0 else span
    return colors.TwoSlopeNorm(vcenter=0.0, vmin=vmin, vmax=vmax)


def colour_style(quantity: str, low: float, high: float) -> dict[str, Any]:
    """``cmap`` and ``norm`` of a quantity over [low, high]: diverging and centred on 0 when
    signed (:func:`is_signed`), else sequential."""
    cmap = DIVERGING if is_signed(quantity, low, high) else SEQUENTIAL
    return {"cmap": cmap, "norm": colour_norm(quantity, low, high)}


def signed_colorbar(
    figure: Figure, image: Any, axes: Axes | list[Axes], low: float, high: float, label: str
) -> Colorbar:
    """A colour bar of a centred scale showing only [low, high], the values drawn (a one-signed
    Delta L shows one half of the diverging map)."""
    bar = figure.colorbar(image, ax=axes, shrink=0.8, label=label)
    bar.ax.set_ylim(low, high)
    return bar


@dataclass(frozen=True)
class SymLog:
    """A symmetric-log axis: linear within +-``linthresh`` (drawn as [-1, 1]), one unit per
    decade beyond. Over the whole area L and Delta L span twelve decades (L = -5e12 at a start
    on the target, Delta L = -3e11 where s_n comes near it, 1 / dist_target^2 of Eq. 13), which
    a linear axis flattens to one plane; the values themselves are not changed, only drawn."""

    linthresh: float

    @classmethod
    def of(cls, values: np.ndarray) -> SymLog:
        """The axis for ``values``: linear up to the power of ten nearest the median of their
        magnitudes (the ordinary starts, a reward's worth), logarithmic beyond."""
        magnitude = np.abs(values[np.isfinite(values) & (values != 0)])
        if magnitude.size == 0:
            return cls(1.0)
        return cls(float(10.0 ** np.round(np.log10(np.median(magnitude)))))

    def forward(self, values: np.ndarray | float) -> np.ndarray:
        """The drawn coordinate of ``values`` (NaN stays NaN)."""
        scaled = np.asarray(values, dtype=np.float64) / self.linthresh
        with np.errstate(divide="ignore", invalid="ignore"):
            logarithmic = np.sign(scaled) * (1.0 + np.log10(np.abs(scaled)))
        return np.where(np.abs(scaled) <= 1.0, scaled, logarithmic)

    def ticks(self, low: float, high: float, most: int = 3) -> tuple[np.ndarray, list[str]]:
        """Tick positions (drawn coordinates) and labels (values) over the values [low, high]:
        0 and decades beyond ``linthresh`` (``linthresh`` itself only on a side that reaches no
        further decade, so that no two ticks crowd), at most ``most`` per sign, the largest
        kept. The ticks may lie a little beyond [low, high]: the axis is to be widened to them."""
        values = [0.0]
        for sign, end in ((-1.0, low), (1.0, high)):
            if sign * end < self.linthresh / 2:
                continue
            top = math.floor(math.log10(sign * end / self.linthresh) + 1e-9)
            decades = range(top, 0, -math.ceil(top / most)) if top > 0 else [0]
            values += [sign * self.linthresh * 10.0**k for k in decades]
        values = sorted(values)
        labels = [f"{value:.3g}".replace("e+0", "e").replace("e+", "e") for value in values]
        return self.forward(np.array(values)), labels

    def label(self, name: str) -> str:
        """The axis label: the name and the transform."""
        return f"{name} (symlog, linear within +-{self.linthresh:g})"


def label_box(label: Text, renderer: RendererBase) -> Bbox:
    """The window extent (pixels) of a drawn label, its box included."""
    extent = label.get_window_extent(renderer)
    patch = label.get_bbox_patch()
    if patch is None:
        return extent
    label.update_bbox_position_size(renderer)
    return Bbox.union([extent, patch.get_window_extent(renderer)])


def place_label(
    axes: Axes,
    text: str,
    anchors: Sequence[tuple[float, float]],
    taken: list[Bbox],
    **style: Any,
) -> Annotation | None:
    """Annotate the first of ``anchors`` (data coordinates) around which ``text`` fits: at the
    first offset of :data:`LABEL_OFFSETS` where its box stays inside the axes and overlaps none
    of ``taken`` (window extents, checked after drawing; the figure's layout must be final, see
    ``Figure.draw_without_rendering``). The box is added to ``taken``; None when nothing fits
    (the label is dropped, not drawn over another)."""
    renderer = axes.figure.canvas.get_renderer()
    inside = axes.get_window_extent(renderer)
    gap = LABEL_GAP * axes.figure.dpi / 72.0
    for anchor in anchors:
        for dx, dy in LABEL_OFFSETS:
            label = axes.annotate(
                text,
                anchor,
                xytext=(dx, dy),
                textcoords="offset points",
                ha="left" if dx > 0 else "right",
                va="bottom" if dy > 0 else "top",
                **style,
            )
            box = label_box(label, renderer).padded(gap)
            fits = inside.containsx(box.x0) and inside.containsx(box.x1)
            fits = fits and inside.containsy(box.y0) and inside.containsy(box.y1)
            if fits and not any(box.overlaps(other) for other in taken):
                taken.append(box)
                return label
            label.remove()
    return None


__all__ = [
    "DIVERGING",
    "SEQUENTIAL",
    "SymLog",
    "cell_size",
    "colour_norm",
    "colour_style",
    "finite_range",
    "grid_extent",
    "half_cells",
    "interest_range",
    "is_signed",
    "label_box",
    "map_image",
    "outline_cells",
    "place_label",
    "signed_colorbar",
]

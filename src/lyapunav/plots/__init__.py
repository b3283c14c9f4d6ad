"""Figures (matplotlib, Agg): the map, the trajectories and the Lyapunov analysis.

Every figure is a function of a scenario or a result and returns a matplotlib ``Figure``;
:func:`save_figure` writes it atomically as PNG, SVG or PDF (from the suffix).

- :mod:`lyapunav.plots.maps`: the map of Figure 6 and the environment's frames;
- :mod:`lyapunav.plots.trajectories`: trajectories on the map (Figures 9, 14), reward and L
  along them (Figure 8);
- :mod:`lyapunav.plots.analysis`: the surfaces of L and Delta L (Figures 10-12, 15-17), the
  regions of positive and negative Delta L (Figures 13, 18), the violating starts (Figure 19) and
  the navigation outcome of every start.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

from lyapunav.plots.analysis import (  # noqa: E402
    ANALYSIS_FIGURES,
    increment_regions_figure,
    outcome_figure,
    surface_figure,
    violations_figure,
    write_analysis_figures,
)
from lyapunav.plots.maps import (  # noqa: E402
    FIGURE_FORMATS,
    MapRenderer,
    draw_scenario,
    save_figure,
    scenario_figure,
)
from lyapunav.plots.trajectories import (  # noqa: E402
    trajectories_figure,
    trajectory_values_figure,
)

__all__ = [
    "ANALYSIS_FIGURES",
    "FIGURE_FORMATS",
    "MapRenderer",
    "draw_scenario",
    "increment_regions_figure",
    "outcome_figure",
    "save_figure",
    "scenario_figure",
    "surface_figure",
    "trajectories_figure",
    "trajectory_values_figure",
    "violations_figure",
    "write_analysis_figures",
]

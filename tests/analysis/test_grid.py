"""The grid of starts (Decision (grid)): every step inside the area."""

from __future__ import annotations

import numpy as np

from lyapunav.analysis.grid import grid_axis


def test_grid_axis_holds_every_step_inside_the_area():
    axis = grid_axis(0.0, 14.0, 0.1)
    assert axis.size == 141 and axis[0] == 0.0 and axis[-1] == 14.0
    assert axis[6] == 0.6
    odd = grid_axis(0.0, 14.0, 0.3)
    assert odd.size == 47 and odd[-1] <= 14.0
    np.testing.assert_array_equal(grid_axis(0.0, 1.0, 1.0), [0.0, 1.0])

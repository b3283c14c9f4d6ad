"""Violation zones: 4-connectivity, the worst first, their areas and where they lie."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunav.analysis.zones import violation_zones


def test_zones_use_4_connectivity_and_come_worst_first():
    violating = np.array(
        [
            [1, 1, 0, 0, 0],
            [1, 0, 0, 0, 1],
            [0, 0, 0, 1, 0],  # touches the cell above-right only by a corner
            [0, 0, 0, 0, 0],
        ],
        dtype=bool,
    )
    increment = np.full(violating.shape, -1.0)
    increment[0, 0], increment[0, 1], increment[1, 0] = 0.5, 2.0, 0.1
    increment[1, 4], increment[2, 3] = 3.0, 0.0
    x, y = np.arange(5) * 0.5, np.arange(4) * 0.5
    labels, zones = violation_zones(violating, increment, x, y)
    assert [zone.cells for zone in zones] == [1, 3, 1]
    assert [zone.worst_increment for zone in zones] == [3.0, 2.0, 0.0]
    first, second, third = zones
    assert first.worst_at == (2.0, 0.5) and first.bbox == (2.0, 2.0, 0.5, 0.5)
    assert second.bbox == (0.0, 0.5, 0.0, 0.5) and second.worst_at == (0.5, 0.0)
    assert second.area_m2 == pytest.approx(0.75)
    assert second.centroid == pytest.approx((0.5 / 3, 0.5 / 3))
    assert third.worst_at == (1.5, 1.0)
    assert labels[1, 4] == 1 and labels[0, 0] == 2 and labels[2, 3] == 3 and labels[3].sum() == 0

"""The one JSON writer: strict JSON with null for undefined numbers, numpy types as Python's."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lyapunav.files import to_json


def test_non_finite_numbers_become_null():
    data = {"nan": float("nan"), "inf": float("inf"), "low": -np.inf, "f32": np.float32("nan")}

    text = to_json(data)

    assert json.loads(text) == {"nan": None, "inf": None, "low": None, "f32": None}
    assert "NaN" not in text and "Infinity" not in text


def test_numpy_values_become_python_values():
    data = {
        "count": np.int64(3),
        "flag": np.bool_(True),
        "share": np.float32(0.5),
        "grid": np.array([[1.0, np.nan], [np.inf, 2.0]], np.float32),
        "pair": (np.int32(1), 2.5),
        np.int64(7): "numpy key",
        "path": Path("runs") / "a",
    }

    assert json.loads(to_json(data)) == {
        "count": 3,
        "flag": True,
        "share": 0.5,
        "grid": [[1.0, None], [None, 2.0]],
        "pair": [1, 2.5],
        "7": "numpy key",
        "path": str(Path("runs") / "a"),
    }


def test_objects_with_to_dict_and_the_layout():
    class Named:
        def to_dict(self):
            return {"name": "paper", "limit": float("nan")}

    assert to_json({"scenario": Named()}) == (
        '{\n  "scenario": {\n    "name": "paper",\n    "limit": null\n  }\n}\n'
    )
    assert to_json([1], end="") == "[\n  1\n]"


def test_anything_else_is_refused():
    with pytest.raises(TypeError, match="cannot store object"):
        to_json({"x": object()})

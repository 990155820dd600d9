"""Result documents as strict JSON (``heliform_core.jsondoc``)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from heliform_core import jsondoc


def test_non_finite_figures_become_null_at_any_depth() -> None:
    doc = {"a": math.nan, "b": [1.0, math.inf, (-math.inf, 2)], "c": {"d": np.float64("nan"), "e": "nan"}}
    text = jsondoc.dumps(doc)
    assert json.loads(text) == {"a": None, "b": [1.0, None, [None, 2]], "c": {"d": None, "e": "nan"}}
    assert "NaN" not in text and "Infinity" not in text


def test_what_default_makes_is_checked_too() -> None:
    # A non-finite number that only the caller's default= produces cannot slip through as NaN.
    with pytest.raises(ValueError, match="Out of range float"):
        jsondoc.dumps({"x": np.float32("nan")}, default=lambda o: float(o))

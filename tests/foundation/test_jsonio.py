import json
from pathlib import Path

import numpy as np
import pytest

from edgeagent.jsonio import dumps, finite


def test_numpy_paths_and_non_finite_values_become_strict_json():
    text = dumps({"a": np.arange(3, dtype=np.int64), "b": np.float32(1.5), "p": Path("/x"), "n": [float("nan"), np.inf]})
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": [0, 1, 2], "b": 1.5, "p": "/x", "n": [None, None]}


def test_unknown_types_are_an_error_naming_the_type():
    with pytest.raises(TypeError, match="object"):
        dumps({"x": object()})


def test_finite_keeps_finite_values_and_stringifies_keys():
    assert finite({1: [1.0, (2.0, float("-inf"))]}) == {"1": [1.0, [2.0, None]]}

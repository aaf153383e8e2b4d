"""One JSON encoding for everything edgeagent writes (bundle manifests, database rows, bench reports).

numpy arrays and scalars become lists and numbers, paths become strings, and NaN/inf become ``null``
(JSON has no such values; Python's ``json`` would otherwise write ``NaN``, which other tools reject).
Anything else is a programming error and raises ``TypeError`` naming the type.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["dumps", "json_default", "finite"]


def json_default(value: Any) -> Any:
    """``default=`` hook for :func:`json.dumps`: numpy values and paths; anything else is a ``TypeError``."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def finite(value: Any) -> Any:
    """``value`` with every non-finite float replaced by ``None``, recursively through dicts and lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite(v) for v in value]
    return value


def dumps(value: Any, *, indent: int | None = None) -> str:
    """Strict JSON text of ``value``: numpy and paths converted, NaN/inf as ``null``, never ``NaN``."""
    plain = json.loads(json.dumps(value, default=json_default))
    return json.dumps(finite(plain), indent=indent, allow_nan=False)

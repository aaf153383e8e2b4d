"""The simulated pointmap model (placeholder until implemented)."""

from __future__ import annotations

ERROR_MODEL: dict = {}

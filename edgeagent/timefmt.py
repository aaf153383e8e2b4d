"""The one way edgeagent writes a span of time for a person: ``42 s``, ``7 min``, ``3 h 05 min``,
``2 d 04 h`` (a foundation module, no I/O).

The dashboard, ``edgeagent status``, the store's agent summary (``last heartbeat 15 s ago``) and the
survey build's progress ETA all use
:func:`duration` and :func:`age`, so one span reads the same everywhere.
"""

from __future__ import annotations

__all__ = ["dash", "duration", "age"]

#: Shown where a value is not known yet.
dash = "–"


def duration(seconds: float | None) -> str:
    """A span of ``seconds`` as ``42 s`` (under 2 min), ``7 min`` (under 1 h), ``3 h 05 min`` (under a day),
    ``2 d 04 h``, truncated to whole units; negative spans count as 0; :data:`dash` for None."""
    if seconds is None:
        return dash
    s = int(max(0.0, seconds))
    if s < 120:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min"
    if s < 86400:
        return f"{s // 3600} h {s % 3600 // 60:02d} min"
    return f"{s // 86400} d {s % 86400 // 3600:02d} h"


def age(seconds: float | None) -> str:
    """An age as ``0.4 s`` (one decimal under 10 s), then as :func:`duration`; :data:`dash` when unknown.
    A negative age (clock skew between the daemon and the reader) counts as 0."""
    if seconds is None:
        return dash
    seconds = max(0.0, seconds)
    if seconds < 10:
        return f"{seconds:.1f} s"
    return duration(seconds)

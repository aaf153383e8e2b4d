"""One logger tree (``edgeagent.*``), plain format to stderr, passwords masked in every record."""

from __future__ import annotations

import logging
import sys

from edgeagent.redact import RedactingFilter

__all__ = ["setup_logging"]


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is now (tests and the TUI replace it)."""

    @property  # type: ignore[override]
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value) -> None:
        pass


def setup_logging(level: str = "INFO") -> None:
    """Send ``edgeagent`` logs to stderr; no colour codes (journald reads plain text)."""
    root = logging.getLogger("edgeagent")
    for handler in list(root.handlers):
        if getattr(handler, "_edgeagent", False):
            root.removeHandler(handler)
    handler = _StderrHandler()
    handler._edgeagent = True  # type: ignore[attr-defined]
    # journald adds its own timestamps; a TTY user wants them.
    fmt = "%(asctime)s %(levelname)s %(name)s: %(message)s" if sys.stderr.isatty() else "%(levelname)s %(name)s: %(message)s"
    handler.setFormatter(logging.Formatter(fmt, "%H:%M:%S"))
    handler.addFilter(RedactingFilter())
    root.addHandler(handler)
    root.setLevel(level.upper())
    root.propagate = False

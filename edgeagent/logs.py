"""One logger tree (``edgeagent.*``), plain format to stderr, passwords masked in every record.

Under systemd, stderr is the journal (``$JOURNAL_STREAM`` names its device and inode): every line then
starts with its syslog priority (``<3>`` error ... ``<7>`` debug), which journald strips and keeps as
the entry's priority, so ``journalctl -p warning`` works. On a terminal the plain format stays.
"""

from __future__ import annotations

import logging
import os
import sys

from edgeagent.redact import RedactingFilter

__all__ = ["setup_logging", "JournalFormatter", "syslog_priority", "stderr_is_journal"]

#: logging level -> syslog priority (sd-daemon(3): <2> crit, <3> err, <4> warning, <6> info, <7> debug).
_PRIORITIES = ((logging.CRITICAL, 2), (logging.ERROR, 3), (logging.WARNING, 4), (logging.INFO, 6))


def syslog_priority(levelno: int) -> int:
    """The syslog priority of a logging level (anything below INFO is debug, 7)."""
    for level, prio in _PRIORITIES:
        if levelno >= level:
            return prio
    return 7


class JournalFormatter(logging.Formatter):
    """Prefix every line of a record (tracebacks included) with ``<priority>``, as journald reads it."""

    def format(self, record: logging.LogRecord) -> str:
        prefix = f"<{syslog_priority(record.levelno)}>"
        return "\n".join(prefix + line for line in super().format(record).split("\n"))


def stderr_is_journal(stream=None, environ=None) -> bool:
    """True when ``stream`` (stderr) is the journal's stream: ``$JOURNAL_STREAM`` is ``device:inode`` of it."""
    env = os.environ if environ is None else environ
    value = env.get("JOURNAL_STREAM", "")
    if not value:
        return False
    stream = sys.stderr if stream is None else stream
    try:
        dev, ino = (int(v) for v in value.split(":", 1))
        st = os.fstat(stream.fileno())
    except (ValueError, OSError, AttributeError):
        return False
    return (st.st_dev, st.st_ino) == (dev, ino)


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
    if stderr_is_journal():
        # journald adds its own timestamps and takes the level from the prefix.
        handler.setFormatter(JournalFormatter("%(name)s: %(message)s"))
    else:
        # A TTY user wants timestamps.
        fmt = "%(asctime)s %(levelname)s %(name)s: %(message)s" if sys.stderr.isatty() else "%(levelname)s %(name)s: %(message)s"
        handler.setFormatter(logging.Formatter(fmt, "%H:%M:%S"))
    handler.addFilter(RedactingFilter())
    root.addHandler(handler)
    root.setLevel(level.upper())
    root.propagate = False

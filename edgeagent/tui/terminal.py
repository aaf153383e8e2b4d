"""The smallest terminal the dashboard draws in, and the check made before anything is drawn.

A terminal of 0 x 0 characters (a detached pty, a serial console that reports no size) used to end in
"division by zero" from the image widget's cell-size probe at import; the check here runs before that
import (:mod:`edgeagent.commands.dashboard`) and again when the app mounts (:class:`DashboardApp`), and
names the size found and the size needed. No Textual import: the command calls it first.
"""

from __future__ import annotations

import os
import sys

__all__ = ["MIN_COLUMNS", "MIN_LINES", "too_small", "terminal_size"]

#: The dashboard needs at least this many columns and lines (the camera table, the header and a footer).
MIN_COLUMNS = 40
MIN_LINES = 12


def too_small(columns: int, lines: int) -> str | None:
    """Why a ``columns`` x ``lines`` terminal cannot hold the dashboard (None: it can)."""
    if columns >= MIN_COLUMNS and lines >= MIN_LINES:
        return None
    return (f"the terminal is {columns} x {lines} characters; the dashboard needs at least {MIN_COLUMNS} x "
            f"{MIN_LINES}: enlarge the window (or `stty cols {max(columns, MIN_COLUMNS)} rows "
            f"{max(lines, MIN_LINES)}`), or use `edgeagent status` for a text report")


def terminal_size() -> tuple[int, int] | None:
    """``(columns, lines)`` of the terminal on stdout, or None when stdout is not a terminal."""
    out = sys.__stdout__
    try:
        if out is None or not out.isatty():
            return None
        size = os.get_terminal_size(out.fileno())
    except (OSError, ValueError):
        return None
    return size.columns, size.lines

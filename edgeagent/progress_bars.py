"""Progress of long commands (survey build, sim generate, survey describe) on stderr.

On a terminal each phase is a ``rich.progress`` bar (Textual already brings rich), redrawn in place. Off
a terminal (a log file, journald, CI) a phase prints plain lines: its first, one per tenth of its items,
and its last, so a log gets whole lines and never ``\\r``-joined ones. stdout stays free for ``--json``.
"""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO

from edgeagent.timefmt import duration

__all__ = ["Progress"]


class Progress:
    """Phases of one long command: :meth:`phase` reports ``done`` of ``total`` items (or a note alone),
    :meth:`info` prints a line of its own, :meth:`close` ends the bars (also on leaving a ``with``)."""

    def __init__(self, prefix: str, stream: TextIO | None = None, quiet: bool = False, *, tty: bool | None = None):
        self.prefix = prefix
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self.tty = (hasattr(self.stream, "isatty") and self.stream.isatty()) if tty is None else tty
        self._started: dict[str, tuple[float, int]] = {}
        self._tenth: dict[str, int] = {}
        self._bars: Any = None  # rich.progress.Progress, made on the first phase on a terminal
        self._tasks: dict[str, Any] = {}

    # -- reporting ---------------------------------------------------------------------------------------

    def phase(self, name: str, done: int | None = None, total: int | None = None, note: str = "") -> None:
        if self.quiet:
            return
        if self.tty:
            self._draw(name, done, total, note)
            return
        if total:
            done = done or 0
            tenth = min(10, 10 * done // total)
            if 0 < done < total and self._tenth.get(name) == tenth:
                return
            self._tenth[name] = tenth
        print(self.line(name, done, total, note), file=self.stream, flush=True)

    def info(self, text: str) -> None:
        if self.quiet:
            return
        if self._bars is not None:
            self._bars.console.print(text, markup=False, highlight=False)
        else:
            print(text, file=self.stream, flush=True)

    def close(self) -> None:
        if self._bars is not None:
            self._bars.stop()
            self._bars = None
            self._tasks.clear()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the two renderings --------------------------------------------------------------------------------

    def line(self, name: str, done: int | None, total: int | None, note: str = "") -> str:
        """The plain line: ``<prefix> <phase> [#####.....] done/total note ETA 3 min``."""
        bar = ""
        if total:
            k = int(20 * (done or 0) / total)
            bar = f" [{'#' * k}{'.' * (20 - k)}] {done or 0}/{total}"
            eta = self._eta(name, done or 0, total)
            if eta:
                note = f"{note} ETA {eta}".strip()
        return f"{self.prefix} {name:<10}{bar} {note}".rstrip()

    def _eta(self, name: str, done: int, total: int) -> str:
        """Time left for phase ``name`` from its rate so far (items done since its first report)."""
        now = time.perf_counter()
        t0, d0 = self._started.setdefault(name, (now, done))
        if done >= total or done <= d0 or now - t0 < 1.0:
            return ""
        return duration((now - t0) / (done - d0) * (total - done))

    def _draw(self, name: str, done: int | None, total: int | None, note: str) -> None:
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )
        from rich.progress import Progress as Bars

        if self._bars is None:
            self._bars = Bars(
                TextColumn(f"{self.prefix} {{task.description:<10}}", markup=False),
                BarColumn(bar_width=24),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                TextColumn("{task.fields[note]}", markup=False),
                console=Console(file=self.stream, highlight=False),
                auto_refresh=False,  # redrawn on each report: no thread of its own
            )
            self._bars.start()
        task = self._tasks.get(name)
        if task is None:
            task = self._tasks[name] = self._bars.add_task(name, total=total, completed=done or 0, note=note)
        else:
            self._bars.update(task, total=total, completed=done or 0, note=note)
        self._bars.refresh()

"""The dashboard's top bar: site, whether the agent runs (from its heartbeat), version, uptime."""

from __future__ import annotations

from rich.text import Text
from textual.widgets import Static

from edgeagent import __version__
from edgeagent.store.records import Snapshot
from edgeagent.tui.format import CameraView, age, clock_utc, duration, state_counts

#: How the header's camera counts are styled, by state (the rest plain).
_COUNT_STYLES = {"live": "bold", "down": "bold reverse", "stale": "italic reverse", "unknown": "italic"}


class StatusHeader(Static):
    """Two lines: the site and the agent's state; the database figures and the time of the poll.

    CSS classes ``-running`` / ``-stopped`` / ``-error`` colour it (``dashboard.tcss``).
    """

    def __init__(self, site_name: str, **kwargs):
        super().__init__("", **kwargs)
        self.site_name = site_name
        #: The cameras counted by state at the last :meth:`show`.
        self.counts: dict[str, int] = {}

    def on_mount(self) -> None:
        self.show_message("reading the database …")

    def _set_state(self, state: str) -> None:
        for cls in ("-running", "-stopped", "-error"):
            self.set_class(cls == f"-{state}", cls)

    def show_message(self, message: str, *, error: bool = False) -> None:
        """A line of text instead of the agent's state (no database yet, read failure)."""
        self._set_state("error" if error else "stopped")
        self.update(Text.assemble((f" {self.site_name} ", "bold"), f" · {message}", f"\n edgeagent {__version__}"))

    def show(self, snap: Snapshot, views: tuple[CameraView, ...] = ()) -> None:
        """The agent's state and, from ``views``, the cameras counted by state (stale ones included)."""
        a = snap.agent
        site = a.site_name or self.site_name
        if a.running and a.store_failing_since is not None:
            self._set_state("error")  # alive, but nothing it does is being saved
            state = Text.assemble(
                ("● agent running, STORE FAILING", "bold"),
                f" since {clock_utc(a.store_failing_since)} ({age(snap.now - a.store_failing_since)} ago): "
                f"{a.store_error or 'unknown error'} · pid {a.pid} · heartbeat {age(a.beat_age_s)} ago",
            )
        elif a.running:
            self._set_state("running")
            state = Text.assemble(
                ("● agent running", "bold"),
                f" · pid {a.pid} · heartbeat {age(a.beat_age_s)} ago · up {duration(a.uptime_s)}",
                f" · {a.status}" if a.status else "",
            )
        else:
            self._set_state("stopped")
            state = Text.assemble(("○ agent NOT RUNNING", "bold"), f" · {a.summary.removeprefix('not running: ')}")
        version = a.version or __version__
        if a.version and a.version != __version__:
            version += f" (dashboard {__version__})"
        n_active = len(snap.active_alarms)
        self.counts = state_counts(views)
        counts: list[str | tuple[str, str]] = [f" edgeagent {version} · {len(snap.cameras)} cameras"]
        for i, (st, n) in enumerate(self.counts.items()):
            counts += [": " if i == 0 else ", ", (f"{n} {st}", _COUNT_STYLES.get(st, ""))]
        second = (
            f" · {snap.registrations_total} registrations · "
            f"{snap.clouds_total} clouds · {n_active} active alarm{'s' if n_active != 1 else ''} · "
            f"read {clock_utc(snap.now)}"
        )
        # One line each, cut at the edge: a long daemon status must not push the camera counts out of view.
        first = Text.assemble((f" {site} ", "bold"), " · ", state, no_wrap=True, overflow="ellipsis")
        first.truncate(max(20, self.size.width or 200), overflow="ellipsis")
        self.update(Text.assemble(first, "\n", *counts, second, no_wrap=True, overflow="ellipsis"))

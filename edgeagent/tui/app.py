"""The edgeagent dashboard (Textual): reads the daemon's database, never calls into the pipeline.

Layout: :class:`StatusHeader` (site, agent running or not, version, uptime), :class:`CameraTable`,
:class:`CameraDetail` for the highlighted camera and :class:`AlarmTable`, then a status line and the
key help. A ``@work(thread=True, exclusive=True)`` worker polls the database about once a second through
:class:`edgeagent.store.reader.StoreReader` (one read transaction per poll) and posts a message; a lock
makes a slow poll skip the next tick instead of overlapping it.

The database is opened read-only, with one exception: ``a`` acknowledges the highlighted alarm through a
separate, short-lived writer connection that sets ``alarms.acknowledged`` only
(:func:`edgeagent.store.reader.acknowledge_alarm`). ``e`` writes the site cloud with the same function as
``edgeagent export``; that import is deferred until the key is pressed.

Styles live in ``dashboard.tcss``. Times come from an injectable ``clock`` so that tests and snapshots
are deterministic.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from textual import on, work
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Vertical
from textual.message import Message
from textual.reactive import reactive
from textual.widgets import DataTable, Footer, Label, Static
from textual.worker import Worker, WorkerState

from edgeagent.errors import EdgeAgentError
from edgeagent.redact import redact
from edgeagent.store.reader import StoreReader, acknowledge_alarm, crane_geometry_from_config
from edgeagent.store.records import Snapshot
from edgeagent.tui.components import AlarmTable, CameraDetail, CameraTable, StatusHeader

__all__ = ["DashboardApp", "run_dashboard"]


class SnapshotReady(Message):
    """A poll read the database."""

    def __init__(self, snapshot: Snapshot):
        super().__init__()
        self.snapshot = snapshot


class PollFailed(Message):
    """A poll could not read the database (missing, not an edgeagent database, I/O error)."""

    def __init__(self, error: str):
        super().__init__()
        self.error = error


class ActionDone(Message):
    """An export or an acknowledgement finished; ``error`` is set when it failed."""

    def __init__(self, action: str, text: str, error: bool = False):
        super().__init__()
        self.action, self.text, self.error = action, text, error


class DashboardApp(App[None]):
    """The dashboard on the database ``cfg.database_path``.

    ``clock`` gives UNIX seconds (ages are computed from it); ``refresh_s=None`` polls only on start and
    on ``r`` (tests); ``export_dir`` defaults to ``<state_dir>/exports``.
    """

    CSS_PATH = "dashboard.tcss"
    TITLE = "edgeagent dashboard"
    ENABLE_COMMAND_PALETTE = False
    BINDINGS = [
        Binding("a", "acknowledge", "Acknowledge alarm"),
        Binding("e", "export", "Export site cloud"),
        Binding("r", "refresh", "Refresh"),
        Binding("tab", "focus_next", "Next pane", show=False),
        Binding("q", "quit", "Quit"),
    ]

    snapshot: reactive[Snapshot | None] = reactive(None, init=False)
    selected: reactive[str | None] = reactive(None, init=False)

    def __init__(
        self,
        cfg: Any,
        *,
        clock: Callable[[], float] = time.time,
        refresh_s: float | None = 1.0,
        export_dir: str | Path | None = None,
    ):
        super().__init__()
        self.cfg = cfg
        self.db_path = Path(cfg.database_path)
        self.clock = clock
        self.refresh_s = refresh_s
        self.export_dir = Path(export_dir) if export_dir else Path(cfg.site.state_dir) / "exports"
        self.poll_error: str | None = None
        self.last_export: Any = None
        self._reader: StoreReader | None = None
        self._poll_lock = threading.Lock()

    # ------------------------------------------------------------------------------------------ layout

    def compose(self) -> ComposeResult:
        yield StatusHeader(self.cfg.site.name, id="header")
        yield CameraTable(id="cameras")
        yield CameraDetail(id="detail")
        with Vertical(id="alarms-pane"):
            yield Label("Alarms, newest first (a: acknowledge the highlighted one)", id="alarms-title")
            yield AlarmTable(id="alarms")
        yield Static("", id="status-line")
        yield Footer()

    def on_mount(self) -> None:
        self.query_one(CameraTable).focus()
        self.poll()
        if self.refresh_s:
            self.set_interval(self.refresh_s, self.poll)

    def on_unmount(self) -> None:
        with self._poll_lock:
            if self._reader is not None:
                self._reader.close()
                self._reader = None

    # ------------------------------------------------------------------------------------------ polling

    @work(thread=True, exclusive=True, group="poll", exit_on_error=False)
    def poll(self) -> None:
        """Read one snapshot in a thread and post it; skip this tick if the last poll still runs."""
        if not self._poll_lock.acquire(blocking=False):
            return
        try:
            if self._reader is None:
                self._reader = StoreReader(self.db_path, clock=self.clock, crane_geometry=crane_geometry_from_config(self.cfg))
            self.post_message(SnapshotReady(self._reader.snapshot()))
        except EdgeAgentError as exc:
            self._drop_reader()
            self.post_message(PollFailed(str(exc)))
        except BaseException:
            self._drop_reader()  # reopen on the next tick; on_worker_state_changed reports the error
            raise
        finally:
            self._poll_lock.release()

    def _drop_reader(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def on_snapshot_ready(self, message: SnapshotReady) -> None:
        self.poll_error = None
        self.snapshot = message.snapshot

    def on_poll_failed(self, message: PollFailed) -> None:
        self.poll_error = message.error
        self.query_one(StatusHeader).show_message(message.error, error=True)

    def watch_snapshot(self, snap: Snapshot | None) -> None:
        if snap is None:
            return
        self.query_one(StatusHeader).show(snap)
        names = [c.name for c in snap.cameras]
        if self.selected not in names:
            self.selected = names[0] if names else None
        self.query_one(CameraTable).show(snap.cameras, self.selected)
        self.query_one(AlarmTable).show(snap.alarms, snap.now)
        self._show_detail()

    def watch_selected(self, _name: str | None) -> None:
        self._show_detail()

    def _show_detail(self) -> None:
        snap = self.snapshot
        if snap is None:
            return
        cam = snap.camera(self.selected) if self.selected else None
        self.query_one(CameraDetail).show(cam, snap.recent.get(self.selected or "", ()))

    @on(DataTable.RowHighlighted, "#cameras")
    def _camera_highlighted(self, event: DataTable.RowHighlighted) -> None:
        if event.row_key.value is not None:
            self.selected = event.row_key.value

    # ------------------------------------------------------------------------------------------ actions

    def _say(self, text: str, *, error: bool = False) -> None:
        line = self.query_one("#status-line", Static)
        line.set_class(error, "-error")
        line.update(text)

    def action_refresh(self) -> None:
        self.poll()

    def action_export(self) -> None:
        self._say("exporting the latest site cloud …")
        self._export()

    @work(thread=True, exclusive=True, group="export", exit_on_error=False)
    def _export(self) -> None:
        from edgeagent.export import default_export_path, export_site_cloud

        try:
            fmt = getattr(getattr(self.cfg, "export", None), "format", "ply")  # [export] format: ply, las or laz
            base = out = self.export_dir / default_export_path(".", fmt, now=self.clock()).name
            n = 1
            while out.exists():  # two exports in one second: a fresh name, never an overwrite
                n += 1
                out = base.with_name(f"{base.stem}-{n}{base.suffix}")
            result = export_site_cloud(self.cfg, out, parents=True, clock=self.clock)
        except EdgeAgentError as exc:
            self.post_message(ActionDone("export", f"export failed: {exc}", error=True))
            return
        self.last_export = result
        self.post_message(ActionDone(
            "export", f"exported {result.point_count} points from {len(result.cameras)} camera(s) to {result.path}"))

    def action_acknowledge(self) -> None:
        alarm = self.query_one(AlarmTable).highlighted_alarm()
        if alarm is None:
            self._say("no alarm to acknowledge")
            return
        if alarm.acknowledged is not None:
            self._say(f"alarm {alarm.id} ({alarm.kind}) is already acknowledged")
            return
        self._acknowledge(alarm.id, alarm.kind)

    @work(thread=True, group="acknowledge", exit_on_error=False)
    def _acknowledge(self, alarm_id: int, kind: str) -> None:
        try:
            ok = acknowledge_alarm(self.db_path, alarm_id, when=self.clock())
        except EdgeAgentError as exc:
            self.post_message(ActionDone("acknowledge", f"acknowledge failed: {exc}", error=True))
            return
        text = f"acknowledged alarm {alarm_id} ({kind})" if ok else f"alarm {alarm_id} no longer exists"
        self.post_message(ActionDone("acknowledge", text))

    def on_worker_state_changed(self, event: Worker.StateChanged) -> None:
        """The one handler for unexpected worker failures: say so and keep the dashboard running."""
        if event.state != WorkerState.ERROR:
            return
        err = event.worker.error
        text = redact(f"{event.worker.name} failed: {type(err).__name__}: {err}")
        if event.worker.group == "poll":
            self.poll_error = text
            self.query_one(StatusHeader).show_message(text, error=True)
        self._say(text, error=True)
        self.notify(text, severity="error", timeout=8)

    def on_action_done(self, message: ActionDone) -> None:
        """The one handler for the results (and failures) of the action workers."""
        self._say(message.text, error=message.error)
        if message.error:
            self.notify(message.text, severity="error", timeout=8)
        if message.action == "acknowledge":
            self.poll()


def run_dashboard(cfg: Any) -> None:
    """Run the dashboard in this terminal until ``q``."""
    DashboardApp(cfg).run()

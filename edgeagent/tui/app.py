"""The edgeagent dashboard (Textual): reads the daemon's database, never calls into the pipeline.

Layout: :class:`StatusHeader` (site, agent running or not, version, uptime, cameras counted by state),
:class:`CameraTable`, :class:`CameraDetail` for the highlighted camera (its fields with their ages, its
stored view, plots over the selected window) and :class:`AlarmTable` (active and recent alarms, or the
history of cleared ones; with ``[sitemodel] enabled``, ``c`` puts the :class:`ChangesTable` of the site
model's change regions, newest first, in its place; once the daemon has judged the as-planned IFC, or with
``[progress] ifc`` set, ``b`` puts the Progress pane there: counts per storey and class, and the elements whose
status changed today, :mod:`edgeagent.tui.components.progress`), then a status line and the key help. A ``@work(thread=True)``
worker polls the database about once a second through :class:`edgeagent.store.reader.StoreReader` (one
read transaction for the snapshot, then the selected camera's series and view) and posts a message; a
lock makes a slow poll skip the next tick instead of overlapping it (a skipped poll asked for by a key is
run again when the current one ends).

Every per-camera field is shown with its age and styled ``stale`` when the agent is not running or the
value is older than :data:`~edgeagent.tui.format.STALE_AFTER_PERIODS` of its period (the heartbeat for
the stream fields, the camera's ``interval_s`` for its registration): :func:`~edgeagent.tui.format.camera_view`.

The database is opened read-only, with one exception: ``a`` acknowledges the highlighted alarm through a
separate, short-lived writer connection that sets ``alarms.acknowledged`` only
(:func:`edgeagent.store.reader.acknowledge_alarm`). ``e`` writes the site cloud with the same function as
``edgeagent export``; that import is deferred until the key is pressed.

Styles live in ``dashboard.tcss``. Times come from an injectable ``clock`` so that tests and snapshots
are deterministic.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from textual import events, on, work
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Vertical
from textual.message import Message
from textual.reactive import reactive
from textual.widgets import DataTable, Footer, Label, Static, TabbedContent
from textual.worker import Worker, WorkerState

from edgeagent.errors import EdgeAgentError
from edgeagent.redact import redact
from edgeagent.store.progress import progress_changed_since, progress_counts, reason_counts
from edgeagent.store.reader import StoreReader, acknowledge_alarm, crane_geometry_from_config
from edgeagent.store.records import Alarm, SiteChangeRow, Snapshot
from edgeagent.store.sitemodel import load_change_regions
from edgeagent.tui.components import AlarmTable, CameraDetail, CameraTable, ChangesTable, StatusHeader
from edgeagent.tui.components.alarms import AlarmDetailScreen, alarm_detail_text
from edgeagent.tui.components.detail import DetailData
from edgeagent.tui.components.progress import ProgressData, ProgressPane, local_day_start
from edgeagent.tui.format import CameraView, camera_views
from edgeagent.tui.plots import WINDOWS, camera_plots, site_plot, thresholds_from_config
from edgeagent.tui.terminal import too_small

__all__ = ["DashboardApp", "run_dashboard", "SHORT_ROWS", "NARROW_COLUMNS"]

#: Fewer terminal rows than this hide the camera detail (header 2 + cameras up to 12 + detail 16 +
#: alarms 9 + status and key lines 2 would not fit).
SHORT_ROWS = 36
#: Fewer columns than this hide the detail's plots (its fields and view need 62).
NARROW_COLUMNS = 110


class SnapshotReady(Message):
    """A poll read the database: the snapshot, the selected camera's detail, the alarm history (or None), the
    site model's change regions (None when the Changes pane is off), the plan's progress (None: no rows and no
    [progress] ifc)."""

    def __init__(self, snapshot: Snapshot, detail: DetailData | None = None, history: tuple[Alarm, ...] | None = None,
                 changes: tuple[SiteChangeRow, ...] | None = None, progress: ProgressData | None = None):
        super().__init__()
        self.snapshot = snapshot
        self.detail = detail
        self.history = history
        self.changes = changes
        self.progress = progress


class AlarmDetailsRead(Message):
    """The figures of one alarm at raise and clear were read."""

    def __init__(self, text: str):
        super().__init__()
        self.text = text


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


ALARMS_TITLE = "Alarms, newest first (a: acknowledge · enter: details · h: history of cleared alarms)"
CHANGES_TITLE = "Site changes against the survey, newest first, as the site model last saved them (c: alarms)"
#: Change regions the Changes pane reads per poll (one indexed query).
CHANGES_LIMIT = 50
PROGRESS_TITLE = ("Progress against the BIM model (IFC) as the daemon last judged it: elements per storey and class "
                  "· changed today (this host's local day), newest first (b: alarms)")
#: Changed elements the Progress pane reads per poll (one indexed query).
PROGRESS_LIMIT = 100


class DashboardApp(App[None]):
    """The dashboard on the database ``cfg.database_path``.

    ``clock`` gives UNIX seconds (ages are computed from it); ``refresh_s=None`` polls only on start and
    on ``r`` (tests); ``export_dir`` defaults to ``<state_dir>/exports``; ``history_days`` is how far
    back the alarm history (``h``) goes.
    """

    CSS_PATH = "dashboard.tcss"
    TITLE = "edgeagent dashboard"
    ENABLE_COMMAND_PALETTE = False
    BINDINGS = [
        Binding("a", "acknowledge", "Acknowledge alarm"),
        Binding("e", "export", "Export site cloud"),
        Binding("r", "refresh", "Refresh"),
        Binding("w", "window", "Plot window"),
        Binding("p", "next_plots", "Next plots"),
        Binding("h", "history", "Alarm history"),
        Binding("c", "changes", "Changes / alarms", show=False),
        Binding("b", "progress", "Progress / alarms", show=False),
        Binding("tab", "focus_next", "Next pane", show=False),
        Binding("q", "quit", "Quit"),
    ]

    snapshot: reactive[Snapshot | None] = reactive(None, init=False, always_update=True)
    selected: reactive[str | None] = reactive(None, init=False)
    #: Index into :data:`edgeagent.tui.plots.WINDOWS` of the plots' window (24 h at start).
    window: reactive[int] = reactive(1, init=False)
    #: Whether the alarm pane shows the history of cleared alarms.
    alarm_history: reactive[bool] = reactive(False, init=False)

    def __init__(
        self,
        cfg: Any,
        *,
        clock: Callable[[], float] = time.time,
        refresh_s: float | None = 1.0,
        export_dir: str | Path | None = None,
        history_days: float = 7.0,
        read_only: bool = False,
    ):
        super().__init__()
        self.cfg = cfg
        #: A view that changes nothing (the browser view, ``dashboard --serve``): ``a`` and ``e`` say so.
        self.read_only = read_only
        self.db_path = Path(cfg.database_path)
        self.clock = clock
        self.refresh_s = refresh_s
        self.export_dir = Path(export_dir) if export_dir else Path(cfg.site.state_dir) / "exports"
        self.poll_error: str | None = None
        self.last_export: Any = None
        self.history_days = float(history_days)
        self._reader: StoreReader | None = None
        self._poll_lock = threading.Lock()
        self._poll_again = False
        self._crane = crane_geometry_from_config(cfg)
        self._intervals = {c.name: float(c.interval_s) for c in getattr(cfg, "cameras", ())}
        self._thresholds = thresholds_from_config(cfg)
        self._detail_cache: tuple[tuple, DetailData] | None = None
        self.views: tuple[CameraView, ...] = ()
        self.detail: DetailData | None = None
        self.history: tuple[Alarm, ...] = ()
        #: The Changes pane is there when the daemon keeps a site model (``[sitemodel] enabled``).
        self.show_changes = bool(getattr(getattr(cfg, "sitemodel", None), "enabled", False))
        self.changes: tuple[SiteChangeRow, ...] = ()
        #: The Progress pane is there with [progress] ifc, or once a poll finds the daemon's judged elements.
        self.show_progress = bool(getattr(getattr(cfg, "progress", None), "ifc", ""))
        self.progress: ProgressData | None = None
        #: Why the app refused to draw (a terminal too small, :mod:`edgeagent.tui.terminal`), else None.
        self.refused: str | None = None

    # ------------------------------------------------------------------------------------------ layout

    def compose(self) -> ComposeResult:
        yield StatusHeader(self.cfg.site.name, id="header")
        yield CameraTable(id="cameras")
        yield CameraDetail(id="detail")
        with Vertical(id="alarms-pane"):
            yield Label(ALARMS_TITLE, id="alarms-title")
            yield AlarmTable(id="alarms")
        if self.show_changes:
            with Vertical(id="changes-pane"):
                yield Label(CHANGES_TITLE, id="changes-title")
                yield ChangesTable(id="changes")
        if self.show_progress:
            yield self._progress_pane()
        yield Static("", id="status-line")
        yield Footer()

    def on_mount(self) -> None:
        problem = too_small(self.size.width, self.size.height)
        if problem:  # nothing is drawn or read: a clear line instead of a broken layout
            self.refused = f"edgeagent dashboard: {problem}"
            self.exit(return_code=2, message=self.refused)
            return
        if self.show_changes:
            self._show_key("c", "changes", "Changes / alarms")
        if self.show_progress:
            self._show_key("b", "progress", "Progress / alarms")
        self._fit(self.size.width, self.size.height)
        self.query_one(CameraTable).focus()
        self.poll()
        if self.refresh_s:
            self.set_interval(self.refresh_s, self.poll)

    def _show_key(self, key: str, action: str, description: str) -> None:
        """Show ``key`` in the key help: its hidden binding (there so that the key says why it cannot act) gives
        way to a shown one (``bind`` alone adds a second binding behind the hidden one, which the footer takes)."""
        self._bindings.key_to_bindings.pop(key, None)
        self.bind(key, action, description=description)
        self.refresh_bindings()

    def on_resize(self, event: events.Resize) -> None:
        self._fit(event.size.width, event.size.height)

    def _fit(self, width: int, height: int) -> None:
        """Small terminals (an ssh session at 80x24) keep the header, the camera table, the alarms and the
        status line; the camera detail (fields, view, plots) gives way first: below :data:`SHORT_ROWS`
        rows it is hidden, below :data:`NARROW_COLUMNS` columns its plots are."""
        self.screen.set_class(height < SHORT_ROWS, "-short")
        self.screen.set_class(width < NARROW_COLUMNS, "-narrow")

    def on_unmount(self) -> None:
        with self._poll_lock:
            if self._reader is not None:
                self._reader.close()
                self._reader = None

    # ------------------------------------------------------------------------------------------ polling

    @work(thread=True, group="poll", exit_on_error=False)
    def poll(self) -> None:
        """Read one snapshot (and the selected camera's detail) in a thread and post it; if the last poll
        still runs, skip this tick but have that one read again (a key's change is then not lost)."""
        if not self._poll_lock.acquire(blocking=False):
            self._poll_again = True
            return
        try:
            while True:
                self._poll_again = False
                if self._reader is None:
                    self._reader = StoreReader(self.db_path, clock=self.clock, crane_geometry=self._crane)
                snap = self._reader.snapshot(recent=0)  # the plots read their own series
                detail = self._read_detail(self._reader, snap, self.selected, self.window)
                history = (tuple(self._reader.cleared_alarms(snap.now - self.history_days * 86400.0))
                           if self.alarm_history else None)
                changes = tuple(load_change_regions(self._reader, CHANGES_LIMIT)) if self.show_changes else None
                self.post_message(SnapshotReady(snap, detail, history, changes, self._read_progress(self._reader, snap.now)))
                if not self._poll_again:
                    break
        except EdgeAgentError as exc:
            self._drop_reader()
            self.post_message(PollFailed(str(exc)))
        except BaseException:
            self._drop_reader()  # reopen on the next tick; on_worker_state_changed reports the error
            raise
        finally:
            self._poll_lock.release()

    def _read_detail(self, reader: StoreReader, snap: Snapshot, name: str | None, window: int) -> DetailData | None:
        """The plots over ``window`` and the view of camera ``name`` (the first one when None). The
        series are read again when the camera has a new registration, or after a minute."""
        names = [c.name for c in snap.cameras]
        if name not in names:
            name = names[0] if names else None
        if name is None:
            return None
        cam = snap.camera(name)
        label, span = WINDOWS[window % len(WINDOWS)]
        key = (name, window, None if cam is None else cam.reg_id, int(snap.now // 60))
        thumb = reader.thumbnail(name)
        if self._detail_cache is not None and self._detail_cache[0] == key:
            return dataclasses.replace(self._detail_cache[1], thumbnail=thumb)
        now = snap.now
        plots = camera_plots(reader.metric_series(name, now - span, now, crane=self._crane.get(name)), self._thresholds, label)
        site_span, site_label = (span, label) if span >= 86400 else (86400.0, "24 h")
        plots["site"] = site_plot(reader.registrations_per_hour(now - site_span, now), now - site_span, now, site_label)
        detail = DetailData(name, label, plots, thumb)
        self._detail_cache = (key, detail)
        return detail

    def _read_progress(self, reader: StoreReader, now: float) -> ProgressData | None:
        """The plan's counts per storey and class and the elements changed since this host's local midnight
        (three queries: the third, those with temporary work in their place); None while there are no judged
        elements and no [progress] ifc (no pane)."""
        counts = tuple(progress_counts(reader))
        if not counts and not self.show_progress:
            return None
        since = local_day_start(now)
        return ProgressData(counts, tuple(progress_changed_since(reader, since, PROGRESS_LIMIT)), since,
                            tuple(reason_counts(reader)))

    @staticmethod
    def _progress_pane(data: ProgressData | None = None) -> Vertical:
        return Vertical(Label(PROGRESS_TITLE, id="progress-title"), ProgressPane(data, id="progress"), id="progress-pane")

    def _drop_reader(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def on_snapshot_ready(self, message: SnapshotReady) -> None:
        self.poll_error = None
        self.detail = message.detail
        if message.history is not None:
            self.history = message.history
        if message.changes is not None:
            self.changes = message.changes
        if message.progress is not None:
            self.progress = message.progress
            if not self.show_progress:  # the daemon judged the plan: the pane (and its key) from now on
                self.show_progress = True
                self.mount(self._progress_pane(message.progress), before=self.query_one("#status-line"))
                self._show_key("b", "progress", "Progress / alarms")
        self.snapshot = message.snapshot

    def on_poll_failed(self, message: PollFailed) -> None:
        self.poll_error = message.error
        self.query_one(StatusHeader).show_message(message.error, error=True)

    def watch_snapshot(self, snap: Snapshot | None) -> None:
        if snap is None:
            return
        self.views = camera_views(snap, self._intervals)
        self.query_one(StatusHeader).show(snap, self.views)
        names = [c.name for c in snap.cameras]
        if self.selected not in names:
            self.selected = names[0] if names else None
        self.query_one(CameraTable).show(self.views, self.selected)
        self._show_alarms()
        if self.show_changes:
            self.query_one(ChangesTable).show(self.changes, snap.now)
        if self.show_progress and self.progress is not None:
            for pane in self.query(ProgressPane):  # none yet while a pane mounted by this poll mounts
                pane.show(self.progress)
        self._show_detail()

    def watch_selected(self, name: str | None) -> None:
        self._show_detail()
        if self.detail is None or self.detail.camera != name:
            self.poll()

    def watch_window(self, _window: int) -> None:
        self.poll()

    def watch_alarm_history(self, history: bool) -> None:
        days = f"{self.history_days:g} day{'s' if self.history_days != 1 else ''}"
        self.query_one("#alarms-title", Label).update(
            f"Cleared alarms of the last {days}, most recently cleared first (enter: details · h: back)" if history
            else ALARMS_TITLE)
        self._show_alarms()
        self.poll()

    def _show_alarms(self) -> None:
        snap = self.snapshot
        if snap is not None:
            self.query_one(AlarmTable).show(self.history if self.alarm_history else snap.alarms, snap.now)

    def _show_detail(self) -> None:
        snap = self.snapshot
        if snap is None:
            return
        view = next((v for v in self.views if v.name == self.selected), None)
        self.query_one(CameraDetail).show(view, self.detail, snap.now)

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

    def action_window(self) -> None:
        """Plots over the next window: 1 h, 24 h, 7 d."""
        self.window = (self.window + 1) % len(WINDOWS)
        self._say(f"plots over the last {WINDOWS[self.window][0]}")

    def action_next_plots(self) -> None:
        tabs = self.query_one("#plots", TabbedContent)
        order = ["drift", "quality", "site"]
        tabs.active = order[(order.index(tabs.active) + 1) % len(order)] if tabs.active in order else order[0]

    def action_history(self) -> None:
        self.alarm_history = not self.alarm_history

    def action_changes(self) -> None:
        """The bottom pane shows the site model's change regions instead of the alarms, or back."""
        if not self.show_changes:
            self._say("no change regions to show: the site model is off ([sitemodel] enabled = false, docs/sitemodel.md)")
            return
        self._bottom("alarms" if self.query_one("#changes-pane").display else "changes")
        if self.query_one("#changes-pane").display:
            self.query_one(ChangesTable).focus()

    def action_progress(self) -> None:
        """The bottom pane shows the plan's progress instead of the alarms, or back."""
        if not self.show_progress:
            self._say("no progress to show: the daemon has judged no plan (set [progress] ifc with [sitemodel] enabled, "
                      "docs/progress.md)")
            return
        self._bottom("alarms" if self.query_one("#progress-pane").display else "progress")
        if self.query_one("#progress-pane").display:
            self.query_one("#progress-changes", DataTable).focus()

    def _bottom(self, which: str) -> None:
        """Show the bottom pane ``which`` (alarms, changes or progress) and hide the others."""
        for name in ("alarms", "changes", "progress"):
            for pane in self.query(f"#{name}-pane"):
                pane.display = name == which

    @on(DataTable.RowSelected, "#alarms")
    def _alarm_selected(self, event: DataTable.RowSelected) -> None:
        alarm = self.query_one(AlarmTable).highlighted_alarm()
        if alarm is not None:
            self._alarm_details(alarm)

    @work(thread=True, group="alarm-details", exit_on_error=False)
    def _alarm_details(self, alarm: Alarm) -> None:
        # Its own short-lived reader: the poll's is not shared across threads.
        try:
            with StoreReader(self.db_path, clock=self.clock, crane_geometry=self._crane) as reader:
                metrics = reader.alarm_metrics(alarm)
        except EdgeAgentError as exc:
            self.post_message(ActionDone("details", f"alarm details failed: {exc}", error=True))
            return
        self.post_message(AlarmDetailsRead(alarm_detail_text(alarm, metrics, float(self.clock()))))

    def on_alarm_details_read(self, message: AlarmDetailsRead) -> None:
        self.push_screen(AlarmDetailScreen(message.text))

    def action_export(self) -> None:
        if self.read_only:
            self._say("read-only view: export the site cloud with `edgeagent export` on the site PC")
            return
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
        if self.read_only:
            self._say("read-only view: acknowledge alarms in the dashboard on the site PC")
            return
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

"""The dashboard's information as plain text and JSON, for ``edgeagent status`` (no Textual import).

Exit status convention (what scripts and monitoring want, :func:`exit_code`): 0 when the agent is running
(heartbeat fresh), 3 when it is running but its database writes fail ("running, store failing since
..."), 1 when it is not running or the database cannot be read, 2 for a bad config.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from edgeagent.redact import redact
from edgeagent.store.reader import read_snapshot
from edgeagent.store.records import Snapshot
from edgeagent.tui.format import (
    CAMERA_COLUMNS,
    age,
    camera_cells,
    camera_views,
    clock_utc,
    duration,
    state_counts,
)

__all__ = ["EXIT_RUNNING", "EXIT_NOT_RUNNING", "EXIT_STORE_FAILING", "exit_code", "read_status", "status_dict", "status_text"]

EXIT_RUNNING = 0
EXIT_NOT_RUNNING = 1
#: Running, with a critical problem: nothing it registers is being saved (not "not running": do not restart it).
EXIT_STORE_FAILING = 3


def exit_code(snap: Snapshot) -> int:
    """0 running, 3 running but the store is failing, 1 not running."""
    if not snap.agent.running:
        return EXIT_NOT_RUNNING
    return EXIT_STORE_FAILING if snap.agent.store_failing_since is not None else EXIT_RUNNING


def read_status(cfg: Any, *, clock: Callable[[], float] = time.time) -> Snapshot:
    """One snapshot of ``cfg``'s database (read-only); :class:`StoreError` names the path if it is missing."""
    return read_snapshot(cfg, clock=clock)


def status_dict(snap: Snapshot, intervals: dict[str, float] | None = None) -> dict[str, Any]:
    """JSON-ready snapshot, the same object ``/api/stats`` serves: :meth:`Snapshot.as_dict` with each
    camera's ``state``/``health`` judged as the text output and the dashboard judge them (``stale`` when
    the agent is down or the value is older than its period; ``fresh``, the parts' freshness and the
    stored values beside them: :func:`edgeagent.store.freshness.snapshot_dict`)."""
    from edgeagent.store.freshness import snapshot_dict

    return snapshot_dict(snap, intervals)


def _table(headings: list[str], rows: list[tuple[str, ...]]) -> list[str]:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headings)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return [fmt.format(*headings).rstrip()] + [fmt.format(*r).rstrip() for r in rows]


def status_text(snap: Snapshot, site_name: str = "", intervals: dict[str, float] | None = None) -> str:
    """The header, the camera table and the active alarms as lines of text. As in the dashboard, a
    camera's stream column says ``stale`` (and its health column ``stale``) when the agent is not running
    or the value is older than its period (``intervals``: camera -> ``interval_s``, default 10 s)."""
    a = snap.agent
    lines = [f"site {a.site_name or site_name or '?'} · database {snap.path} · read {clock_utc(snap.now)}"]
    if a.running and a.store_failing_since is not None:
        lines.append(f"agent running, STORE FAILING since {clock_utc(a.store_failing_since)} "
                     f"({age(snap.now - a.store_failing_since)} ago): {a.store_error or 'unknown error'}")
        lines.append(f"  pid {a.pid}, edgeagent {a.version}, up {duration(a.uptime_s)}, heartbeat {age(a.beat_age_s)} ago"
                     " (kept outside the database); registrations made meanwhile are not saved")
    elif a.running:
        lines.append(f"agent running: pid {a.pid}, edgeagent {a.version}, up {duration(a.uptime_s)}, "
                     f"heartbeat {age(a.beat_age_s)} ago" + (f" · {a.status}" if a.status else ""))
    else:
        lines.append(f"agent NOT RUNNING: {a.summary.removeprefix('not running: ')}")
    views = camera_views(snap, intervals)
    counts = ", ".join(f"{n} {st}" for st, n in state_counts(views).items())
    lines.append(f"{len(snap.cameras)} cameras{': ' + counts if counts else ''} · {snap.registrations_total} registrations · "
                 f"{snap.clouds_total} clouds · {len(snap.active_alarms)} active alarms")
    if snap.progress is not None:
        reasons = ", ".join(f"{n} {r}" for r, n in (snap.progress_reasons or {}).items() if n)

        def part(s: str, n: int) -> str:  # the not-built count says how many have temporary work in their place
            return f"{n} {s}" + (f" ({reasons})" if s == "not built" and reasons else "")

        lines.append(f"plan: {sum(snap.progress.values())} elements as last judged: "
                     + ", ".join(part(s, n) for s, n in snap.progress.items()))
    lines.append("")
    if snap.cameras:
        heads = [label for _, label in CAMERA_COLUMNS] + ["Health"]
        lines += _table(heads, [(*camera_cells(v.row, v), v.health) for v in views])
    else:
        lines.append("no cameras in the database yet")
    active = snap.active_alarms
    lines.append("")
    lines.append(f"active alarms: {len(active)}" if active else "active alarms: none")
    for al in active:
        ack = " (acknowledged)" if al.acknowledged is not None else ""
        lines.append(f"  [{al.severity}] {al.camera or '(agent)'} {al.kind}, {age(snap.now - al.raised)} ago: "
                     f"{al.message}{ack}")
    return redact("\n".join(lines))

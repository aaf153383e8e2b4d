"""The plan's elements as the daemon last judged them (table ``progress_elements``): written whole in one
transaction with their ``progress_changed`` events, read back by the dashboard, ``status`` and ``/metrics``.

**The rule against flapping** (:func:`step_status`, pure): the first judgement of an element records its
status, without an event. After that, a judgement that agrees with the stored status forgets any pending
one; a differing status becomes *pending*, and replaces the stored status only once ``confirm`` judgements
in a row said it (a judgement that says a third status starts the count again at 1). A replaced status is a
*confirmed change*: ``changed_at``, ``previous_status`` and, when notifying, one ``progress_changed`` event.
With ``confirm = 1`` every differing judgement is a change.

**The reason** (``reason``: ``hollow``, ``enclosed``, ``low top``, why an element with its surface occupied is
judged not built: temporary work in its place, :mod:`edgeagent.progress.status`) goes with the stored status: a
judgement that agrees with the stored status (or confirms a change) writes its reason, None included; one
whose status is still pending leaves the stored reason, so a row never shows ``built`` with the reason of a
pending ``not built``.

The store only moves the rows; :mod:`edgeagent.progress` judges the elements (the store never imports it).
"""

from __future__ import annotations

import json
import sqlite3
import time as _time
from collections.abc import Mapping, Sequence
from typing import Any

from edgeagent.redact import redact
from edgeagent.store.records import ProgressElementRow

__all__ = ["PROGRESS_CHANGED", "PROGRESS_IFC_FAILED", "PROGRESS_STATUSES", "PROGRESS_REASONS", "step_status",
           "save_progress", "load_progress", "progress_counts", "reason_counts", "reason_totals",
           "progress_changed_since", "status_totals"]

#: The alarm kind (and outbox event kind) of a confirmed status change of an element.
PROGRESS_CHANGED = "progress_changed"
#: The agent-wide warning alarm raised when the daemon could not read or place ``[progress] ifc`` at start.
PROGRESS_IFC_FAILED = "progress_ifc_failed"
#: The statuses, in the order the tables and counts list them (as :data:`edgeagent.progress.status.STATUSES`).
PROGRESS_STATUSES = ("built", "partly built", "not built", "unseen")
#: The reasons a not-built element's surface is occupied by something else (as :data:`edgeagent.progress.status.REASONS`).
PROGRESS_REASONS = ("hollow", "enclosed", "low top")


def step_status(stored: tuple[str, str | None, int] | None, judged: str,
                confirm: int) -> tuple[str, str | None, int, bool]:
    """One judgement through the rule (module docstring): ``stored`` = ``(status, pending_status,
    pending_count)`` or None for an element never judged; returns ``(status, pending_status, pending_count,
    changed)``."""
    if stored is None:
        return judged, None, 0, False
    status, pending, count = stored
    if judged == status:
        return status, None, 0, False
    count = count + 1 if judged == pending else 1
    if count >= max(1, int(confirm)):
        return judged, None, 0, True
    return status, judged, count, False


def _label(el: Mapping[str, Any]) -> str:
    where = ", ".join(v for v in (el["ifc_class"], el["storey"]) if v)
    return f"{el['name'] or el['global_id']} ({where})"


def _reason(el: Mapping[str, Any]) -> str | None:
    r = el.get("reason")
    return None if r is None else str(r)


def save_progress(store: Any, elements: Sequence[Mapping[str, Any]], *, now: float | None = None, confirm: int = 2,
                  notify: bool = True) -> list[dict[str, Any]]:
    """Store one judgement of every element of the plan (dicts as
    :meth:`edgeagent.progress.status.ElementStatus.to_json` gives them) through the rule (module docstring),
    in one transaction with the ``progress_changed`` events of the confirmed changes (``notify``); rows of
    elements no longer in the plan are deleted. Returns the confirmed changes (``global_id``, ``name``,
    ``ifc_class``, ``storey``, ``from``, ``to``, ``observed_fraction``, ``reason``), in the order given. An
    element's ``reason`` (None when absent) is stored with the status it goes with (module docstring).

    A failed write (StoreError: a full disk, a locked database) rolls back whole: the stored statuses,
    pending counts and events are those of the judgement before. The event is an ``info`` alarm raised and
    cleared at once (the alarm history keeps it) with its ``raised`` outbox event."""
    t = _time.time() if now is None else float(now)
    changes: list[dict[str, Any]] = []
    with store._write("saving the plan's progress") as c:
        rows = c.execute("SELECT global_id, status, pending_status, pending_count, reason FROM progress_elements").fetchall()
        stored = {r[0]: (r[1], r[2], int(r[3])) for r in rows}
        reasons = {r[0]: r[4] for r in rows}
        seen: set[str] = set()
        for el in elements:
            gid = str(el["global_id"])
            if gid in seen:  # a GlobalId twice in one file: the first wins
                continue
            seen.add(gid)
            before = stored.get(gid)
            status, pending, count, changed = step_status(before, str(el["status"]), confirm)
            evidence = (el["observed_fraction"], float(el["seen_fraction"]), json.dumps(list(el["cameras"])),
                        el["first_seen"], el["last_seen"])
            names = (str(el["ifc_class"]), str(el["name"]), str(el["storey"]))
            # The reason goes with the stored status: a judgement still pending leaves it (module docstring).
            reason = _reason(el) if status == str(el["status"]) else reasons.get(gid)
            if before is None:
                c.execute("INSERT INTO progress_elements (global_id, ifc_class, name, storey, status, observed_fraction, "
                          "seen_fraction, cameras, first_seen, last_seen, first_judged, judged_at, reason) "
                          "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", (gid, *names, status, *evidence, t, t, reason))
                continue
            c.execute("UPDATE progress_elements SET ifc_class = ?, name = ?, storey = ?, status = ?, observed_fraction = ?, "
                      "seen_fraction = ?, cameras = ?, first_seen = ?, last_seen = ?, judged_at = ?, pending_status = ?, "
                      "pending_count = ?, reason = ? WHERE global_id = ?",
                      (*names, status, *evidence, t, pending, count, reason, gid))
            if not changed:
                continue
            c.execute("UPDATE progress_elements SET changed_at = ?, previous_status = ? WHERE global_id = ?",
                      (t, before[0], gid))
            change = {"global_id": gid, "name": names[1], "ifc_class": names[0], "storey": names[2], "from": before[0],
                      "to": status, "observed_fraction": el["observed_fraction"], "reason": reason}
            changes.append(change)
            if notify:
                _queue_progress_changed(store, c, change, t)
        gone = [(g,) for g in stored if g not in seen]
        if gone:
            c.executemany("DELETE FROM progress_elements WHERE global_id = ?", gone)
    return changes


def _queue_progress_changed(store: Any, c: sqlite3.Connection, ch: Mapping[str, Any], t: float) -> None:
    msg = redact(f"{_label(ch)}: {ch['from']} -> {ch['to']}" + (f" ({ch['reason']})" if ch.get("reason") else ""))
    cur = c.execute("INSERT INTO alarms (camera, kind, severity, raised, cleared, message) VALUES (NULL, ?, 'info', ?, ?, ?)",
                    (PROGRESS_CHANGED, t, t, msg))
    store._outbox_add(c, int(cur.lastrowid), "raised", t, extra={
        "global_id": ch["global_id"], "name": ch["name"], "ifc_class": ch["ifc_class"], "storey": ch["storey"],
        "from": ch["from"], "to": ch["to"], "observed_fraction": ch["observed_fraction"], "reason": ch.get("reason")})


def _row(r: Any) -> ProgressElementRow:
    return ProgressElementRow(
        global_id=r["global_id"], ifc_class=r["ifc_class"], name=r["name"], storey=r["storey"], status=r["status"],
        observed_fraction=r["observed_fraction"], seen_fraction=float(r["seen_fraction"]),
        cameras=tuple(json.loads(r["cameras"])), first_seen=r["first_seen"], last_seen=r["last_seen"],
        first_judged=float(r["first_judged"]), judged_at=float(r["judged_at"]), changed_at=r["changed_at"],
        previous_status=r["previous_status"], pending_status=r["pending_status"], pending_count=int(r["pending_count"]),
        reason=r["reason"])


def _has_table(reader: Any) -> bool:
    return "progress_elements" in reader.tables()


def load_progress(reader: Any) -> list[ProgressElementRow]:
    """Every stored element, by storey, class and name; [] for a database older than the table. ``reader`` is
    any store (writer or reader)."""
    if not _has_table(reader):
        return []
    return [_row(r) for r in reader._read("SELECT * FROM progress_elements ORDER BY storey, ifc_class, name, global_id")]


def progress_counts(reader: Any) -> list[tuple[str, str, dict[str, int]]]:
    """``(storey, ifc_class, {status: n})`` per storey and class (every status named, 0 when none), by storey
    then class; one grouped query; [] without the table or rows."""
    return _counts_by_storey_class(reader, "status", PROGRESS_STATUSES)


def reason_counts(reader: Any) -> list[tuple[str, str, dict[str, int]]]:
    """``(storey, ifc_class, {reason: n})`` per storey and class of the elements stored with a reason (temporary
    work in their place; every reason named, 0 when none), by storey then class; one grouped query; [] without
    the table or such rows."""
    return _counts_by_storey_class(reader, "reason", PROGRESS_REASONS)


def _counts_by_storey_class(reader: Any, column: str, names: Sequence[str]) -> list[tuple[str, str, dict[str, int]]]:
    """``(storey, ifc_class, {value: n})`` of the stored elements with a ``column`` (``status`` or ``reason``,
    one of ours, never user input), every value of ``names`` present (0 when none; a value outside them counted
    too), by storey then class; one grouped query; [] without the table or such rows."""
    if not _has_table(reader):
        return []
    out: dict[tuple[str, str], dict[str, int]] = {}
    for r in reader._read(f"SELECT storey, ifc_class, {column} AS value, count(*) AS n FROM progress_elements "
                          f"WHERE {column} IS NOT NULL GROUP BY storey, ifc_class, {column} ORDER BY storey, ifc_class"):
        counts = out.setdefault((r["storey"], r["ifc_class"]), dict.fromkeys(names, 0))
        counts[r["value"]] = counts.get(r["value"], 0) + int(r["n"])
    return [(s, k, n) for (s, k), n in out.items()]


def reason_totals(reader: Any) -> dict[str, int]:
    """Elements stored with each reason over the whole plan (every reason named; all 0 without such rows)."""
    totals = dict.fromkeys(PROGRESS_REASONS, 0)
    for _, _, counts in reason_counts(reader):
        for s, n in counts.items():
            totals[s] = totals.get(s, 0) + n
    return totals


def status_totals(reader: Any) -> dict[str, int]:
    """Elements per status over the whole plan (every status named; all 0 without rows)."""
    totals = dict.fromkeys(PROGRESS_STATUSES, 0)
    for _, _, counts in progress_counts(reader):
        for s, n in counts.items():
            totals[s] += n
    return totals


def progress_changed_since(reader: Any, since: float, limit: int = 50) -> list[ProgressElementRow]:
    """The elements whose status changed at or after ``since`` (UNIX s), newest change first, at most
    ``limit`` (one indexed query); [] without the table."""
    if not _has_table(reader):
        return []
    rows = reader._read("SELECT * FROM progress_elements WHERE changed_at >= ? ORDER BY changed_at DESC, global_id "
                        "LIMIT ?", (float(since), int(limit)))
    return [_row(r) for r in rows]

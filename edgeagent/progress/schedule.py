"""Plan dates: when each element of the as-planned IFC is due, and whether it is behind plan.

Two sources, per element (by GlobalId):

1. **The IFC's 4D schedule** (:func:`ifc_planned_dates`): the IfcTasks linked to the element, either way
   ``ifcopenshell.api.sequence`` links them: as the task's *output* (``assign_product``: an
   IfcRelAssignsToProduct whose RelatingProduct is the element, "this task builds it") or its *input*
   (``assign_process``: an IfcRelAssignsToProcess whose RelatingProcess is the task, the element among its
   RelatedObjects; some schedulers export construction tasks this way). Outputs are read first: an element
   with an output task that has a date takes its date from its output tasks only, else from its input tasks.
   A task's date is its IfcTaskTime's ScheduleFinish, else its ScheduleStart, else (for a summary task
   without times) the latest of its nested tasks' (``ifcopenshell.util.sequence.derive_date``); of several
   tasks, the latest date (an element is done when its last task is). The date is the calendar date as
   written (``2026-03-30T17:00:00`` -> 2026-03-30; no time zone is applied). A task without a date gives
   none (a parent's date is not inherited). IFC2X3 files (IfcScheduleTimeControl) are not read: no dates.
   A ScheduleFinish / ScheduleStart that is not an ISO date is refused, naming the file, the task and the
   value.
2. **A CSV** ``GlobalId,planned_date`` (:func:`read_schedule_csv`; ``[progress] schedule`` or ``--schedule``):
   a header row naming a ``GlobalId`` (or ``global_id``) column and a ``planned_date`` column (other columns
   ignored, so the CSV ``edgeagent progress --csv`` writes reads back), one row per element, dates
   ``YYYY-MM-DD`` (an ISO date-time is taken at its date), an empty date cell: no date. A row wins over the
   IFC for its element. Refused (naming the file, the line and the value): a missing file or column, an
   empty GlobalId, a date that does not parse, one GlobalId given two different dates. A GlobalId that is no
   element of the plan is a **warning** (logged, listed in the JSON), not an error: schedules often cover
   more than one model.

**Behind plan** (:func:`behind_plan`, pure; never a guess): ``null`` when the element is ``unseen`` or has no
planned date; ``false`` when it is ``built`` or its planned date is after the as-of date; ``true`` when its
planned date is on or before the as-of date and it is ``not built`` or ``partly built``.
"""

from __future__ import annotations

import csv
import datetime as _dt
import logging
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from edgeagent.errors import BadInputError, ProgressError

__all__ = ["PlanDates", "ifc_planned_dates", "read_schedule_csv", "plan_dates", "behind_plan", "parse_as_of",
           "parse_date"]

log = logging.getLogger(__name__)

#: Column names read as the GlobalId (case-insensitive).
ID_COLUMNS = ("globalid", "global_id")
DATE_COLUMN = "planned_date"


def parse_date(text: str) -> _dt.date:
    """``YYYY-MM-DD`` (or an ISO 8601 date-time, taken at its date) as a date; ValueError otherwise."""
    s = text.strip()
    try:
        return _dt.date.fromisoformat(s)
    except ValueError:
        pass
    if "T" not in s and " " not in s:
        raise ValueError(f"not an ISO date (YYYY-MM-DD): {text!r}")
    return _dt.datetime.fromisoformat(s).date()


def parse_as_of(text: str | None) -> _dt.date:
    """The ``--as-of`` date (``YYYY-MM-DD``); today (UTC) for None; BadInputError naming the value otherwise."""
    if text is None:
        return _dt.datetime.now(_dt.UTC).date()
    try:
        return _dt.date.fromisoformat(text.strip())
    except ValueError:
        raise BadInputError(f"--as-of: expected a date YYYY-MM-DD, got {text!r}") from None


def behind_plan(status: str, planned: _dt.date | None, as_of: _dt.date) -> bool | None:
    """Whether an element of ``status`` planned for ``planned`` is behind plan on ``as_of`` (module
    docstring): None when unseen or undated, False when built or not yet due, True when due and not (fully)
    built."""
    if planned is None or status == "unseen":
        return None
    return status != "built" and planned <= as_of


def _task_date(task, path: Path) -> _dt.date | None:
    import ifcopenshell.util.sequence as us

    for attr in ("ScheduleFinish", "ScheduleStart"):
        try:
            d = us.derive_date(task, attr, is_latest=True)
        except ValueError as exc:
            tt = task.TaskTime
            raise ProgressError(f"{path}: IfcTask #{task.id()} {task.Name!r}: {attr} "
                                f"{getattr(tt, attr, None)!r} is not an ISO date ({exc})") from None
        if d:
            return d.date() if isinstance(d, _dt.datetime) else d
    return None


def ifc_planned_dates(f, global_ids: Iterable[str], path: str | Path = "") -> dict[str, _dt.date]:
    """The planned date of each of ``global_ids`` that the open IFC file ``f`` (an ``ifcopenshell.file``)
    schedules through its IfcTasks (module docstring, source 1); ``path`` names the file in errors."""
    import ifcopenshell.util.sequence as us

    path = Path(path)
    if f.schema == "IFC2X3" or not f.by_type("IfcTask"):
        return {}
    memo: dict[int, _dt.date | None] = {}

    def date_of(task) -> _dt.date | None:
        if task.id() not in memo:
            memo[task.id()] = _task_date(task, path)
        return memo[task.id()]

    out = {}
    for gid in global_ids:
        try:
            product = f.by_guid(gid)
        except RuntimeError:
            continue
        inputs, outputs = us.get_tasks_for_product(product)
        for tasks in (outputs, inputs):
            dates = [d for d in (date_of(t) for t in tasks) if d is not None]
            if dates:
                out[gid] = max(dates)
                break
    return out


def read_schedule_csv(path: str | Path, known: Iterable[str]) -> tuple[dict[str, _dt.date], list[str]]:
    """The planned dates of a ``GlobalId,planned_date`` CSV (module docstring, source 2) and its warnings
    (GlobalIds not in ``known``: those rows are left out); ProgressError naming the file, line and value for
    a row that cannot be read."""
    path = Path(path)
    known = set(known)
    if not path.is_file():
        raise ProgressError(f"{path}: schedule CSV not found")
    dates: dict[str, _dt.date] = {}
    lines: dict[str, int] = {}
    warnings: list[str] = []
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rows = csv.reader(fh)
            header = next(rows, None)
            if header is None:
                raise ProgressError(f"{path}: empty schedule CSV (expected a header GlobalId,planned_date)")
            names = [h.strip().lower() for h in header]
            id_col = next((names.index(c) for c in ID_COLUMNS if c in names), None)
            date_col = names.index(DATE_COLUMN) if DATE_COLUMN in names else None
            if id_col is None or date_col is None:
                raise ProgressError(f"{path}:1: expected a header with the columns GlobalId and planned_date, "
                                    f"got {header!r}")
            for row in rows:
                line = rows.line_num
                if not any(c.strip() for c in row):
                    continue
                if len(row) <= max(id_col, date_col):
                    raise ProgressError(f"{path}:{line}: expected {len(header)} columns, got {len(row)}: {row!r}")
                gid, text = row[id_col].strip(), row[date_col].strip()
                if not gid:
                    raise ProgressError(f"{path}:{line}: empty GlobalId")
                if not text:
                    continue
                try:
                    d = parse_date(text)
                except ValueError:
                    raise ProgressError(f"{path}:{line}: planned_date {text!r} of {gid} is not a date "
                                        "(YYYY-MM-DD)") from None
                if gid in dates and dates[gid] != d:
                    raise ProgressError(f"{path}:{line}: GlobalId {gid} planned for {d.isoformat()} here and for "
                                        f"{dates[gid].isoformat()} on line {lines[gid]}")
                if gid not in known:
                    warnings.append(f"{path}:{line}: GlobalId {gid} is not an element of the plan; row left out")
                    continue
                dates[gid], lines[gid] = d, line
    except (OSError, UnicodeError, csv.Error) as exc:
        raise ProgressError(f"{path}: cannot read the schedule CSV ({type(exc).__name__}: {exc})") from None
    for w in warnings:
        log.warning("%s", w)
    return dates, warnings


@dataclass(frozen=True)
class PlanDates:
    """Each element's planned date and where it came from, and the as-of date it is held against."""

    as_of: _dt.date
    #: GlobalId -> planned date (elements without one are absent).
    dates: Mapping[str, _dt.date] = field(default_factory=dict)
    #: GlobalId -> ``"ifc"`` or ``"csv"``.
    source: Mapping[str, str] = field(default_factory=dict)
    #: The schedule CSV read, or None.
    csv_path: str | None = None
    #: The CSV's warnings (rows left out).
    warnings: tuple[str, ...] = ()

    def to_json(self) -> dict:
        return {"as_of": self.as_of.isoformat(), "csv": self.csv_path,
                "dated": len(self.dates), "from_ifc": sum(1 for s in self.source.values() if s == "ifc"),
                "from_csv": sum(1 for s in self.source.values() if s == "csv"), "warnings": list(self.warnings)}


def plan_dates(ifc_dates: Mapping[str, _dt.date], csv_path: str | Path | None, known: Iterable[str],
               as_of: _dt.date) -> PlanDates:
    """The IFC's dates with the CSV's (when given) over them, per element (module docstring)."""
    known = list(known)
    dates = {g: d for g, d in ifc_dates.items()}
    source = {g: "ifc" for g in dates}
    warnings: list[str] = []
    if csv_path:
        from_csv, warnings = read_schedule_csv(csv_path, known)
        dates.update(from_csv)
        source.update({g: "csv" for g in from_csv})
    return PlanDates(as_of, dates, source, str(csv_path) if csv_path else None, tuple(warnings))

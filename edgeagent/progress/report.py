"""``edgeagent progress`` as a library call: the as-planned IFC of a configured site against its site model.

:func:`site_progress` reads the IFC (``--ifc`` or ``[progress] ifc``, placed by ``[progress] ifc_to_site`` or
its IfcMapConversion: :mod:`edgeagent.progress.ifc`), opens the site's database read-only, takes the stored
site model (or rebuilds one from the stored clouds when none matches the grid, as ``edgeagent changes`` does)
and decides each element's status (:mod:`edgeagent.progress.status`), then its planned date (the IFC's 4D
schedule, a schedule CSV over it: ``--schedule`` or ``[progress] schedule``) and whether it is behind plan on
the as-of date (:mod:`edgeagent.progress.schedule`). :func:`write_csv` writes one row per element keyed by
GlobalId; :func:`table_lines` the text table.
"""

from __future__ import annotations

import csv
import datetime as _dt
import logging
import time as _time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from edgeagent.errors import BadInputError, ProgressError, SiteModelError
from edgeagent.progress.ifc import IfcPlan, parse_ifc_to_site, read_ifc
from edgeagent.progress.schedule import PlanDates, behind_plan, parse_as_of, plan_dates
from edgeagent.progress.status import ElementStatus, ProgressParams, element_statuses, status_counts

__all__ = ["SiteProgress", "site_progress", "write_csv", "table_lines", "CSV_FIELDS"]

log = logging.getLogger("edgeagent.progress")

#: The CSV's columns, in order (GlobalId first: the key).
CSV_FIELDS = ("global_id", "ifc_class", "name", "storey", "status", "observed_fraction", "seen_fraction",
              "voxels", "occupied", "known_free", "hidden", "cameras", "first_seen", "last_seen", "planned_date", "behind_plan",
              "reason", "top_drop_m")


@dataclass(frozen=True)
class SiteProgress:
    """The plan read, the model used (``how``: stored or rebuilt), each element's status (with its planned
    date and behind-plan flag), in file order, and the plan dates read."""

    plan: IfcPlan
    how: str
    model: Any
    elements: tuple[ElementStatus, ...]
    seconds: float
    dates: PlanDates | None = None

    @property
    def counts(self) -> dict[str, int]:
        """Elements per status, and ``behind_plan``: how many are behind plan."""
        return {**status_counts(self.elements), "behind_plan": sum(1 for e in self.elements if e.behind_plan)}

    def to_json(self) -> dict[str, Any]:
        m = self.model
        return {"elements": [e.to_json() for e in self.elements], "counts": self.counts,
                "ifc": {"path": self.plan.path, "schema": self.plan.schema, "placement": self.plan.placement,
                        "to_site": self.plan.to_site.tolist(), "skipped": list(self.plan.skipped)},
                "model": {"source": self.how, "clouds": m.n_clouds, "voxels": len(m), "voxel_m": m.grid.voxel_m,
                          "cameras": list(m.cameras), "updated": m.updated},
                "schedule": None if self.dates is None else self.dates.to_json(),
                "seconds": round(self.seconds, 3)}


def _load_model(cfg: Any) -> tuple[Any, str]:
    from edgeagent.sitemodel.grid import Grid
    from edgeagent.sitemodel.live import params_from_config
    from edgeagent.sitemodel.persist import build_from_store, load_model
    from edgeagent.store.reader import StoreReader

    aoi = tuple(cfg.site.aoi)
    if len(aoi) != 4:
        raise SiteModelError("site.aoi: the site model needs an area of interest [xmin, ymin, xmax, ymax] in the config")
    p = params_from_config(cfg.sitemodel)
    grid = Grid.from_aoi(aoi, p.z_min, p.z_max, p.voxel_m)
    with StoreReader(cfg.database_path) as reader:
        try:
            model, how = load_model(reader, expect=grid), "stored"
        except SiteModelError as exc:
            log.warning("%s; rebuilding from the stored clouds", exc)
            model = None
        if model is None:
            model, how = build_from_store(reader, aoi, p), "rebuilt"
    return model, how


def site_progress(cfg: Any, ifc: str | Path | None = None, params: ProgressParams | None = None, *,
                  schedule: str | Path | None = None, as_of: _dt.date | None = None) -> SiteProgress:
    """Each element of the as-planned IFC against the site model of ``cfg`` (a :class:`~edgeagent.config.Config`);
    ``ifc`` overrides ``[progress] ifc``, ``schedule`` (a ``GlobalId,planned_date`` CSV) ``[progress]
    schedule``; behind plan is judged on ``as_of`` (default: today, UTC). BadInputError without an IFC,
    ProgressError for one that cannot be read or placed, or a schedule CSV that cannot be read (before the
    database is opened)."""
    t0 = _time.perf_counter()
    path = ifc if ifc else cfg.progress.ifc
    if not path:
        raise BadInputError("no IFC file: give --ifc FILE or set [progress] ifc in the config")
    to_site = parse_ifc_to_site(cfg.progress.ifc_to_site)
    plan = read_ifc(path, to_site)
    if as_of is None:
        as_of = parse_as_of(None)
    dates = plan_dates(plan.planned_dates, schedule or cfg.progress.schedule or None,
                       [e.global_id for e in plan.elements], as_of)
    model, how = _load_model(cfg)
    statuses = []
    for e in element_statuses(model, plan.elements, params):
        d = dates.dates.get(e.global_id)
        statuses.append(replace(e, planned_date=None if d is None else d.isoformat(),
                                behind_plan=behind_plan(e.status, d, as_of)))
    return SiteProgress(plan, how, model, tuple(statuses), _time.perf_counter() - t0, dates)


def _when(t: float | None) -> str:
    return "" if t is None else _time.strftime("%Y-%m-%d %H:%M:%S", _time.gmtime(t))


def write_csv(result: SiteProgress, out: Path) -> Path:
    """One row per element, keyed by GlobalId (:data:`CSV_FIELDS`; times as UNIX s, cameras joined by ``;``)."""
    try:
        with open(out, "w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=CSV_FIELDS)
            w.writeheader()
            for e in result.elements:
                row = e.to_json()
                row["cameras"] = ";".join(e.cameras)
                if e.behind_plan is not None:
                    row["behind_plan"] = "true" if e.behind_plan else "false"
                w.writerow({k: "" if row[k] is None else row[k] for k in CSV_FIELDS})
    except OSError as exc:
        raise ProgressError(f"{out}: could not write the CSV ({exc})") from None
    return out


def table_lines(result: SiteProgress) -> list[str]:
    """The text table: a summary line (with the behind-plan count and the as-of date when any element has a
    planned date), then one line per element (its planned date and ``behind`` yes / no / -), then the plan's
    left-out elements and the schedule CSV's warnings."""
    m, c = result.model, status_counts(result.elements)
    dates = result.dates
    lines = [f"{result.plan.path}: {len(result.elements)} elements ({result.plan.placement}) against the site model "
             f"({result.how}, {m.n_clouds} clouds, {len(m)} voxels of {m.grid.voxel_m:g} m): "
             + ", ".join(f"{n} {s}" for s, n in c.items())]
    if dates is not None and dates.dates:
        lines[0] += (f"; {result.counts['behind_plan']} behind plan as of {dates.as_of.isoformat()} "
                     f"({len(dates.dates)} dated)")
    head = (f"  {'GlobalId':22s}  {'class':14s}  {'name':18s}  {'storey':10s}  {'status':12s}  {'obs':>5s}  "
            f"{'seen':>5s}  {'planned':10s}  {'behind':6s}  cameras / last seen")
    lines.append(head)
    for e in result.elements:
        obs = "" if e.observed_fraction is None else f"{e.observed_fraction:.2f}"
        behind = "-" if e.behind_plan is None else ("yes" if e.behind_plan else "no")
        lines.append(f"  {e.global_id:22s}  {e.ifc_class[:14]:14s}  {e.name[:18]:18s}  {e.storey[:10]:10s}  "
                     f"{e.status:12s}  {obs:>5s}  {e.seen_fraction:5.2f}  {e.planned_date or '-':10s}  {behind:6s}  "
                     f"{','.join(e.cameras) or '-'} {_when(e.last_seen)}" + (f"  ({e.reason})" if e.reason else ""))
    for s in result.plan.skipped:
        lines.append(f"  left out: {s}")
    for w in dates.warnings if dates is not None else ():
        lines.append(f"  schedule: {w}")
    return lines

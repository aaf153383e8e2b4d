"""The daemon's live progress: the as-planned IFC judged against the site model after its saves.

:class:`LiveProgress` holds the plan the daemon read and placed once at start (:func:`read_plan`: the same
:func:`~edgeagent.progress.ifc.read_ifc` as ``edgeagent progress``), on a thread of its own after ``READY=1``
(a large IFC must not hold the daemon's readiness: systemd's start timeout), with the plan's geometry on the
model's grid computed there too (:meth:`LiveProgress.prepare`). The daemon hangs :meth:`LiveProgress.judge`
on :attr:`edgeagent.sitemodel.live.LiveSiteModel.on_saved`: after a site-model save, on the site-model job
(never on a camera tick), every element is judged against the saved copy of the model (the copy the change
regions were read from) by :func:`~edgeagent.progress.status.element_statuses`, the entry point
``edgeagent progress`` uses, at most every ``[progress] interval_s`` seconds. The judgement goes to the
store through the rule against flapping and in one transaction with its ``progress_changed`` events
(:func:`edgeagent.store.progress.save_progress`), through the ``write`` callable of the save (the daemon's
store guard: a failed write is counted, raises ``store_failing`` and leaves the stored state as it was; the
next save judges again, without waiting out the interval).
"""

from __future__ import annotations

import logging
import time as _time
from collections.abc import Callable
from typing import Any

from edgeagent.progress.ifc import IfcPlan, parse_ifc_to_site, read_ifc
from edgeagent.progress.status import (
    PlanGeometry,
    ProgressParams,
    element_statuses,
    plan_geometry,
    status_counts,
)

__all__ = ["LiveProgress", "read_plan"]

log = logging.getLogger("edgeagent.progress")


def read_plan(section: Any) -> IfcPlan:
    """The plan of the ``[progress]`` section (``ifc``, placed by ``ifc_to_site`` or its IfcMapConversion);
    ProgressError naming the file and the reason when it cannot be read or placed."""
    return read_ifc(section.ifc, parse_ifc_to_site(section.ifc_to_site))


class LiveProgress:
    """The plan, judged into ``store`` after a site-model save at most every ``interval_s`` seconds."""

    def __init__(self, store: Any, plan: IfcPlan, *, interval_s: float, confirm: int = 2, notify: bool = True,
                 params: ProgressParams | None = None, clock: Callable[[], float] = _time.monotonic,
                 wall_clock: Callable[[], float] = _time.time):
        self.store = store
        self.plan = plan
        self.interval_s = float(interval_s)
        self.confirm = int(confirm)
        self.notify = bool(notify)
        self.params = params
        self._clock = clock
        self._wall = wall_clock
        self._judged: float | None = None
        #: The plan's geometry on the model's grid (the same for every judgement of one plan and grid).
        self._geometry: PlanGeometry | None = None
        #: Judgements written since start, and the seconds of the last one (status step and write).
        self.judgements = 0
        self.last_seconds: float | None = None

    def prepare(self, grid: Any) -> None:
        """Compute the plan's geometry on ``grid`` now (the model's grid: the first judgement then only looks the
        voxels up); :meth:`judge` computes it itself for a grid it has not."""
        if self._geometry is None or self._geometry.grid != grid:
            self._geometry = plan_geometry(grid, self.plan.elements, self.params)

    def due(self) -> bool:
        """True when live judging is on and ``interval_s`` has passed since the last judgement written."""
        if self.interval_s <= 0:
            return False
        return self._judged is None or self._clock() - self._judged >= self.interval_s

    def judge(self, model: Any, write: Callable[[Callable[[], Any]], Any] | None = None) -> list[dict[str, Any]] | None:
        """Judge every element against ``model`` (a saved copy: nothing else reads or writes it) and store
        the judgement; the confirmed changes (:func:`~edgeagent.store.progress.save_progress`), or None when
        not due or when the write failed (``write`` as for :meth:`LiveSiteModel.save`)."""
        from edgeagent.store.progress import save_progress

        if not self.due():
            return None
        t0 = _time.perf_counter()
        self.prepare(model.grid)
        statuses = element_statuses(model, self.plan.elements, self.params, geometry=self._geometry)
        rows = [s.to_json() for s in statuses]
        run = write if write is not None else (lambda fn: fn())
        now = self._wall()
        changes = run(lambda: save_progress(self.store, rows, now=now, confirm=self.confirm, notify=self.notify))
        if changes is None:
            return None
        self._judged = self._clock()
        self.judgements += 1
        self.last_seconds = _time.perf_counter() - t0
        counts = status_counts(statuses)
        log.info("progress: %d elements judged in %.2f s: %s; %d status change(s)", len(statuses), self.last_seconds,
                 ", ".join(f"{n} {s}" for s, n in counts.items()), len(changes))
        for ch in changes:
            log.info("progress: %s %s (%s): %s -> %s%s", ch["ifc_class"], ch["name"] or ch["global_id"],
                     ch["storey"] or "no storey", ch["from"], ch["to"], ", progress_changed queued" if self.notify else "")
        return changes

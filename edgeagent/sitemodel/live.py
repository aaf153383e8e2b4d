"""The daemon's site model: every accepted cloud fused once it is stored, the model saved every so often.

:class:`LiveSiteModel` is what the daemon (:mod:`edgeagent.daemon`) holds when ``sitemodel.enabled`` is true.
It is thread-safe: one lock guards the model, and it is held only to fuse a cloud or to take a copy of the
model's bytes; the SQLite writes and the change extraction of :meth:`LiveSiteModel.save` run outside it, on
the daemon's own site-model job, so a camera worker never waits behind a save. It never raises into the
tick: a failed fuse or save is logged and the registration it came with stands. Every write goes through
the ``write`` callable given to :meth:`save` (the daemon's store guard, which counts a failure and raises
``store_failing``), and a save whose write failed leaves the model marked unsaved. After a save that was
written, :attr:`LiveSiteModel.on_saved` (the daemon's live progress judging, docs/progress.md) gets the same
saved copy the change extraction read, on the same job; its errors are logged, never raised.
"""

from __future__ import annotations

import logging
import threading
import time as _time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from edgeagent.errors import SiteModelError, StoreError
from edgeagent.geometry import sim3_parts
from edgeagent.records import RegistrationResult
from edgeagent.sitemodel.grid import Grid
from edgeagent.sitemodel.model import FuseReport, SiteModel, SiteModelParams
from edgeagent.sitemodel.persist import load_model
from edgeagent.store.sitemodel import load_site_model, set_aside_site_model

__all__ = ["LiveSiteModel", "SetAside", "params_from_config"]

log = logging.getLogger("edgeagent.sitemodel")


@dataclass(frozen=True)
class SetAside:
    """A stored site model that could not be read and was moved aside by :meth:`LiveSiteModel.open`."""

    #: The database file.
    database: str
    #: Its row id in table ``sitemodel_set_aside`` (None: the row vanished meanwhile).
    row: int | None
    #: Why it could not be read.
    reason: str


def params_from_config(section: Any) -> SiteModelParams:
    """The model's parameters from the ``[sitemodel]`` config section."""
    return SiteModelParams(voxel_m=float(section.voxel_m), z_min=float(section.z_min), z_max=float(section.z_max))


class LiveSiteModel:
    """A :class:`SiteModel` fed by the daemon and saved to its store every ``save_every_s`` seconds."""

    #: The change rules of the saved regions (:class:`~edgeagent.sitemodel.changes.ChangeParams`; None: the
    #: defaults); the daemon sets its ``min_persist_s`` and ``min_occupied_share`` from ``[sitemodel]``.
    change_params: Any = None
    #: Called as ``on_saved(model, write)`` after each save that was written, with the saved copy of the model
    #: (the one the change regions were read from) and the same ``write``; None: nothing. The daemon's live
    #: progress judging (:class:`edgeagent.progress.live.LiveProgress`) hangs here.
    on_saved: Callable[[SiteModel, Callable[[Callable[[], Any]], Any]], Any] | None = None

    def __init__(self, store: Any, model: SiteModel, save_every_s: float, clock: Any = _time.monotonic, *,
                 survey_xyz: np.ndarray | None = None, notify_min_m3: float = 0.0, wall_clock: Any = _time.time):
        self.store = store
        self.model = model
        self.save_every_s = float(save_every_s)
        #: The survey's points (site frame, m): the baseline of the change regions saved with the model.
        self.survey_xyz = survey_xyz
        self.notify_min_m3 = float(notify_min_m3)
        self._wall = wall_clock
        self._clock = clock
        self._saved_at = clock()
        self._dirty = False
        self._lock = threading.Lock()
        #: What :meth:`open` set aside because it could not be read (None: nothing); the daemon raises an alarm.
        self.set_aside: SetAside | None = None

    @classmethod
    def open(cls, store: Any, aoi: tuple[float, ...], params: SiteModelParams, save_every_s: float,
             survey_xyz: np.ndarray | None = None, *, notify_min_m3: float = 0.0) -> LiveSiteModel:
        """The stored model if its grid matches, else a new one (seeded with ``survey_xyz``, site frame m).
        Each save refreshes the change regions against ``survey_xyz`` (none without it) and queues a
        ``site_changed`` event for a new region of at least ``notify_min_m3`` m^3 (0: none).

        A stored row that cannot be read (truncated, corrupt, a grid past the size limit) never stops the
        daemon: it is moved whole to ``sitemodel_set_aside`` (logged at ERROR with the database and both rows),
        a new model starts, and :attr:`set_aside` says what was set aside (for the daemon's alarm)."""
        grid = Grid.from_aoi(aoi, params.z_min, params.z_max, params.voxel_m)
        set_aside: SetAside | None = None
        try:
            model = load_model(store, expect=grid)
        except (SiteModelError, StoreError) as exc:
            reason = str(exc)
            try:
                row = set_aside_site_model(store, reason)
                where = f"moved to table sitemodel_set_aside, row id {row}"
            except StoreError as err:  # the daemon starts anyway: the first save replaces the row
                row, where = None, f"setting it aside failed too ({err})"
            set_aside = SetAside(str(store.path), row, reason)
            log.error("site model: %s: the stored model (table sitemodel, row id 1) cannot be read (%s); %s, and "
                      "starting a new model (the clouds in the database are kept; `edgeagent changes` rebuilds "
                      "from them)", store.path, reason, where)
            model = None
        if model is None:
            if set_aside is None and load_site_model(store) is not None:
                log.warning("site model: the stored grid differs from the config's; starting a new model")
            model = SiteModel.create(aoi, params)
            if survey_xyz is not None:
                model.seed(survey_xyz)
        else:
            log.info("site model: %d voxels from %d clouds loaded", len(model), model.n_clouds)
        live = cls(store, model, save_every_s, survey_xyz=survey_xyz, notify_min_m3=notify_min_m3)
        live.set_aside = set_aside
        return live

    def observe(self, camera: str, result: RegistrationResult, when: float) -> FuseReport | None:
        """Fuse an ok, stored :class:`~edgeagent.records.RegistrationResult` of ``camera`` taken at
        UNIX time ``when``; None when there was nothing to fuse or fusing failed (logged). Saving is
        :meth:`save`'s job (:meth:`save_due` says when)."""
        if not result.ok or result.cloud_xyz is None or len(result.cloud_xyz) == 0:
            return None
        centre = result.camera_centre
        if centre is None and result.world_from_camera is not None:
            centre = sim3_parts(np.asarray(result.world_from_camera, np.float64))[2]
        if centre is None:
            return None
        try:
            with self._lock:
                report = self.model.fuse(result.cloud_xyz, centre, when, camera, result.cloud_weight,
                                         sight=result.sight_xyz)
                self._dirty = True
            return report
        except Exception as exc:  # noqa: BLE001 - the site model must never cost a registration
            log.error("site model: fusing a cloud of camera %s failed: %s", camera, f"{type(exc).__name__}: {exc}",
                      exc_info=True)
            return None

    def save_due(self) -> bool:
        """True when something was fused since the last save and ``save_every_s`` has passed."""
        with self._lock:
            return self._dirty and self._clock() - self._saved_at >= self.save_every_s

    def save(self, write: Callable[[Callable[[], Any]], Any] | None = None) -> bool:
        """Save the model and refresh its change regions, if anything was fused since the last save.

        ``write(fn)`` runs one store write ``fn`` and returns its value, or None when it failed (the daemon's
        store guard, which counts and reports the failure); by default ``fn`` is called as it is (and may
        raise). The lock is held only while the model's bytes are taken. Returns True when a save was
        written (False: nothing to save, or the write failed and the model stays marked unsaved)."""
        from edgeagent.store.sitemodel import save_site_model

        with self._lock:
            if not self._dirty:
                return False
            meta, data = self.model.to_bytes()
            n_clouds, updated, n_voxels = self.model.n_clouds, self.model.updated, len(self.model)
            self._dirty = False
            self._saved_at = self._clock()
        run = write if write is not None else (lambda fn: fn())
        ok = run(lambda: save_site_model(self.store, meta, data, n_clouds=n_clouds, updated=updated) or True)
        if not ok:
            with self._lock:
                self._dirty = True
            return False
        log.info("site model saved: %d voxels, %d clouds, %.1f MB", n_voxels, n_clouds, len(data) / 1e6)
        # The change extraction reads a copy of the model as saved, so fusing goes on meanwhile.
        saved = SiteModel.from_bytes(meta, data, where="site model (saved copy)")
        self.refresh_changes(saved, write=run)
        hook = self.on_saved
        if hook is not None:
            try:
                hook(saved, run)
            except Exception as exc:  # noqa: BLE001 - what hangs on a save must not cost the save
                log.error("site model: after the save: %s", f"{type(exc).__name__}: {exc}", exc_info=True)
        return True

    def refresh_changes(self, model: SiteModel | None = None,
                        write: Callable[[Callable[[], Any]], Any] | None = None) -> list[int]:
        """Extract the changes against the survey and store their regions (one transaction, with any
        ``site_changed`` events); the ids of the regions notified now. ``model``: the model to read (default:
        the live one, read under its lock); ``write`` as for :meth:`save`. Nothing without the survey's points,
        or when the model was not seeded with them (a model loaded from an older daemon)."""
        from edgeagent.sitemodel.changes import extract_changes
        from edgeagent.store.sitemodel import save_change_regions

        if self.survey_xyz is None:
            return []
        if model is None:
            with self._lock:
                if not self.model.rows()["seeded"].any():
                    return []
                changes = extract_changes(self.model, survey_xyz=self.survey_xyz, params=self.change_params)
        else:
            if not model.rows()["seeded"].any():
                return []
            changes = extract_changes(model, survey_xyz=self.survey_xyz, params=self.change_params)
        regions = [r.to_json() for r in changes.regions]
        run = write if write is not None else (lambda fn: fn())
        ids = run(lambda: save_change_regions(self.store, regions, now=self._wall(), notify_min_m3=self.notify_min_m3))
        if ids:
            log.info("site model: site_changed queued for region(s) %s", ", ".join(map(str, ids)))
        return list(ids or [])

    def close(self, write: Callable[[Callable[[], Any]], Any] | None = None) -> None:
        """Save what was fused since the last save (errors logged, never raised)."""
        try:
            self.save(write)
        except Exception as exc:  # noqa: BLE001 - the final save must not stop the daemon's stop
            log.error("site model: final save failed: %s", f"{type(exc).__name__}: {exc}", exc_info=True)

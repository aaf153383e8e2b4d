"""``edgeagent changes`` as a library call: the site model of a configured site against a baseline.

:func:`site_changes` opens the site's database read-only, takes the stored model (or rebuilds one from the
stored clouds when none matches the grid), and extracts the changes since a time or against the survey.
:func:`parse_since` reads the ``--since`` argument (the picture: ``edgeagent changes --out x.png``, drawn by
:mod:`edgeagent.maps`).
"""

from __future__ import annotations

import logging
import re
import time as _time
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import numpy as np

from edgeagent.errors import BadInputError, SiteModelError
from edgeagent.sitemodel.changes import ChangeParams, Changes, extract_changes
from edgeagent.sitemodel.grid import Grid
from edgeagent.sitemodel.model import SiteModel, SiteModelParams

__all__ = ["parse_since", "site_changes", "SiteChanges", "reset_site_model"]

log = logging.getLogger("edgeagent.sitemodel")

_UNITS = {"s": 1.0, "m": 60.0, "h": 3600.0, "d": 86400.0, "w": 7 * 86400.0}


def parse_since(text: str, now: float | None = None) -> float | None:
    """``--since``: ``survey`` (None: the survey baseline), a duration back from now (``90s``, ``30m``, ``12h``,
    ``7d``, ``2w``) or an ISO 8601 time (UTC when it names no zone) -> UNIX seconds."""
    t = text.strip()
    if t.lower() == "survey":
        return None
    now = _time.time() if now is None else now
    m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*([smhdw])", t.lower())
    if m:
        return now - float(m.group(1)) * _UNITS[m.group(2)]
    try:
        dt = datetime.fromisoformat(t)
    except ValueError:
        raise BadInputError(f"--since {text!r}: expected 'survey', a duration such as 7d / 12h / 30m, "
                            "or an ISO 8601 time such as 2026-05-01T08:00") from None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    return dt.timestamp()


@dataclass(frozen=True)
class SiteChanges:
    """The model used (``how``: stored or rebuilt from the stored clouds) and its changes."""

    model: SiteModel
    how: str
    changes: Changes
    since: float | None

    def to_json(self) -> dict[str, Any]:
        m = self.model
        return {**self.changes.to_json(), "since": self.since, "model": {
            "source": self.how, "clouds": m.n_clouds, "voxels": len(m), "cameras": list(m.cameras),
            "updated": m.updated, "grid": m.grid.to_json(), "memory_bytes": m.nbytes}}


def site_changes(cfg: Any, since: float | None, params: SiteModelParams | None = None,
                 change_params: ChangeParams | None = None) -> SiteChanges:
    """The changes of the site of ``cfg`` (a :class:`~edgeagent.config.Config`) since UNIX time ``since``, or
    against the survey's points when ``since`` is None."""
    from edgeagent.sitemodel.persist import build_from_store, load_model
    from edgeagent.store.reader import StoreReader

    aoi = tuple(cfg.site.aoi)
    if len(aoi) != 4:
        raise SiteModelError("site.aoi: the site model needs an area of interest [xmin, ymin, xmax, ymax] in the config")
    from edgeagent.sitemodel.live import params_from_config

    p = params or params_from_config(cfg.sitemodel)
    survey = None
    if since is None:
        survey = _survey_points(cfg)
    grid = Grid.from_aoi(aoi, p.z_min, p.z_max, p.voxel_m)
    with StoreReader(cfg.database_path) as reader:
        try:
            # Only a model of this grid is decoded (its index built): never two models' memory at once.
            model, how = load_model(reader, expect=grid), "stored"
        except SiteModelError as exc:
            log.warning("%s; rebuilding from the stored clouds (the daemon sets such a row aside at its next start, "
                        "or run: edgeagent changes --reset)", exc)
            model = None
        # Removal against the survey needs the survey's voxels in the model before the clouds were fused.
        if model is not None and survey is not None and not model.rows()["seeded"].any():
            model = None  # dropped before the rebuild allocates its own index
        if model is None:
            model, how = build_from_store(reader, aoi, p, seed_xyz=survey), "rebuilt"
    changes = extract_changes(model, since=since, survey_xyz=survey, params=change_params)
    return SiteChanges(model, how, changes, since)


def reset_site_model(cfg: Any) -> dict[str, Any]:
    """Delete the stored site model and its change regions from the database of ``cfg``, so that the daemon
    starts a new one (seeded from the survey) and ``changes`` rebuilds from the stored clouds; the clouds,
    registrations, alarm history and set-aside rows are kept (an active ``sitemodel_set_aside`` alarm is
    cleared). Refused (StoreError) while a daemon holds the
    database's instance lock: it would save its model over the reset. ``{"database", "removed"}``."""
    from edgeagent.errors import StoreError
    from edgeagent.store.db import Store
    from edgeagent.store.lock import InstanceLock
    from edgeagent.store.sitemodel import SITEMODEL_SET_ASIDE, clear_site_model

    db = cfg.database_path
    if not db.exists():
        raise StoreError(f"{db}: no database here (storage.database / site.state_dir); nothing to reset")
    with InstanceLock(db), Store.open(db) as store:
        removed = clear_site_model(store)
        store.clear_alarm(SITEMODEL_SET_ASIDE)  # the daemon's warning about a model it set aside, if any
    return {"database": str(db), "removed": removed}


def _survey_points(cfg: Any) -> np.ndarray:
    from edgeagent.survey.bundle import ReferenceBundle

    if not cfg.site.reference:
        raise BadInputError("--since survey: site.reference is not set (no survey to compare with); "
                            "give --since 7d or an ISO time instead")
    return np.asarray(ReferenceBundle.load(cfg.site.reference).points_xyz, np.float64)

"""The site model and the database: save, load, and rebuild from the stored clouds.

The daemon saves the model it fuses (``sitemodel.save_every_s``); ``edgeagent changes`` loads it, or, when
none was saved (the model is off in the daemon, or the grid changed), rebuilds one from the clouds still in
the database (each ok registration's cloud with its camera centre), which retention may have thinned.
"""

from __future__ import annotations

from typing import Any

from edgeagent.errors import SiteModelError
from edgeagent.sitemodel.grid import Grid
from edgeagent.sitemodel.model import SiteModel, SiteModelParams
from edgeagent.store.sitemodel import load_site_model, save_site_model

__all__ = ["save_model", "load_model", "build_from_store"]


def save_model(store: Any, model: SiteModel) -> int:
    """Write ``model`` to the writer ``store`` (one transaction); returns the BLOB's size in bytes."""
    meta, data = model.to_bytes()
    save_site_model(store, meta, data, n_clouds=model.n_clouds, updated=model.updated)
    return len(data)


def load_model(reader: Any, expect: Grid | None = None) -> SiteModel | None:
    """The model stored in the database of ``reader`` (any store), or None when none was saved; with
    ``expect``, also None when the stored grid is another one (its index is then never built: one model's
    memory at a time). SiteModelError (naming the database) when the row cannot be read."""
    found = load_site_model(reader)
    if found is None:
        return None
    meta, data, _ = found
    where = f"{reader.path}: sitemodel"
    if expect is not None and SiteModel.grid_of(meta, where) != expect:
        return None
    return SiteModel.from_bytes(meta, data, where=where)


def build_from_store(reader: Any, aoi: tuple[float, ...], params: SiteModelParams | None = None, *,
                     seed_xyz: Any = None) -> SiteModel:
    """A model fused from every stored cloud of an ok registration, oldest first (site frame, m); seeded first
    with ``seed_xyz`` (N,3) m, the survey's points, when given (:meth:`SiteModel.seed`)."""
    model = SiteModel.create(aoi, params)
    if seed_xyz is not None:
        model.seed(seed_xyz)
    regs = {r.id: r for r in reader.registrations(status="ok", oldest_first=True)}
    for cloud in reader.clouds():
        reg = regs.get(cloud.registration_id)
        if reg is None or reg.centre is None:
            continue
        model.fuse(cloud.xyz, reg.centre, cloud.time, cloud.camera, cloud.weight, seed=cloud.registration_id,
                   sight=cloud.sight)
    return model


def load_or_build(reader: Any, aoi: tuple[float, ...], params: SiteModelParams | None = None) -> tuple[SiteModel, str]:
    """The stored model if its grid matches ``aoi``/``params``, else one rebuilt from the stored clouds; with
    ``"stored"`` or ``"rebuilt"``."""
    p = params or SiteModelParams()
    try:
        stored = load_model(reader, expect=Grid.from_aoi(aoi, p.z_min, p.z_max, p.voxel_m))
    except SiteModelError:
        stored = None
    if stored is not None:
        return stored, "stored"
    return build_from_store(reader, aoi, p), "rebuilt"

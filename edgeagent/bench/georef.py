"""How a bench meets a reference bundle whose frame is not exactly the simulator's site frame.

A bundle georeferenced by the survey's simulated consumer GPS (``survey build --gps``, ``--georef gps``) sits
metres off the simulator's site frame: its ENU origin is the fixes' centroid and the fixes are metres noisy.
The methods run in the bundle's frame, as the daemon does (its area of interest is the simulator's, carried
into that frame); their clouds and poses are carried back into the simulator's frame for scoring by the
similarity of the survey cameras' centres onto the simulator's (``survey/gt/centres.csv``). The scores then
measure registration against the survey, not the survey's own georeference (``bench survey``'s). Scoring
only: nothing of the simulator's ground truth reaches a method. A bundle georeferenced with the exact
centres (``--georef centres``) or a GT oracle bundle is used as it is (identity).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["GEOREFS", "Georef", "aoi_in_bundle", "bundle_to_site", "crane_in_bundle", "site_georef", "site_point_in_bundle",
           "survey_alignment"]

#: ``--georef`` of a bench that builds its own reference: ``gps`` (the survey's simulated consumer GPS, the
#: default for headline figures) or ``centres`` (the simulator's exact survey camera centres).
GEOREFS = ("gps", "centres")


def survey_alignment(bundle: Any, sim_dir: Path) -> tuple[np.ndarray, dict[str, Any]]:
    """The similarity (4x4) from the bundle's frame onto the simulator's site frame, fitted (Umeyama) on the
    survey cameras' centres, and its figures (the same fit as ``bench conditions``')."""
    from edgeagent.bench.conditions import survey_alignment as fit

    return fit(bundle, sim_dir)


@dataclass(frozen=True)
class Georef:
    """The bundle -> site similarity a bench scores through (``identity`` for an exact reference)."""

    site_from_bundle: np.ndarray
    info: dict[str, Any]

    @property
    def identity(self) -> bool:
        return bool(self.info.get("identity"))

    def points(self, xyz: np.ndarray) -> np.ndarray:
        """Points (N,3) of the bundle's frame -> the simulator's site frame (m)."""
        xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
        if self.identity:
            return xyz
        m = self.site_from_bundle
        return xyz @ m[:3, :3].T + m[:3, 3]

    def pose(self, centre: Any, rotation: Any) -> tuple[np.ndarray, np.ndarray]:
        """A camera centre (3,) and world-from-camera rotation (3,3) of the bundle's frame -> the site frame."""
        c = self.points(np.asarray(centre, np.float64))[0]
        r = np.asarray(rotation, np.float64)
        if self.identity:
            return c, r
        m = self.site_from_bundle[:3, :3]
        return c, m / np.cbrt(np.linalg.det(m)) @ r


def bundle_to_site(bundle: Any, sim_dir: Path, exact: bool) -> Georef:
    """The :class:`Georef` of ``bundle`` against the simulated site ``sim_dir``: the identity when the
    bundle's georeference is ``exact`` (GT centres, GT oracle), else the fitted survey similarity."""
    if exact:
        return Georef(np.eye(4), {"identity": True, "fit": "none (exact georeference)"})
    m, info = survey_alignment(bundle, sim_dir)
    return Georef(m, {"identity": False, "fit": "survey camera centres (Umeyama, scoring only)", **info})


def site_point_in_bundle(point: np.ndarray, site_from_bundle: np.ndarray) -> np.ndarray:
    """A point (3,) of the simulator's frame in the bundle's: ``site_from_bundle`` (4x4 similarity) undone."""
    m = np.asarray(site_from_bundle, np.float64)
    return np.linalg.solve(m[:3, :3], np.asarray(point, np.float64) - m[:3, 3])


def site_georef(reference: Path, sim_dir: Path) -> Georef:
    """The :class:`Georef` from the bundle at ``reference`` onto the simulator's frame of ``sim_dir``: the
    identity for a bundle georeferenced with the simulator's exact survey centres, else the survey cameras'
    similarity (what a config written for that bundle must carry the simulator's site knowledge through)."""
    from edgeagent.bench.registration import _reference_georef
    from edgeagent.survey.bundle import ReferenceBundle

    exact = bool(_reference_georef(reference)["uses_ground_truth"])
    return bundle_to_site(None if exact else ReferenceBundle.load(reference), sim_dir, exact=exact)


def crane_in_bundle(mast_xy: Any, height_m: float, radius_m: float, georef: Georef | None) -> tuple[tuple[float, float], float]:
    """A crane camera's mast axis ``(x, y)`` (taken at the camera's height ``height_m``) and jib radius, known
    in the simulator's frame, in the bundle's: as an installer measures the mast in the survey's frame
    (the identity, or no ``georef``: unchanged)."""
    x, y = (float(v) for v in mast_xy)
    if georef is None or georef.identity:
        return (x, y), float(radius_m)
    m = georef.site_from_bundle
    scale = float(np.cbrt(np.linalg.det(m[:3, :3])))
    mast = site_point_in_bundle([x, y, float(height_m)], m)
    return (float(mast[0]), float(mast[1])), float(radius_m) / scale


def aoi_in_bundle(aoi: tuple[float, ...], georef: Georef) -> tuple[float, ...]:
    """The site AOI ``(xmin, ymin, xmax, ymax)`` (m) of the simulator's frame as a box of the bundle's frame:
    the axis-aligned bounds of its four corners carried back at z = 0 (what a site engineer's AOI in the
    bundle's frame would be)."""
    if georef.identity or not aoi:
        return tuple(aoi)
    x0, y0, x1, y1 = (float(v) for v in aoi)
    corners = np.array([[x0, y0, 0.0], [x0, y1, 0.0], [x1, y0, 0.0], [x1, y1, 0.0]])
    inv = np.linalg.inv(georef.site_from_bundle)
    back = corners @ inv[:3, :3].T + inv[:3, 3]
    lo, hi = back.min(0), back.max(0)
    return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

"""IFC in: the building elements of an as-planned IFC file, triangulated and placed in the site frame.

Read with ifcopenshell (``ifcopenshell.open``, ``ifcopenshell.geom`` with world coordinates: every element's
body as triangles in the file's project coordinates, metres). The elements are those of :data:`ELEMENT_CLASSES`
(and their subtypes, e.g. IfcWallStandardCase) that have a body that triangulates; an element whose geometry
fails is left out and named in :attr:`IfcPlan.skipped`.

Placing them in the site frame, in this order:

1. an explicit ``ifc_to_site`` (``[progress] ifc_to_site``: a 4x4 row-major matrix, 16 numbers) maps project
   coordinates (metres) to site coordinates; it wins over anything in the file;
2. else the file's IfcMapConversion, when its target IfcProjectedCRS is the site frame itself (named
   :data:`SITE_CRS_NAME`, as the simulator's ``gt/plan.ifc`` is): ``E = Eastings + s (a x - o y)``,
   ``N = Northings + s (o x + a y)``, ``H = OrthogonalHeight + s z`` with ``(a, o)`` = XAxisAbscissa /
   XAxisOrdinate normalised and ``s`` = Scale (1 when absent; applied to heights too, as
   ``ifcopenshell.util.geolocation.local2global`` does). ``x, y, z`` are in the file's length unit and
   E, N, H in the CRS's MapUnit (metres when absent): a file in millimetres carries Scale = 0.001, and
   ``ifcopenshell.geom``'s metres are taken back to project units first. IFC4X3's ScaleY / ScaleZ are not
   read;
3. else the file is refused (:class:`~edgeagent.errors.ProgressError`, naming the file and why): a map
   conversion to another CRS (an EPSG code) is not applied, because the site frame is that CRS minus an origin
   that only the survey bundle knows; give ``ifc_to_site`` for it.

Refused as well: a file that is not IFC or cannot be opened, and a file without any building element.

The file's 4D schedule (IfcTask / IfcTaskTime linked to the elements), when it has one, gives each element
its planned date (:attr:`IfcPlan.planned_dates`, :mod:`edgeagent.progress.schedule`).
"""

from __future__ import annotations

import datetime
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from edgeagent.errors import ProgressError

__all__ = ["SITE_CRS_NAME", "ELEMENT_CLASSES", "IfcElement", "IfcPlan", "read_ifc", "map_conversion_matrix",
           "parse_ifc_to_site"]

log = logging.getLogger(__name__)

#: The IfcProjectedCRS name that means "the site frame itself" (the simulator writes it: edgeagent.sim.plan_ifc).
SITE_CRS_NAME = "EDGEAGENT:SITE"
#: The IFC classes read as building elements (with their subtypes).
ELEMENT_CLASSES = ("IfcColumn", "IfcSlab", "IfcWall", "IfcBeam", "IfcFooting", "IfcStair", "IfcStairFlight",
                   "IfcRamp", "IfcRampFlight", "IfcRoof", "IfcMember", "IfcPlate", "IfcPile", "IfcCurtainWall",
                   "IfcBuildingElementProxy")


@dataclass(frozen=True)
class IfcElement:
    """One building element: its identity and its body as triangles in the site frame (m)."""

    global_id: str
    ifc_class: str
    name: str
    storey: str
    #: (V, 3) float64 vertices, site frame, metres.
    vertices: np.ndarray = field(repr=False)
    #: (F, 3) int64 vertex indices per triangle.
    faces: np.ndarray = field(repr=False)


@dataclass(frozen=True)
class IfcPlan:
    """What :func:`read_ifc` read: the elements, how they were placed, and what was left out."""

    path: str
    schema: str
    elements: tuple[IfcElement, ...]
    #: ``"ifc_to_site"`` or ``"IfcMapConversion"``.
    placement: str
    #: The 4x4 matrix applied (project coordinates, m -> site frame, m).
    to_site: np.ndarray = field(repr=False)
    #: ``"<GlobalId> <class>: <reason>"`` of the elements left out (no body, geometry failed).
    skipped: tuple[str, ...] = ()
    #: GlobalId -> planned date from the file's 4D schedule (IfcTask / IfcTaskTime linked to the element:
    #: :func:`edgeagent.progress.schedule.ifc_planned_dates`); undated elements are absent.
    planned_dates: Mapping[str, datetime.date] = field(default_factory=dict, repr=False)


def parse_ifc_to_site(values: Sequence[float], where: str = "progress.ifc_to_site") -> np.ndarray | None:
    """The 4x4 matrix of 16 row-major numbers (None for an empty list); ProgressError naming ``where`` when
    the list is not 16 finite numbers with a last row of 0 0 0 1 and an invertible upper 3x3."""
    vals = list(values)
    if not vals:
        return None
    if len(vals) != 16:
        raise ProgressError(f"{where}: expected 16 numbers (a 4x4 matrix, row-major), got {len(vals)}")
    m = np.asarray(vals, np.float64).reshape(4, 4)
    if not np.all(np.isfinite(m)):
        raise ProgressError(f"{where}: expected finite numbers, got {vals!r}")
    if not np.allclose(m[3], [0, 0, 0, 1]):
        raise ProgressError(f"{where}: the last row must be 0, 0, 0, 1 (an affine map), got {m[3].tolist()}")
    if abs(np.linalg.det(m[:3, :3])) < 1e-12:
        raise ProgressError(f"{where}: the upper 3x3 is singular (it maps the model onto a plane or a line)")
    return m


def map_conversion_matrix(eastings: float, northings: float, height: float, abscissa: float | None,
                          ordinate: float | None, scale: float | None) -> np.ndarray:
    """The 4x4 matrix of an IfcMapConversion (module docstring, rule 2)."""
    a = 1.0 if abscissa is None else float(abscissa)
    o = 0.0 if ordinate is None else float(ordinate)
    n = math.hypot(a, o)
    if not n > 0:
        raise ValueError(f"XAxisAbscissa {abscissa!r}, XAxisOrdinate {ordinate!r} do not give a direction")
    a, o = a / n, o / n
    s = 1.0 if scale is None else float(scale)
    return np.array([[s * a, -s * o, 0.0, float(eastings)],
                     [s * o, s * a, 0.0, float(northings)],
                     [0.0, 0.0, s, float(height)],
                     [0.0, 0.0, 0.0, 1.0]])


def _open(path: Path):
    import ifcopenshell

    if not path.is_file():
        raise ProgressError(f"{path}: IFC file not found")
    try:
        return ifcopenshell.open(str(path))
    except (ifcopenshell.Error, OSError, RuntimeError, UnicodeError, ValueError) as exc:
        raise ProgressError(f"{path}: cannot open as IFC ({type(exc).__name__}: {exc})") from None


def _placement(f, path: Path, ifc_to_site: np.ndarray | None) -> tuple[np.ndarray, str]:
    if ifc_to_site is not None:
        return np.asarray(ifc_to_site, np.float64), "ifc_to_site"
    try:
        conversions = f.by_type("IfcMapConversion")
    except RuntimeError:  # IFC2X3 has no IfcMapConversion
        conversions = []
    if not conversions:
        raise ProgressError(f"{path}: no IfcMapConversion (the file is not georeferenced) and no "
                            "[progress] ifc_to_site: cannot place its elements in the site frame")
    targets = []
    for mc in conversions:
        crs = mc.TargetCRS
        name = getattr(crs, "Name", None) or ""
        targets.append(name)
        if name == SITE_CRS_NAME:
            import ifcopenshell.util.unit as units

            # ifcopenshell.geom gives metres; the conversion's Scale takes project units to map units, and
            # the map unit (the CRS's MapUnit, metres when absent) to metres.
            project_m = units.calculate_unit_scale(f)
            map_m = units.get_named_unit_scale(crs.MapUnit) if getattr(crs, "MapUnit", None) is not None else 1.0
            try:
                m = map_conversion_matrix(mc.Eastings, mc.Northings, mc.OrthogonalHeight, mc.XAxisAbscissa,
                                          mc.XAxisOrdinate, mc.Scale)
            except (TypeError, ValueError) as exc:
                raise ProgressError(f"{path}: IfcMapConversion #{mc.id()}: {exc}") from None
            m[:3, :3] /= project_m  # metres -> project units, then the conversion
            return np.diag([map_m, map_m, map_m, 1.0]) @ m, "IfcMapConversion"
    raise ProgressError(f"{path}: its IfcMapConversion maps to {', '.join(repr(t) for t in targets)}, not to the "
                        f"site frame ({SITE_CRS_NAME!r}), and no [progress] ifc_to_site is given: cannot place its "
                        "elements in the site frame (give ifc_to_site: project metres -> site frame)")


def _storey(el) -> str:
    import ifcopenshell.util.element as ue

    node = el
    for _ in range(16):  # containment or aggregation, up to the nearest storey
        up = ue.get_container(node) or ue.get_aggregate(node)
        if up is None:
            return ""
        if up.is_a("IfcBuildingStorey"):
            return str(up.Name or "")
        node = up
    return ""


def read_ifc(path: str | Path, ifc_to_site: np.ndarray | None = None) -> IfcPlan:
    """The building elements of the IFC file ``path`` placed in the site frame (module docstring); ProgressError
    for a file that cannot be opened, cannot be placed or holds no building element."""
    import ifcopenshell
    import ifcopenshell.geom

    path = Path(path)
    f = _open(path)
    to_site, how = _placement(f, path, ifc_to_site)
    found = {}
    for cls in ELEMENT_CLASSES:
        try:
            for el in f.by_type(cls):
                found[el.id()] = el
        except RuntimeError:  # a class this schema does not have
            continue
    if not found:
        raise ProgressError(f"{path}: no building elements ({', '.join(ELEMENT_CLASSES[:6])}, ...) in this "
                            f"{f.schema} file")
    settings = ifcopenshell.geom.settings()
    settings.set("use-world-coords", True)
    elements, skipped = [], []
    for eid in sorted(found):
        el = found[eid]
        if el.Representation is None:
            skipped.append(f"{el.GlobalId} {el.is_a()}: no representation")
            continue
        try:
            shape = ifcopenshell.geom.create_shape(settings, el)
        except (RuntimeError, ValueError, ifcopenshell.Error) as exc:  # the geometry kernel's failures
            skipped.append(f"{el.GlobalId} {el.is_a()}: geometry failed ({type(exc).__name__}: {exc})")
            continue
        v = np.asarray(shape.geometry.verts, np.float64).reshape(-1, 3)
        tri = np.asarray(shape.geometry.faces, np.int64).reshape(-1, 3)
        if not len(tri):
            skipped.append(f"{el.GlobalId} {el.is_a()}: no triangles")
            continue
        v = v @ to_site[:3, :3].T + to_site[:3, 3]
        elements.append(IfcElement(str(el.GlobalId), el.is_a(), str(el.Name or ""), _storey(el), v, tri))
    if not elements:
        raise ProgressError(f"{path}: none of its {len(found)} building elements has a body that triangulates "
                            f"({skipped[0] if skipped else ''})")
    for s in skipped:
        log.warning("%s: left out %s", path, s)
    from edgeagent.progress.schedule import ifc_planned_dates

    dates = ifc_planned_dates(f, [e.global_id for e in elements], path)
    return IfcPlan(str(path), str(f.schema), tuple(elements), how, to_site, tuple(skipped), dates)

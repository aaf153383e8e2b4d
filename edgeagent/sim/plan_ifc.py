"""The simulator's as-planned building model: ``gt/plan.ifc`` (IFC4), authored with ``ifcopenshell.api``.

What is in it: the *permanent* building elements of the site (:func:`edgeagent.sim.scene.build_site`), told
apart by their box label, since the scene's materials do not say it (concrete is also the crane's base,
blockwall also a pallet of blocks in the yard, formwork a temporary work):

* ``slab``, ``slab_2`` -> IfcSlab (FLOOR);
* ``column_<i>_<j>``, ``column2_<i>_<j>`` -> IfcColumn (COLUMN);
* ``wall_<k>`` -> IfcWall (the partial block walls).

Everything else is left out: the ground, formwork (``column_formwork_*``, ``deck_formwork``), the crane's mast
and base (temporary works), containers, cabins, material stacks, clutter and the hoarding. A box with a last
stage (``last >= 0``: taken away during the run, e.g. ``wall_2`` of the ``small-removal`` site) is not in the
plan either: what the plan shows is what stands at the end.

Each element is an IfcExtrudedAreaSolid of a rectangle (its box's footprint, extruded by its height), placed
at its box's minimum corner, contained in its IfcBuildingStorey (``Level 0`` for what stands on the ground
slab, ``Level 1`` for the second slab and what stands on it), with the stage it first appears at in
``Pset_EdgeagentSim`` (``PlannedStage``, the stage's index, and ``PlannedStageName``) and its box label as
``Tag`` and ``Name``; its GlobalId is derived from the label (the same in every generated site), and the
whole file is the same bytes for the same site (fixed header time stamp, every GlobalId derived).

The 4D schedule: an IfcWorkSchedule ("edgeagent sim stages") with one IfcTask per construction stage of the
site (its name the stage's name, its Identification ``stage <k>``), each with an IfcTaskTime whose
ScheduleFinish is the stage's date (:func:`stage_date`, 17:00), and each element linked to its stage's task as
the task's output (``ifcopenshell.api.sequence.assign_product``: IfcRelAssignsToProduct). The sim has no
calendar of its own for the stages (a frame's ``time_s`` counts from its sequence's start, its condition's day
lies within 14 days of the survey whatever its stage, and ``bench``'s StageFusion clock, 1e6 s + 1e5 s a
stage, is a synthetic one in January 1970), so a stage's date is fixed: the survey date :data:`PLAN_START`
(2026-03-02; the survey is flown at stage 0) plus :data:`STAGE_INTERVAL_DAYS` (28) days a stage.

Georeferencing: the sim's site frame is a local metric frame (ENU about ``GEO_ORIGIN``) that no EPSG code
names, so the file carries an IfcMapConversion with Eastings = Northings = OrthogonalHeight = 0, no rotation
and scale 1, to an IfcProjectedCRS named :data:`SITE_CRS_NAME` ("the site frame"): IFC coordinates are site
metres. ``edgeagent progress`` places a file on that CRS through its map conversion without any
``[progress] ifc_to_site`` (docs/progress.md).
"""

from __future__ import annotations

import datetime
import re
import uuid
from pathlib import Path

from edgeagent.sim.scene import Box, Site

__all__ = ["SITE_CRS_NAME", "PLAN_START", "STAGE_INTERVAL_DAYS", "plan_elements", "stage_date", "write_plan_ifc"]

#: The IfcProjectedCRS name of "the site frame itself" (edgeagent.progress.ifc reads it the same way).
SITE_CRS_NAME = "EDGEAGENT:SITE"
SITE_CRS_DESCRIPTION = "the edgeagent site frame: local metric frame, metres, z up"

#: Stage 0's planned date: the survey date (edgeagent.sim.generate.SURVEY_START; the survey is flown at stage 0).
PLAN_START = datetime.date(2026, 3, 2)
#: Days from one stage's planned date to the next's.
STAGE_INTERVAL_DAYS = 28
#: The work schedule's name.
SCHEDULE_NAME = "edgeagent sim stages"

_GUID_NAMESPACE = uuid.UUID("6f1c3a52-2d7e-4b8e-9a51-3c0e5d2b7a10")

_KINDS = (
    (re.compile(r"^slab(_2)?$"), "IfcSlab", "FLOOR"),
    (re.compile(r"^column2?_\d+_\d+$"), "IfcColumn", "COLUMN"),
    (re.compile(r"^wall_\d+$"), "IfcWall", None),
)


def _kind(box: Box) -> tuple[str, str | None] | None:
    if box.last >= 0:
        return None
    for pattern, ifc_class, predefined in _KINDS:
        if pattern.match(box.label):
            return ifc_class, predefined
    return None


def plan_elements(site: Site) -> list[tuple[int, str, str | None, int]]:
    """``(box index, IFC class, predefined type, storey index)`` of each permanent element of ``site``
    (module docstring); storey 1 is anything standing at or above the second slab's underside."""
    out = []
    storey_z = min((b.lo[2] for b in site.boxes if b.label == "slab_2"), default=float("inf"))
    for i, box in enumerate(site.boxes):
        kind = _kind(box)
        if kind is None:
            continue
        out.append((i, kind[0], kind[1], 1 if box.lo[2] >= storey_z - 1e-6 else 0))
    return out


def stage_date(stage: int) -> datetime.date:
    """The planned date of construction stage ``stage``: :data:`PLAN_START` + ``stage`` x
    :data:`STAGE_INTERVAL_DAYS` days (module docstring; pure)."""
    return PLAN_START + datetime.timedelta(days=STAGE_INTERVAL_DAYS * int(stage))


def _add_schedule(f, site: Site, elements: list, products: list) -> None:
    """The work schedule, one task per stage, each product its stage's task's output (module docstring)."""
    import ifcopenshell.api

    run = ifcopenshell.api.run
    start = datetime.datetime.combine(PLAN_START, datetime.time(0, 0))
    schedule = run("sequence.add_work_schedule", f, name=SCHEDULE_NAME, predefined_type="PLANNED", start_time=start)
    schedule.CreationDate = start.isoformat()  # the api stamps the build's own time: fixed, as the header is
    n_stages = max([len(site.stage_names)] + [site.boxes[i].first + 1 for i, *_ in elements])
    tasks = []
    for k in range(n_stages):
        name = site.stage_names[k] if k < len(site.stage_names) else f"stage {k}"
        task = run("sequence.add_task", f, work_schedule=schedule, name=name, identification=f"stage {k}",
                   predefined_type="CONSTRUCTION")
        task_time = run("sequence.add_task_time", f, task=task)
        run("sequence.edit_task_time", f, task_time=task_time, attributes={
            "ScheduleFinish": datetime.datetime.combine(stage_date(k), datetime.time(17, 0))})
        tasks.append(task)
    for (i, *_), product in zip(elements, products, strict=True):
        run("sequence.assign_product", f, relating_product=product, related_object=tasks[max(site.boxes[i].first, 0)])


def write_plan_ifc(path: Path, site: Site, name: str = "edgeagent sim site") -> int:
    """Write the as-planned IFC4 of ``site`` to ``path`` (module docstring); returns the element count."""
    import ifcopenshell
    import ifcopenshell.api
    import ifcopenshell.guid

    run = ifcopenshell.api.run
    f = ifcopenshell.api.run("project.create_file", version="IFC4")
    project = run("root.create_entity", f, ifc_class="IfcProject", name=name)
    units = [run("unit.add_si_unit", f, unit_type=t) for t in ("LENGTHUNIT", "AREAUNIT", "VOLUMEUNIT")]
    run("unit.assign_unit", f, units=units)  # metres (the api's default is millimetres)
    model = run("context.add_context", f, context_type="Model")
    body = run("context.add_context", f, context_type="Model", context_identifier="Body", target_view="MODEL_VIEW",
               parent=model)
    run("georeference.add_georeferencing", f)
    run("georeference.edit_georeferencing", f,
        projected_crs={"Name": SITE_CRS_NAME, "Description": SITE_CRS_DESCRIPTION},
        coordinate_operation={"Eastings": 0.0, "Northings": 0.0, "OrthogonalHeight": 0.0,
                              "XAxisAbscissa": 1.0, "XAxisOrdinate": 0.0, "Scale": 1.0})
    site_el = run("root.create_entity", f, ifc_class="IfcSite", name="site")
    building = run("root.create_entity", f, ifc_class="IfcBuilding", name="building")
    run("aggregate.assign_object", f, relating_object=project, products=[site_el])
    run("aggregate.assign_object", f, relating_object=site_el, products=[building])
    elements = plan_elements(site)
    storeys = []
    for k in range(max((e[3] for e in elements), default=0) + 1):
        st = run("root.create_entity", f, ifc_class="IfcBuildingStorey", name=f"Level {k}")
        run("aggregate.assign_object", f, relating_object=building, products=[st])
        storeys.append(st)
    origin = f.createIfcAxis2Placement3D(f.createIfcCartesianPoint((0.0, 0.0, 0.0)), None, None)
    up = f.createIfcDirection((0.0, 0.0, 1.0))
    products = []
    for i, ifc_class, predefined, storey in elements:
        box = site.boxes[i]
        (x0, y0, z0), (x1, y1, z1) = box.lo, box.hi
        el = run("root.create_entity", f, ifc_class=ifc_class, name=box.label, predefined_type=predefined)
        # Contained first, placed after: the api's containment re-places an element it finds placed.
        run("spatial.assign_container", f, products=[el], relating_structure=storeys[storey])
        el.Tag = box.label
        # The same label gives the same GlobalId in every generated site (a CSV keyed by it compares across runs).
        el.GlobalId = ifcopenshell.guid.compress(uuid.uuid5(_GUID_NAMESPACE, box.label).hex)
        # An absolute placement at the box's minimum corner (written directly: the same entities in the same
        # order every run).
        el.ObjectPlacement = f.createIfcLocalPlacement(None, f.createIfcAxis2Placement3D(
            f.createIfcCartesianPoint((float(x0), float(y0), float(z0))), None, None))
        # The rectangle's own placement puts its centre at the half extents: the profile spans [0, dx] x [0, dy].
        prof_pos = f.createIfcAxis2Placement2D(f.createIfcCartesianPoint(((x1 - x0) / 2, (y1 - y0) / 2)), None)
        profile = f.createIfcRectangleProfileDef("AREA", None, prof_pos, float(x1 - x0), float(y1 - y0))
        solid = f.createIfcExtrudedAreaSolid(profile, origin, up, float(z1 - z0))
        rep = f.createIfcShapeRepresentation(body, "Body", "SweptSolid", [solid])
        run("geometry.assign_representation", f, product=el, representation=rep)
        pset = run("pset.add_pset", f, product=el, name="Pset_EdgeagentSim")
        run("pset.edit_pset", f, pset=pset, properties={
            "PlannedStage": int(box.first), "PlannedStageName": site.stage_names[box.first]
            if 0 <= box.first < len(site.stage_names) else str(box.first)})
        products.append(el)
    _add_schedule(f, site, elements, products)
    # Byte for byte the same file for the same site: every other GlobalId from its class and order, and a
    # fixed header (IFC wants a time stamp; the build's own time would differ between two runs).
    seen: dict[str, int] = {}
    for ent in sorted(f.by_type("IfcRoot"), key=lambda e: e.id()):
        if ent.is_a("IfcElement"):
            continue
        k = seen[ent.is_a()] = seen.get(ent.is_a(), -1) + 1
        ent.GlobalId = ifcopenshell.guid.compress(uuid.uuid5(_GUID_NAMESPACE, f"{ent.is_a()}#{k}").hex)
    # The api keeps some aggregates as sets (their order can change between runs): write them in entity order.
    for cls, attr in (("IfcUnitAssignment", "Units"), ("IfcRelAggregates", "RelatedObjects"),
                      ("IfcRelContainedInSpatialStructure", "RelatedElements"),
                      ("IfcRelDefinesByProperties", "RelatedObjects"), ("IfcPropertySet", "HasProperties"),
                      ("IfcRelDeclares", "RelatedDefinitions"), ("IfcRelAssignsToControl", "RelatedObjects"),
                      ("IfcRelAssignsToProduct", "RelatedObjects")):
        for ent in f.by_type(cls):
            setattr(ent, attr, sorted(getattr(ent, attr), key=lambda e: e.id()))
    from edgeagent import __version__

    f.header.file_name.name = path.name
    f.header.file_name.time_stamp = "1970-01-01T00:00:00"
    f.header.file_name.author = ("edgeagent sim",)
    f.header.file_name.originating_system = f"edgeagent {__version__}"
    f.header.file_name.authorization = "none"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    f.write(str(tmp))
    tmp.replace(path)
    return len(elements)

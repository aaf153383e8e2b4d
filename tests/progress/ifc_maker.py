"""Tiny IFC4 files for the progress tests, authored with ifcopenshell.api (real files, read back by real
ifcopenshell): boxes as IfcExtrudedAreaSolid rectangles in one storey, optionally georeferenced."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def make_ifc(path: Path, boxes: list[tuple[str, str, tuple, tuple]], *, crs: str | None = "EDGEAGENT:SITE",
             eastings: float = 0.0, northings: float = 0.0, height: float = 0.0, angle_deg: float = 0.0,
             millimetres: bool = False, tasks: list[dict] | None = None) -> Path:
    """Write ``boxes`` = ``[(ifc_class, name, lo, hi)]`` (project coordinates, m) to ``path``; with ``crs``, an
    IfcMapConversion (eastings, northings, height, rotation of the x axis by ``angle_deg``) to an
    IfcProjectedCRS of that name; without, no georeferencing at all. ``millimetres``: the file's length unit
    is the millimetre (its map conversion's Scale 0.001, as the standard asks).

    ``tasks``: a 4D schedule, one IfcWorkSchedule with an IfcTask per dict: ``name``; ``finish`` / ``start``
    (IfcTaskTime ScheduleFinish / ScheduleStart text, written as given; neither: no task time); ``outputs``
    (box names linked by ``sequence.assign_product``), ``inputs`` (by ``sequence.assign_process``);
    ``parent`` (the name of an earlier task to nest it under, instead of the schedule)."""
    import ifcopenshell.api

    run = ifcopenshell.api.run
    f = run("project.create_file", version="IFC4")
    project = run("root.create_entity", f, ifc_class="IfcProject", name="test")
    run("unit.assign_unit", f, units=[run("unit.add_si_unit", f, unit_type="LENGTHUNIT",
                                          prefix="MILLI" if millimetres else None)])
    k = 1000.0 if millimetres else 1.0
    model = run("context.add_context", f, context_type="Model")
    body = run("context.add_context", f, context_type="Model", context_identifier="Body", target_view="MODEL_VIEW",
               parent=model)
    if crs is not None:
        a = np.radians(angle_deg)
        run("georeference.add_georeferencing", f)
        run("georeference.edit_georeferencing", f, projected_crs={"Name": crs},
            coordinate_operation={"Eastings": eastings, "Northings": northings, "OrthogonalHeight": height,
                                  "XAxisAbscissa": float(np.cos(a)), "XAxisOrdinate": float(np.sin(a)), "Scale": 1.0 / k})
    site = run("root.create_entity", f, ifc_class="IfcSite", name="site")
    building = run("root.create_entity", f, ifc_class="IfcBuilding", name="b")
    storey = run("root.create_entity", f, ifc_class="IfcBuildingStorey", name="Level 0")
    run("aggregate.assign_object", f, relating_object=project, products=[site])
    run("aggregate.assign_object", f, relating_object=site, products=[building])
    run("aggregate.assign_object", f, relating_object=building, products=[storey])
    origin = f.createIfcAxis2Placement3D(f.createIfcCartesianPoint((0.0, 0.0, 0.0)), None, None)
    up = f.createIfcDirection((0.0, 0.0, 1.0))
    products = []
    for ifc_class, name, lo, hi in boxes:
        el = run("root.create_entity", f, ifc_class=ifc_class, name=name)
        m = np.eye(4)
        m[:3, 3] = lo
        run("geometry.edit_object_placement", f, product=el, matrix=m, is_si=True)
        dx, dy, dz = (k * float(h - v) for v, h in zip(lo, hi, strict=True))
        prof = f.createIfcRectangleProfileDef("AREA", None, f.createIfcAxis2Placement2D(
            f.createIfcCartesianPoint((dx / 2, dy / 2)), None), dx, dy)
        solid = f.createIfcExtrudedAreaSolid(prof, origin, up, dz)
        run("geometry.assign_representation", f, product=el,
            representation=f.createIfcShapeRepresentation(body, "Body", "SweptSolid", [solid]))
        products.append(el)
    if products:
        run("spatial.assign_container", f, products=products, relating_structure=storey)
    if tasks:
        by_name = {p.Name: p for p in products}
        schedule = run("sequence.add_work_schedule", f, name="test schedule")
        made = {}
        for t in tasks:
            parent = made.get(t.get("parent"))
            task = run("sequence.add_task", f, work_schedule=None if parent else schedule, parent_task=parent,
                       name=t["name"])
            made[t["name"]] = task
            if t.get("finish") or t.get("start"):
                tt = run("sequence.add_task_time", f, task=task)
                tt.ScheduleFinish = t.get("finish")
                tt.ScheduleStart = t.get("start")
            for name in t.get("outputs", ()):
                run("sequence.assign_product", f, relating_product=by_name[name], related_object=task)
            for name in t.get("inputs", ()):
                run("sequence.assign_process", f, relating_process=task, related_object=by_name[name])
    f.write(str(path))
    return path

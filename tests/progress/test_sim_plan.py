"""The simulator's as-planned IFC (``gt/plan.ifc`` of the tiny site) read back by edgeagent.progress.ifc, and held
against a site model fused from the tiny site's own crane frames (their ground-truth depth, back-projected):
the tiny site is at stage 0, so what is planned for stage 1 or 2 is never built."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from edgeagent.progress.ifc import read_ifc
from edgeagent.progress.status import element_statuses
from edgeagent.sim.colmap_text import read_model
from edgeagent.sim.scene import build_site
from edgeagent.sitemodel.model import SiteModel, SiteModelParams


@pytest.fixture(scope="module")
def plan(sim_tiny: Path):
    return read_ifc(sim_tiny / "gt" / "plan.ifc")


def test_the_plan_holds_the_permanent_elements_with_their_boxes_and_stages(sim_tiny: Path, plan):
    import ifcopenshell
    import ifcopenshell.util.element as ue

    meta = json.loads((sim_tiny / "sim.json").read_text())
    boxes = {b.label: b for b in build_site(meta["seed"]).boxes}
    assert plan.placement == "IfcMapConversion" and plan.schema == "IFC4" and not plan.skipped
    assert Counter(e.ifc_class for e in plan.elements) == {"IfcColumn": 78, "IfcSlab": 2, "IfcWall": 6}
    assert Counter(e.storey for e in plan.elements) == {"Level 0": 61, "Level 1": 25}
    names = {e.name for e in plan.elements}
    assert not any(n.startswith(("ground", "column_formwork", "deck_formwork", "mast", "cabin", "stack", "container",
                                 "hoarding", "clutter")) for n in names)
    for e in plan.elements:
        b = boxes[e.name]
        np.testing.assert_allclose(e.vertices.min(0), b.lo, atol=1e-6)
        np.testing.assert_allclose(e.vertices.max(0), b.hi, atol=1e-6)
    f = ifcopenshell.open(str(sim_tiny / "gt" / "plan.ifc"))
    stages = {el.Name: ue.get_psets(el)["Pset_EdgeagentSim"]["PlannedStage"] for el in f.by_type("IfcBuildingElement")}
    assert stages == {n: boxes[n].first for n in names}
    assert "plan.ifc" not in (sim_tiny / "sim.json").read_text()  # sim.json is as it was


def _fused(sim_tiny: Path) -> SiteModel:
    """The tiny site's crane frames' GT depth, every 2nd pixel (about the daemon's 512 x 384 pointmap of a 960 x
    540 frame: at every 4th, 17 cm apart at the jib's range, the 0.5 m opening of a column form gets too few rays
    to see into it), back-projected and fused."""
    meta = json.loads((sim_tiny / "sim.json").read_text())
    model = SiteModel.create(tuple(meta["site"]["aoi"]), SiteModelParams())
    for cam in meta["cameras"]:
        cams, images = read_model(sim_tiny / cam["gt_dir"])
        for im in images:
            depth = np.load(sim_tiny / cam["gt_dir"] / "depth" / f"{Path(im.name).stem}.npy")
            iy, ix = np.mgrid[0:depth.shape[0]:2, 0:depth.shape[1]:2]
            d = depth[iy, ix].astype(np.float64)
            keep = d > 0
            xc = cams[1].backproject(ix[keep] + 0.5, iy[keep] + 0.5, d[keep])
            model.fuse((xc - im.pose.t) @ im.pose.R, -im.pose.R.T @ im.pose.t, 1e9 + 60.0 * im.image_id, cam["name"])
    return model


def test_the_tiny_site_at_stage_0_against_its_plan(sim_tiny: Path, plan):
    meta = json.loads((sim_tiny / "sim.json").read_text())
    assert [s["index"] for s in meta["stages"]] == [0]
    first = {b.label: b.first for b in build_site(meta["seed"]).boxes}
    st = element_statuses(_fused(sim_tiny), plan.elements)
    now = [s for s in st if first[s.name] == 0 and s.status != "unseen"]
    later = [s for s in st if first[s.name] > 0]
    # What stands at stage 0 and was seen is built (a wall seen at a grazing angle may be partly built) ...
    assert len(now) >= 25
    assert sum(s.status == "built" for s in now) >= 0.85 * len(now), [(s.name, s.status) for s in now]
    assert all(s.status in ("built", "partly built") for s in now)
    # ... and nothing planned for a later stage is built; most of it is seen not built.
    assert not any(s.status == "built" for s in later), [(s.name, s.observed_fraction) for s in later if s.status == "built"]
    assert sum(s.status == "not built" for s in later) >= 0.6 * len(later)
    # The column formwork (an open-topped shell) stands where column_5_2 and column_5_4 are planned: its walls
    # fill their faces' voxels, the camera looks into it from above: not built, hollow.
    by_name = {s.name: s for s in st}
    for name in ("column_5_2", "column_5_4"):
        assert by_name[name].status == "not built" and by_name[name].reason == "hollow", by_name[name]


def test_the_plan_is_the_same_bytes_for_the_same_site_and_leaves_out_what_is_taken_away(tmp_path):
    from edgeagent.sim.plan_ifc import plan_elements, write_plan_ifc

    a, b = tmp_path / "a" / "plan.ifc", tmp_path / "b" / "plan.ifc"
    assert write_plan_ifc(a, build_site(0)) == write_plan_ifc(b, build_site(0)) == 86
    assert a.read_bytes() == b.read_bytes()
    # The small-removal site takes wall_2 down at stage 1: not in the plan (what stands at the end).
    removal = build_site(0, removals=True)
    labels = {removal.boxes[i].label for i, *_ in plan_elements(removal)}
    assert "wall_2" not in labels and "wall_1" in labels and len(labels) == 85


def test_the_plan_carries_its_stages_as_a_4d_schedule_that_reads_back_one_date_per_element(sim_tiny: Path, plan):
    import ifcopenshell
    import ifcopenshell.util.sequence as us

    from edgeagent.sim.generate import SURVEY_START
    from edgeagent.sim.plan_ifc import PLAN_START, STAGE_INTERVAL_DAYS, stage_date

    meta = json.loads((sim_tiny / "sim.json").read_text())
    site = build_site(meta["seed"])
    first = {b.label: b.first for b in site.boxes}
    # Every element has exactly its stage's date: the survey date plus 28 days a stage.
    assert PLAN_START.timetuple()[:3] == SURVEY_START[:3] and STAGE_INTERVAL_DAYS == 28
    assert {e.name: plan.planned_dates[e.global_id] for e in plan.elements} == \
        {e.name: stage_date(first[e.name]) for e in plan.elements}
    assert stage_date(2).isoformat() == "2026-04-27"
    # One work schedule, one task per stage named as the stage, each element the output of one task.
    f = ifcopenshell.open(str(sim_tiny / "gt" / "plan.ifc"))
    (ws,) = f.by_type("IfcWorkSchedule")
    tasks = sorted(us.get_work_schedule_tasks(ws), key=lambda t: t.Identification)
    assert [t.Name for t in tasks] == list(site.stage_names)
    assert [t.TaskTime.ScheduleFinish for t in tasks] == [f"{stage_date(k).isoformat()}T17:00:00" for k in range(3)]
    for el in f.by_type("IfcBuildingElement"):
        inputs, outputs = us.get_tasks_for_product(el)
        assert not inputs and len(outputs) == 1 and outputs[0].Identification == f"stage {first[el.Name]}"

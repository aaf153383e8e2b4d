"""The annotated IFC (``edgeagent progress --out``): read back with ifcopenshell, each judged element's
Pset_EdgeagentProgress equals the JSON report's figures; an element without a status gets none; the input
file is left byte for byte as it was."""

from __future__ import annotations

import dataclasses
import json

import ifcopenshell
import ifcopenshell.util.element
import pytest

from edgeagent.cli import main
from edgeagent.progress.annotate import PSET, annotate_ifc, iso_utc
from edgeagent.progress.status import ElementStatus
from tests.progress.test_cli import site  # noqa: F401 - the fixture


def test_the_annotated_copy_carries_the_reports_figures(site, capsys):  # noqa: F811
    root, cfg, ifc = site
    before = ifc.read_bytes()
    out = root / "annotated.ifc"
    assert main(["progress", "--config", str(cfg), "--ifc", str(ifc), "--json", "--out", str(out)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["annotated_ifc"] == str(out)
    assert ifc.read_bytes() == before
    assert not list(root.glob(".annotated.ifc.*"))  # no temp file left behind
    f = ifcopenshell.open(str(out))
    assert len(doc["elements"]) == 5
    for e in doc["elements"]:
        ps = ifcopenshell.util.element.get_psets(f.by_guid(e["global_id"]))[PSET]
        assert ps["Status"] == e["status"]
        obs = -1.0 if e["observed_fraction"] is None else e["observed_fraction"]
        assert ps["ObservedFraction"] == pytest.approx(obs)
        assert ps["SeenFraction"] == pytest.approx(e["seen_fraction"])
        assert ps["LastSeen"] == iso_utc(e["last_seen"])
        assert ps["Cameras"] == ",".join(e["cameras"])
        assert ps["Reason"] == (e["reason"] or "")
    assert {ifcopenshell.util.element.get_psets(f.by_guid(e["global_id"]))[PSET]["Status"]
            for e in doc["elements"]} == {"built", "partly built", "not built", "unseen"}
    # The original carries no such set.
    g = ifcopenshell.open(str(ifc))
    assert all(PSET not in ifcopenshell.util.element.get_psets(p) for p in g.by_type("IfcElement"))


def test_an_element_without_a_status_gets_none_and_reannotating_edits_in_place(site, tmp_path):  # noqa: F811
    _, _, ifc = site
    f = ifcopenshell.open(str(ifc))
    a, b = f.by_type("IfcColumn")[:2]
    st = ElementStatus(a.GlobalId, "IfcColumn", a.Name, "Level 0", "built", 10, 9, 1, 0.9, 1.0, ("top", "crane"),
                       1.7e9, 1.7e9 + 61.0)
    out = annotate_ifc(ifc, tmp_path / "one.ifc", [st])
    g = ifcopenshell.open(str(out))
    ps = ifcopenshell.util.element.get_psets(g.by_guid(a.GlobalId))[PSET]
    assert ps["Status"] == "built" and ps["Cameras"] == "top,crane"
    assert ps["LastSeen"] == iso_utc(1.7e9 + 61.0) and ps["LastSeen"].endswith("Z")
    assert PSET not in ifcopenshell.util.element.get_psets(g.by_guid(b.GlobalId))
    # Annotating the annotated copy again: one set, the new figures.
    st2 = ElementStatus(a.GlobalId, "IfcColumn", a.Name, "Level 0", "not built", 10, 0, 10, 0.0, 1.0, (), None, None)
    out2 = annotate_ifc(out, tmp_path / "two.ifc", [st2])
    h = ifcopenshell.open(str(out2))
    rels = [r for r in h.by_type("IfcPropertySet") if r.Name == PSET]
    assert len(rels) == 1
    ps2 = ifcopenshell.util.element.get_psets(h.by_guid(a.GlobalId))[PSET]
    assert ps2["Status"] == "not built" and ps2["LastSeen"] == "" and ps2["Cameras"] == ""
    assert ps["Reason"] == "" and ps2["Reason"] == ""


def test_the_reason_of_temporary_work_reads_back(site, tmp_path):  # noqa: F811
    """A not-built element whose surface something else occupies carries its reason; annotated again without
    one, the property is emptied (one set still)."""
    _, _, ifc = site
    f = ifcopenshell.open(str(ifc))
    a, b = f.by_type("IfcColumn")[:2]
    sts = [ElementStatus(a.GlobalId, "IfcColumn", a.Name, "Level 0", "not built", 10, 9, 1, 0.9, 1.0, ("top",), 1.7e9,
                         1.7e9, reason="enclosed"),
           ElementStatus(b.GlobalId, "IfcColumn", b.Name, "Level 0", "not built", 12, 8, 4, 0.67, 1.0, ("top",), 1.7e9,
                         1.7e9, reason="low top", top_drop_m=0.22)]
    g = ifcopenshell.open(str(annotate_ifc(ifc, tmp_path / "reasons.ifc", sts)))
    assert [ifcopenshell.util.element.get_psets(g.by_guid(x.GlobalId))[PSET]["Reason"] for x in (a, b)] == [
        "enclosed", "low top"]
    again = annotate_ifc(tmp_path / "reasons.ifc", tmp_path / "again.ifc", [dataclasses.replace(sts[0], reason=None)])
    h = ifcopenshell.open(str(again))
    assert ifcopenshell.util.element.get_psets(h.by_guid(a.GlobalId))[PSET]["Reason"] == ""
    assert ifcopenshell.util.element.get_psets(h.by_guid(b.GlobalId))[PSET]["Reason"] == "low top"  # not re-judged


def test_refuses_to_overwrite_the_input(site):  # noqa: F811
    from edgeagent.errors import ProgressError

    _, _, ifc = site
    with pytest.raises(ProgressError, match="must not overwrite the input IFC"):
        annotate_ifc(ifc, ifc, [])


def test_plan_dates_in_the_annotated_copy(site, capsys):  # noqa: F811
    from tests.progress.ifc_maker import make_ifc
    from tests.progress.test_status import PLAN

    root, cfg, _ = site
    ifc = make_ifc(root / "dated_for_out.ifc", PLAN, tasks=[{"name": "all", "finish": "2026-03-30T17:00:00",
                                                             "outputs": [b[1] for b in PLAN[:4]]}])
    out = root / "dated_annotated.ifc"
    assert main(["progress", "--config", str(cfg), "--ifc", str(ifc), "--json", "--as-of", "2026-04-01",
                 "--out", str(out)]) == 0
    doc = json.loads(capsys.readouterr().out)
    f = ifcopenshell.open(str(out))
    seen = set()
    for e in doc["elements"]:
        ps = ifcopenshell.util.element.get_psets(f.by_guid(e["global_id"]))[PSET]
        assert ps.get("PlannedDate") == e["planned_date"]  # absent when none
        assert ps["BehindPlan"] == {True: True, False: False, None: "UNKNOWN"}[e["behind_plan"]]
        seen.add(ps["BehindPlan"])
        if e["planned_date"]:
            prop = [p for p in f.by_id(ps["id"]).HasProperties if p.Name == "PlannedDate"][0]
            assert prop.NominalValue.is_a("IfcDate")
    assert seen == {True, False, "UNKNOWN"}  # half has no date: UNKNOWN; not_built due: True; built: False
    # Annotated again without dates: the date goes, the verdict becomes UNKNOWN (one set still).
    undated = [ElementStatus(e["global_id"], e["ifc_class"], e["name"], e["storey"], "built", 10, 9, 1, 0.9, 1.0, (),
                             None, None) for e in doc["elements"]]
    g = ifcopenshell.open(str(annotate_ifc(out, root / "undated_annotated.ifc", undated)))
    for e in doc["elements"]:
        ps = ifcopenshell.util.element.get_psets(g.by_guid(e["global_id"]))[PSET]
        assert "PlannedDate" not in ps and ps["BehindPlan"] == "UNKNOWN"
    assert len([r for r in g.by_type("IfcPropertySet") if r.Name == PSET]) == len(doc["elements"])

"""IFC in (edgeagent.progress.ifc): real files written by ifcopenshell, read back and placed in the site frame."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.errors import ProgressError
from edgeagent.progress.ifc import SITE_CRS_NAME, parse_ifc_to_site, read_ifc
from tests.progress.ifc_maker import make_ifc

BOXES = [("IfcColumn", "C1", (0.0, 0.0, 0.0), (0.5, 0.5, 3.0)),
         ("IfcColumn", "C2", (4.0, 0.0, 0.0), (4.5, 0.5, 3.0)),
         ("IfcSlab", "S1", (-1.0, -1.0, 3.0), (6.0, 2.0, 3.3))]


def test_elements_are_read_with_identity_and_storey(tmp_path):
    plan = read_ifc(make_ifc(tmp_path / "a.ifc", BOXES))
    assert [(e.ifc_class, e.name, e.storey) for e in plan.elements] == \
        [("IfcColumn", "C1", "Level 0"), ("IfcColumn", "C2", "Level 0"), ("IfcSlab", "S1", "Level 0")]
    assert len({e.global_id for e in plan.elements}) == 3 and all(len(e.global_id) == 22 for e in plan.elements)
    assert plan.placement == "IfcMapConversion"
    c1 = plan.elements[0]
    np.testing.assert_allclose(c1.vertices.min(0), [0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(c1.vertices.max(0), [0.5, 0.5, 3.0], atol=1e-9)


def test_map_conversion_offset_and_rotation_are_applied(tmp_path):
    # x axis of the project points north-ish: rotated by 90 degrees, then shifted by (100, 200, 5).
    plan = read_ifc(make_ifc(tmp_path / "r.ifc", BOXES[:1], eastings=100.0, northings=200.0, height=5.0, angle_deg=90.0))
    v = plan.elements[0].vertices
    # (x, y) -> (-y, x) + (100, 200): the column's [0, 0.5]^2 footprint lands on x in [99.5, 100], y in [200, 200.5].
    np.testing.assert_allclose(v.min(0), [99.5, 200.0, 5.0], atol=1e-9)
    np.testing.assert_allclose(v.max(0), [100.0, 200.5, 8.0], atol=1e-9)


def test_a_file_in_millimetres_lands_in_metres(tmp_path):
    # The same boxes in a millimetre file, its map conversion's Scale 0.001 (project units -> map metres).
    m = read_ifc(make_ifc(tmp_path / "m.ifc", BOXES, eastings=10.0, angle_deg=30.0))
    mm = read_ifc(make_ifc(tmp_path / "mm.ifc", BOXES, eastings=10.0, angle_deg=30.0, millimetres=True))
    for a, b in zip(m.elements, mm.elements, strict=True):
        np.testing.assert_allclose(b.vertices, a.vertices, atol=1e-6)
    assert np.ptp(mm.elements[0].vertices[:, 2]) == pytest.approx(3.0)


def test_explicit_ifc_to_site_wins_over_the_file(tmp_path):
    m = np.eye(4)
    m[:3, 3] = (10.0, -3.0, 1.0)
    plan = read_ifc(make_ifc(tmp_path / "e.ifc", BOXES[:1], eastings=100.0), ifc_to_site=m)
    assert plan.placement == "ifc_to_site"
    np.testing.assert_allclose(plan.elements[0].vertices.min(0), [10.0, -3.0, 1.0], atol=1e-9)


def test_a_file_without_georeferencing_is_refused_by_name(tmp_path):
    path = make_ifc(tmp_path / "nogeo.ifc", BOXES, crs=None)
    with pytest.raises(ProgressError, match=r"nogeo\.ifc: no IfcMapConversion .* no \[progress\] ifc_to_site"):
        read_ifc(path)
    assert len(read_ifc(path, ifc_to_site=np.eye(4)).elements) == 3  # the same file, placed explicitly


def test_a_map_conversion_to_another_crs_is_not_applied(tmp_path):
    path = make_ifc(tmp_path / "utm.ifc", BOXES, crs="EPSG:25832", eastings=500000.0)
    with pytest.raises(ProgressError, match=r"utm\.ifc: its IfcMapConversion maps to 'EPSG:25832', not to the site"):
        read_ifc(path)


def test_not_ifc_missing_and_empty_files_are_refused(tmp_path):
    (tmp_path / "x.ifc").write_text("solid cube\nendsolid\n")
    with pytest.raises(ProgressError, match=r"x\.ifc: cannot open as IFC"):
        read_ifc(tmp_path / "x.ifc")
    with pytest.raises(ProgressError, match=r"missing\.ifc: IFC file not found"):
        read_ifc(tmp_path / "missing.ifc")
    with pytest.raises(ProgressError, match=r"empty\.ifc: no building elements"):
        read_ifc(make_ifc(tmp_path / "empty.ifc", []))


def test_ifc_to_site_is_validated():
    assert parse_ifc_to_site([]) is None
    with pytest.raises(ProgressError, match="progress.ifc_to_site: expected 16 numbers"):
        parse_ifc_to_site([1.0] * 12)
    bad = np.eye(4)
    bad[3, 0] = 1.0
    with pytest.raises(ProgressError, match="last row must be 0, 0, 0, 1"):
        parse_ifc_to_site(bad.ravel().tolist())
    with pytest.raises(ProgressError, match="singular"):
        parse_ifc_to_site(np.diag([1.0, 0.0, 1.0, 1.0]).ravel().tolist())


def test_the_site_crs_name_is_the_simulators():
    from edgeagent.sim.plan_ifc import SITE_CRS_NAME as SIM_NAME

    assert SITE_CRS_NAME == SIM_NAME

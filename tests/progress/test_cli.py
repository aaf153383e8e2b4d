"""``edgeagent progress`` end to end: a real database holding a saved site model, a real IFC file, the CLI's
table, JSON and CSV, and its refusals (exit 2, the file and the reason on stderr)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from edgeagent.cli import main
from edgeagent.sitemodel.model import SiteModel, SiteModelParams
from edgeagent.sitemodel.persist import save_model
from edgeagent.store import Store
from tests.progress.ifc_maker import make_ifc
from tests.progress.test_status import AOI, PLAN, T0, TOP, _cloud


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    root = tmp_path_factory.mktemp("progress_site")
    model = SiteModel.create(AOI, SiteModelParams(z_max=8.0))
    for i in range(3):
        model.fuse(_cloud(), TOP, T0 + 60.0 * i, "top")
    db = root / "site.db"
    with Store.open(db) as s:
        save_model(s, model)
    cfg = root / "site.toml"
    cfg.write_text(f"[site]\nstate_dir = '{root}'\naoi = [-10.0, -10.0, 10.0, 10.0]\n[storage]\ndatabase = '{db}'\n"
                   "[sitemodel]\nz_max = 8.0\n")
    return root, cfg, make_ifc(root / "plan.ifc", PLAN)


def test_json_and_csv(site, capsys):
    root, cfg, ifc = site
    out = root / "progress.csv"
    assert main(["progress", "--config", str(cfg), "--ifc", str(ifc), "--json", "--csv", str(out)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["model"]["source"] == "stored" and doc["model"]["clouds"] == 3
    assert doc["counts"] == {"built": 2, "partly built": 1, "not built": 1, "unseen": 1}
    by_name = {e["name"]: e for e in doc["elements"]}
    assert [by_name[n]["status"] for n in ("slab", "built", "not_built", "unseen")] == \
        ["built", "built", "not built", "unseen"]
    e = by_name["built"]
    assert set(e) >= {"global_id", "ifc_class", "name", "storey", "status", "observed_fraction", "seen_fraction",
                      "cameras", "first_seen", "last_seen"}
    assert e["ifc_class"] == "IfcColumn" and e["storey"] == "Level 0" and e["cameras"] == ["top"]
    rows = {r["global_id"]: r for r in csv.DictReader(out.open())}
    assert set(rows) == {e["global_id"] for e in doc["elements"]}
    assert rows[e["global_id"]]["status"] == "built" and rows[e["global_id"]]["cameras"] == "top"
    assert rows[by_name["unseen"]["global_id"]]["observed_fraction"] == ""


def test_text_table(site, capsys):
    _, cfg, ifc = site
    assert main(["progress", "--config", str(cfg), "--ifc", str(ifc)]) == 0
    err = capsys.readouterr().err
    assert "5 elements (IfcMapConversion)" in err and "2 built, 1 partly built, 1 not built, 1 unseen" in err
    assert sum("not built" in line for line in err.splitlines()[2:]) == 1


def test_the_config_names_the_ifc_and_places_an_ungeoreferenced_one(site, capsys):
    root, cfg, _ = site
    plain = make_ifc(root / "plain.ifc", PLAN, crs=None)
    shifted = make_ifc(root / "shifted.ifc", [(c, n, tuple(np.add(lo, (1000, 2000, 0))), tuple(np.add(hi, (1000, 2000, 0))))
                                             for c, n, lo, hi in PLAN], crs=None)
    # Without ifc_to_site: refused, by name.
    assert main(["progress", "--config", str(cfg), "--ifc", str(plain)]) == 2
    err = capsys.readouterr().err
    assert "plain.ifc: no IfcMapConversion" in err and "ifc_to_site" in err
    # With it in the config (and the file named there too): placed, the same statuses.
    text = cfg.read_text() + (f"[progress]\nifc = '{shifted}'\n"
                              "ifc_to_site = [1,0,0,-1000, 0,1,0,-2000, 0,0,1,0, 0,0,0,1]\n")
    cfg2 = root / "site2.toml"
    cfg2.write_text(text)
    assert main(["progress", "--config", str(cfg2), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["ifc"]["placement"] == "ifc_to_site"
    assert doc["counts"] == {"built": 2, "partly built": 1, "not built": 1, "unseen": 1}


def test_refusals_exit_2_with_the_reason(site, capsys):
    root, cfg, _ = site
    assert main(["progress", "--config", str(cfg)]) == 2
    assert "no IFC file: give --ifc FILE or set [progress] ifc" in capsys.readouterr().err
    junk = root / "junk.ifc"
    junk.write_text("not an ifc\n")
    assert main(["progress", "--config", str(cfg), "--ifc", str(junk)]) == 2
    assert "junk.ifc: cannot open as IFC" in capsys.readouterr().err
    assert main(["progress", "--config", str(cfg), "--ifc", str(make_ifc(root / "none.ifc", []))]) == 2
    assert "none.ifc: no building elements" in capsys.readouterr().err
    bad = root / "bad.toml"
    bad.write_text(cfg.read_text() + "[progress]\nifc_to_site = [1, 2, 3]\n")
    assert main(["progress", "--config", str(bad), "--ifc", str(junk)]) == 2
    assert "bad.toml" in (err := capsys.readouterr().err) and "progress.ifc_to_site: expected 16 numbers" in err

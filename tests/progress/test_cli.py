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
    assert doc["counts"] == {"built": 2, "partly built": 1, "not built": 1, "unseen": 1, "behind_plan": 0}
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
    assert doc["counts"] == {"built": 2, "partly built": 1, "not built": 1, "unseen": 1, "behind_plan": 0}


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


def _ids(ifc) -> dict[str, str]:
    import ifcopenshell

    return {p.Name: p.GlobalId for p in ifcopenshell.open(str(ifc)).by_type("IfcElement")}


def test_plan_dates_as_of_a_day_with_the_ifc_schedule_and_a_csv_over_it(site, capsys):
    root, cfg, _ = site
    # Everything planned for 2026-03-30 in the IFC's own schedule (one task, every element its output).
    ifc = make_ifc(root / "dated.ifc", PLAN, tasks=[{"name": "all", "finish": "2026-03-30T17:00:00",
                                                     "outputs": [b[1] for b in PLAN]}])
    base = ["progress", "--config", str(cfg), "--ifc", str(ifc), "--json"]
    assert main(base + ["--as-of", "2026-04-01"]) == 0
    doc = json.loads(capsys.readouterr().out)
    by_name = {e["name"]: e for e in doc["elements"]}
    assert {e["planned_date"] for e in doc["elements"]} == {"2026-03-30"}
    # Due: built -> false; not built, partly built -> true; unseen -> null (never a guess).
    assert {n: by_name[n]["behind_plan"] for n in by_name} == {"slab": False, "built": False, "not_built": True,
                                                               "unseen": None, "half": True}
    assert doc["counts"]["behind_plan"] == 2 and doc["counts"]["built"] == 2  # the status counts as they were
    assert doc["schedule"] == {"as_of": "2026-04-01", "csv": None, "dated": 5, "from_ifc": 5, "from_csv": 0,
                               "warnings": []}
    # The day before it is due: nothing is behind.
    assert main(base + ["--as-of", "2026-03-29"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["counts"]["behind_plan"] == 0
    assert {e["name"]: e["behind_plan"] for e in doc["elements"]}["not_built"] is False
    # A CSV moves not_built to May (no longer behind); a GlobalId of no element is a warning, listed.
    ids = _ids(ifc)
    sched = root / "sched.csv"
    sched.write_text(f"GlobalId,planned_date\n{ids['not_built']},2026-05-01\n0000000000000000000000,2026-01-01\n")
    out = root / "dated.csv"
    assert main(base + ["--as-of", "2026-04-01", "--schedule", str(sched), "--csv", str(out)]) == 0
    doc = json.loads(capsys.readouterr().out)
    by_name = {e["name"]: e for e in doc["elements"]}
    assert by_name["not_built"]["planned_date"] == "2026-05-01" and by_name["not_built"]["behind_plan"] is False
    assert doc["counts"]["behind_plan"] == 1
    assert doc["schedule"]["from_csv"] == 1 and doc["schedule"]["csv"] == str(sched)
    assert len(doc["schedule"]["warnings"]) == 1 and "sched.csv:3: GlobalId 0000000000000000000000" in doc["schedule"]["warnings"][0]
    rows = {r["global_id"]: r for r in csv.DictReader(out.open())}
    assert rows[ids["half"]]["planned_date"] == "2026-03-30" and rows[ids["half"]]["behind_plan"] == "true"
    assert rows[ids["slab"]]["behind_plan"] == "false" and rows[ids["unseen"]]["behind_plan"] == ""
    # [progress] schedule names the same CSV; the text table shows the dates and the verdicts.
    cfg2 = root / "sched.toml"
    cfg2.write_text(cfg.read_text() + f"[progress]\nschedule = '{sched}'\n")
    assert main(["progress", "--config", str(cfg2), "--ifc", str(ifc), "--as-of", "2026-04-01"]) == 0
    err = capsys.readouterr().err
    assert "1 behind plan as of 2026-04-01 (5 dated)" in err
    line = [ln for ln in err.splitlines() if ids["half"] in ln][0]
    assert "2026-03-30" in line and " yes " in line
    assert [ln for ln in err.splitlines() if ids["not_built"] in ln][0].count("2026-05-01") == 1
    assert "schedule: " in err and "is not an element of the plan" in err


def test_plan_date_refusals(site, capsys):
    root, cfg, ifc = site
    assert main(["progress", "--config", str(cfg), "--ifc", str(ifc), "--as-of", "tomorrow"]) == 2
    assert "--as-of: expected a date YYYY-MM-DD, got 'tomorrow'" in capsys.readouterr().err
    bad = root / "bad_sched.csv"
    bad.write_text(f"GlobalId,planned_date\n{_ids(ifc)['slab']},30/03/2026\n")
    assert main(["progress", "--config", str(cfg), "--ifc", str(ifc), "--schedule", str(bad)]) == 2
    assert "bad_sched.csv:2: planned_date '30/03/2026'" in capsys.readouterr().err


def test_png(site, capsys):
    from matplotlib.image import imread

    root, cfg, ifc = site
    png = root / "progress.png"
    assert main(["progress", "--config", str(cfg), "--ifc", str(ifc), "--json", "--png", str(png)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["png"] == str(png)
    img = imread(png)
    assert img.shape[0] > 500 and img.shape[1] > 1000
    # Every status of the report is drawn in its colour somewhere.
    from edgeagent.progress.render import STATUS_COLOURS

    rgb = (img[:, :, :3] * 255).reshape(-1, 3)
    for status, n in doc["counts"].items():
        if status in STATUS_COLOURS and n:
            assert np.any(np.all(np.abs(rgb - np.round(np.asarray(STATUS_COLOURS[status]) * 255)) <= 2, axis=1)), status
    assert main(["progress", "--config", str(cfg), "--ifc", str(ifc), "--png", str(png)]) == 0
    assert f"wrote {png}" in capsys.readouterr().err


def test_png_refusals(site, capsys):
    root, cfg, ifc = site
    missing = root / "no_such_folder" / "p.png"
    assert main(["progress", "--config", str(cfg), "--ifc", str(ifc), "--png", str(missing)]) == 2
    assert f"--png {missing}: folder {missing.parent} does not exist" in capsys.readouterr().err
    assert main(["progress", "--config", str(cfg), "--ifc", str(ifc), "--png", str(root)]) == 2
    assert f"--png {root}: is a folder, not a file" in capsys.readouterr().err
    under_file = root / "site.db" / "p.png"
    assert main(["progress", "--config", str(cfg), "--ifc", str(ifc), "--png", str(under_file)]) == 2
    assert f"{root / 'site.db'} is not a folder" in capsys.readouterr().err
    assert not missing.parent.exists()

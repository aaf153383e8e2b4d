"""``edgeagent changes`` on a real database of the tiny box scene: text, JSON, PLY and PNG, bad input."""

from __future__ import annotations

import json
from datetime import UTC

import cv2
import numpy as np
import pytest

from edgeagent.cli import main
from edgeagent.export import read_cloud
from tests.sitemodel.test_persist import _filled_store


@pytest.fixture
def site(tmp_path):
    db = tmp_path / "site.db"
    between = _filled_store(db)
    cfg = tmp_path / "site.toml"
    cfg.write_text(f"[site]\nstate_dir = '{tmp_path}'\naoi = [-10.0, -10.0, 10.0, 10.0]\n"
                   f"[storage]\ndatabase = '{db}'\n")
    return cfg, between


def test_changes_json_reports_the_added_box(site, capsys):
    cfg, between = site
    from datetime import datetime

    iso = datetime.fromtimestamp(between, UTC).isoformat()
    assert main(["changes", "--config", str(cfg), "--since", iso, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    added = [r for r in doc["regions"] if r["kind"] == "added"]
    assert len(added) == 1 and doc["model"]["source"] == "rebuilt" and doc["model"]["clouds"] == 12
    assert abs(added[0]["bbox_max"][2] - 1.5) <= 0.25 + 1e-9


def test_changes_writes_ply_las_and_png(site, tmp_path, capsys):
    cfg, between = site
    from datetime import datetime

    iso = datetime.fromtimestamp(between, UTC).isoformat()
    ply, png = tmp_path / "c.ply", tmp_path / "c.png"
    assert main(["changes", "--config", str(cfg), "--since", iso, "--out", str(ply)]) == 0
    assert "added" in capsys.readouterr().err
    cloud = read_cloud(ply)
    assert len(cloud["xyz"]) > 50 and np.all(cloud["rgb"] == [40, 200, 60])  # all added, green
    las = tmp_path / "c.las"
    assert main(["changes", "--config", str(cfg), "--since", iso, "--out", str(las)]) == 0
    back = read_cloud(las)
    assert len(back["xyz"]) == len(cloud["xyz"])
    assert main(["changes", "--config", str(cfg), "--since", iso, "--out", str(png)]) == 0
    img = cv2.imread(str(png))
    # A printable map (issue 32): white paper, the added voxels drawn in green, no removed (red) ones.
    assert img is not None and img.shape[1] >= 1000 and (img > 245).all(axis=2).mean() > 0.5
    green = (img[..., 1] > 120) & (img[..., 2] < 90) & (img[..., 0] < 90)
    red = (img[..., 2] > 150) & (img[..., 1] < 60) & (img[..., 0] < 60)
    assert green.sum() > 20 and red.sum() == 0


def test_changes_bad_input_names_the_argument(site, capsys):
    cfg, _ = site
    assert main(["changes", "--config", str(cfg), "--since", "last tuesday"]) == 2
    assert "--since 'last tuesday'" in capsys.readouterr().err
    assert main(["changes", "--config", str(cfg), "--out", "x.txt", "--since", "7d"]) == 2
    assert "--out x.txt" in capsys.readouterr().err
    # No survey configured: the default baseline cannot be used.
    assert main(["changes", "--config", str(cfg)]) == 2
    assert "site.reference is not set" in capsys.readouterr().err

"""The dashboard's Changes pane, driven by the Pilot on a real SQLite file whose change regions were written
by the daemon's own code (a live site model over the tiny test scene, refreshed against its survey)."""

from __future__ import annotations

import numpy as np
import pytest
from textual.css.query import NoMatches

from edgeagent.config import load_config
from edgeagent.sitemodel.live import LiveSiteModel, params_from_config
from edgeagent.store import Store
from edgeagent.store.sitemodel import load_change_regions, save_change_regions
from edgeagent.tui.app import DashboardApp
from edgeagent.tui.components import ChangesTable
from edgeagent.tui.format import age, clock_utc
from tests.sitemodel.scene import AOI, BOX, CAM_A, CAM_B, see
from tests.sitemodel.test_persist import _result
from tests.tui.sample_db import NOW, make_sample_db, write_config
from tests.tui.test_app import settle

pytestmark = pytest.mark.anyio
SITEMODEL = "[sitemodel]\nenabled = true\nz_max = 6.0\n"


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"


def _app(tmp_path, *, enabled: bool = True) -> DashboardApp:
    db = tmp_path / "edgeagent.db"
    make_sample_db(db)
    cfg = load_config(write_config(tmp_path, db, aoi=AOI, cameras=SITEMODEL if enabled else ""))
    if enabled:
        with Store.open(db) as s:
            survey = see(CAM_A, []).tolist() + see(CAM_B, []).tolist()
            live = LiveSiteModel.open(s, AOI, params_from_config(cfg.sitemodel), 3600, np.array(survey))
            live._wall = lambda: NOW - 600.0
            for i in range(4):
                for cam, name in ((CAM_A, "crane-north"), (CAM_B, "tower-east")):
                    live.observe(name, _result(cam, see(cam, [BOX], noise_m=0.02, seed=i)), NOW - 900.0 + 2 * i)
            live.close()  # the daemon's last save: the model and its regions
            # A later region elsewhere, found by the next save (newest first in the pane).
            old = [{"kind": r.kind, "voxels": r.voxels, "volume_m3": r.volume_m3, "bbox_min": list(r.bbox_min),
                    "bbox_max": list(r.bbox_max), "cameras": list(r.cameras), "first_seen": r.first_seen,
                    "last_seen": r.last_seen} for r in load_change_regions(s)]
            regions = [*old, {"kind": "removed", "voxels": 40, "volume_m3": 2.5, "bbox_min": [-6.0, -6.0, 0.0],
                              "bbox_max": [-5.0, -4.0, 1.25], "cameras": ["tower-east"], "first_seen": NOW - 3600.0,
                              "last_seen": NOW - 60.0}]
            save_change_regions(s, regions, now=NOW - 60.0)
    return DashboardApp(cfg, clock=lambda: NOW, refresh_s=None)


async def test_changes_pane_lists_the_regions_newest_first(tmp_path):
    app = _app(tmp_path)
    async with app.run_test(size=(140, 40)) as pilot:
        await settle(app, pilot)
        assert not app.query_one("#changes-pane").display and app.query_one("#alarms-pane").display
        await pilot.press("c")  # the bottom pane: the changes instead of the alarms
        await pilot.pause()
        assert app.query_one("#changes-pane").display and not app.query_one("#alarms-pane").display
        assert app.query_one("#changes-pane").region.bottom <= 40 - 2  # above the status line and the key help
        table = app.query_one(ChangesTable)
        assert table.row_count == 2
        kinds = [r.kind for r in table.regions]
        assert kinds == ["removed", "added"]  # found 1 min ago, then 10 min ago
        removed = [str(c) for c in table.get_row_at(0)]
        assert removed[:4] == [clock_utc(NOW - 60.0), age(60.0), "removed", "2.50"]
        assert removed[4] == "-6.0..-5.0 / -6.0..-4.0 / 0.0..1.2" and removed[5] == "tower-east"
        added = [str(c) for c in table.get_row_at(1)]
        assert added[2] == "added" and float(added[3]) > 1.0 and set(added[5].split(", ")) == {"crane-north", "tower-east"}
        x = added[4].split(" / ")[0]
        lo, hi = (float(v) for v in x.split(".."))
        assert abs(lo - BOX[0][0]) <= 0.25 + 1e-6 and abs(hi - BOX[1][0]) <= 0.25 + 1e-6  # the box, within a voxel
        assert "Site changes" in str(app.query_one("#changes-title").content)
        await pilot.press("c")
        await pilot.pause()
        assert app.query_one("#alarms-pane").display and not app.query_one("#changes-pane").display


async def test_no_changes_pane_without_the_site_model(tmp_path):
    app = _app(tmp_path, enabled=False)
    async with app.run_test(size=(140, 40)) as pilot:
        await settle(app, pilot)
        with pytest.raises(NoMatches):
            app.query_one(ChangesTable)
        await pilot.press("c")  # no such key without the site model
        await pilot.pause()
        assert app.query_one("#alarms-pane").display and app.changes == ()

"""The daemon's site model (LiveSiteModel) on a real SQLite file: ok results fused, saved, reloaded at start."""

from __future__ import annotations

import numpy as np

from edgeagent.config import CameraConfig, parse_config
from edgeagent.registration.result import RegistrationResult
from edgeagent.sitemodel.live import LiveSiteModel, params_from_config
from edgeagent.store import Store
from tests.sitemodel.scene import AOI, BOX, CAM_A, see
from tests.sitemodel.test_persist import _result

CFG = parse_config("[site]\naoi = [-10.0, -10.0, 10.0, 10.0]\n[sitemodel]\nenabled = true\nz_max = 6.0\nsave_every_s = 3600\n")


def test_live_model_fuses_ok_results_saves_at_close_and_reloads(tmp_path):
    path = tmp_path / "site.db"
    params = params_from_config(CFG.sitemodel)
    with Store.open(path) as s:
        s.upsert_camera(CameraConfig(name="a", url="rtsp://127.0.0.1/x"))
        live = LiveSiteModel.open(s, AOI, params, CFG.sitemodel.save_every_s)
        assert live.observe("a", _result(CAM_A, see(CAM_A, [BOX])), 1.0) is not None
        rejected = RegistrationResult(status="rejected", method="pnp", reason="too few inliers")
        assert live.observe("a", rejected, 2.0) is None
        live.close()
    with Store.open(path) as s:
        again = LiveSiteModel.open(s, AOI, params, 3600)
    assert again.model.n_clouds == 1 and len(again.model) == len(live.model) > 0
    np.testing.assert_array_equal(again.model.rows()["keys"], live.model.rows()["keys"])


def test_a_bad_cloud_is_logged_not_raised(tmp_path):
    with Store.open(tmp_path / "site.db") as s:
        live = LiveSiteModel.open(s, AOI, params_from_config(CFG.sitemodel), 3600)
        good = _result(CAM_A, see(CAM_A, []))
        m = np.eye(4)
        m[:3, 3] = np.nan  # a camera centre that is not finite: the model refuses it
        bad = RegistrationResult(status="ok", method="pnp", world_from_camera=m, cloud_xyz=good.cloud_xyz,
                                 cloud_rgb=good.cloud_rgb)
        assert live.observe("a", bad, 1.0) is None
        assert live.model.n_clouds == 0
        assert live.observe("a", good, 2.0) is not None and live.model.n_clouds == 1

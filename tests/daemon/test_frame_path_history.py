"""The daemon's frame path keeps each camera's history with the camera's mount and, for a crane, its mast
axis from the config: what the Sim3 alone is held against (docs/registration.md "pnp's checks")."""

from __future__ import annotations

import numpy as np

from edgeagent.config import RegistrationConfig, parse_config
from edgeagent.daemon.frame_path import FramePath
from edgeagent.records import RegistrationResult

CONFIG = """
[[cameras]]
name = "jib"
url = "rtsp://user:secret@127.0.0.1:8554/jib"
mount = "crane"
mast_xy = [24.0, -20.0]
jib_radius_m = 16.0

[[cameras]]
name = "gate"
url = "rtsp://127.0.0.1:8554/gate"
"""


def _ok(centre) -> RegistrationResult:
    wfc = np.eye(4)
    wfc[:3, 3] = centre
    return RegistrationResult(status="ok", method="pnp", world_from_camera=wfc, camera_centre=np.asarray(centre, float),
                              camera_rotation=np.eye(3), extras={"focal_px": 1400.0})


def test_each_cameras_history_has_its_mount_and_mast():
    cfg = parse_config(CONFIG, "site.toml")
    path = FramePath(cfg, None, None)
    jib, gate, other = path.history("jib"), path.history("gate"), path.history("unlisted")
    assert (jib.mount, jib.mast_xy) == ("crane", (24.0, -20.0))
    assert (gate.mount, gate.mast_xy) == ("fixed", ()) and other.mount == "fixed"
    assert path.history("jib") is jib  # one per camera
    reg = RegistrationConfig()
    for angle in (0.0, 0.3, 0.6):
        jib.accept(_ok([24 + 16 * np.cos(angle), -20 + 16 * np.sin(angle), 30.2]))
    # On the slewing circle a quarter turn on: no jump; 0.8 m further out from the mast: refused by the mast's axis.
    assert jib.judge_pose(np.array([24.0, -4.0, 30.2]), np.eye(3), reg) == ""
    assert "off its slewing circle (radius +0.80 m" in jib.judge_pose(np.array([24.0, -3.2, 30.2]), np.eye(3), reg)

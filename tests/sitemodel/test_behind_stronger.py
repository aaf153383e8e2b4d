"""The removed side keeps out of what no camera could see: the depth noise behind a stronger surface (the inside of
a box under its faces) is that surface's, so its carving when the box goes is the box's removal, not one of its
own; a face every camera saw first is kept."""

from __future__ import annotations

import numpy as np

from edgeagent.sitemodel import ChangeParams, SiteModel, SiteModelParams, extract_changes
from edgeagent.sitemodel import changes as C
from tests.sitemodel.scene import AOI, BOX, CAM_A, CAM_B, see


def _box_gone(noise_m: float) -> tuple[SiteModel, float]:
    """Both cameras see the box four times (deep depth noise), then six times without it."""
    model = SiteModel.create(AOI, SiteModelParams(voxel_m=0.25, z_max=6.0))
    t = 0.0
    for boxes, n in (([BOX], 4), ([], 6)):
        for i in range(n):
            for cam, name in ((CAM_A, "a"), (CAM_B, "b")):
                t += 1200.0
                model.fuse(see(cam, boxes, noise_m=noise_m, seed=int(t), size=(240, 180)), cam[0], t, name, seed=i)
        if boxes:
            between = t + 0.5
    return model, between


def _depth_inside(xyz: np.ndarray) -> np.ndarray:
    """How deep (m) each point lies inside the box (negative: outside)."""
    lo, hi = BOX
    return np.minimum(np.min(xyz - lo, axis=1), np.min(hi - xyz, axis=1))


def test_the_noise_inside_a_box_under_its_faces_is_not_removed_but_the_box_is():
    model, between = _box_gone(noise_m=0.3)
    r = model.rows()
    p = ChangeParams()
    base = C.occupied_at(model, between)
    gone = ~(r["logodds"] > 0) & base & (r["free"] > 0)
    centres = model.grid.centres(r["keys"])
    deep = _depth_inside(centres) > 0.4
    # The noise did put voxels inside the box, and they were carved with it ...
    assert (gone & deep).sum() >= 3
    # ... and they lie behind its faces for every camera that hit them (a band of 0.75 m: at these 15 m ranges the
    # default, 0.4 m, reaches no further than the voxels beside a face, which are never taken for another surface).
    wide = ChangeParams(removed_band_m=0.75)
    behind = C._behind_stronger(model, gone, base, wide)
    assert behind[gone & deep].mean() >= 0.9
    # The box's top layer is the first surface every camera saw: nothing hides it.
    top = gone & (np.abs(centres[:, 2] - 1.5) < 1e-6) & (_depth_inside(centres) > -0.1)
    assert top.sum() >= 10 and not behind[top].any()
    ch = extract_changes(model, since=between, params=p)
    removed = [g for g in ch.regions if g.kind == "removed"]
    assert len(removed) == 1
    assert len(ch.removed_xyz) > 10 and not (_depth_inside(ch.removed_xyz) > 0.4).any()


"""A shadow that moved is not a change: the site model's ``changes`` under other light (issue 30, item 5).

The tiny site under conditions (``sim_tiny_conditions``): its frames 3 and 4 share a pose, lit by a low sun
(10.9 deg up) and by a clear day's. A fixed camera sees each light for hours: each frame is registered
(pnp), densified and fused three times over two hours, one light, then a day later the other; ``changes``
since between the two, with the daemon's evidence rules (``sitemodel.min_persist_s``), must report no more
than the same frames of the plain site (one light, the control: its own noise, 25-48 voxels) do: nothing
was built. Real SIFT, pycolmap, plane sweep and site model; the simulator's truth is not read.

Measured (2026-12-24): with "added" judged per (x, y) column the baseline saw, light gave 607 added voxels
(low sun, then clear) and 226 (clear, then low sun) against the control's 25 and 48. Then ``changes`` counted a
voxel as added only where a ray had crossed it by then (:meth:`SiteModel.known_free_at`): control 0 and 14,
clear-then-low-sun 38, low-sun-then-clear 201. Those 201 were the clear frames' edge fattening: depths in the
air beside columns and walls (80 % of the points more than 3 % nearer than the truth lie within 4 px of a true
depth edge), where the low sun's rays had passed. The same light repeats them, so the control does not see
them. With the plane sweep dropping the near side of occluding edges (``densify_edge_band_px = 2`` with
``densify_edge_rule = "drop"``, docs/densify.md "Edges"): **0 and 0**, the control 0 and 0. That rule cost the
weights-free path's added recall 0.831 -> 0.568 on small seed 1, so it is not the default; its case is tested
here. The default (2026-12-24: a 3 px band, dropping only the pixels coloured like the far side) keeps that
recall (0.821) and takes the light voxels from 169 and 58 to **70 and 23** on the tiny site with closed form
boxes, but it also takes the control's noise from 0 and 25 to 0 and 0, so both orders missed the limit. With
the sim's open column forms (the fixture since): 159 and 44 without the rule, 98 and 29 with it, the control 0
and 0 both ways. What was left lay in the band itself: fattening at a slab's edge over soil where a shadow
stripe crosses both sides, so the colours cannot tell the sides apart. Since 2026-12-25 a depth the rule keeps
in the band is a quarter of a point's evidence in the site model (``registration.densify_edge_weight = 0.25``,
the points' weights stored with their cloud), and a voxel only such depths reach is a weak hit, which counts
once a second camera reaches it (fattening is one camera's own; this site has one). Light: **0 and 0**, the
control 0 and 0 (docs/sitemodel.md "Evidence of a rim").
"""

from __future__ import annotations

import cv2
import pytest

from edgeagent.config import Config, SiteConfig, SiteModelConfig
from edgeagent.sitemodel.changes import ChangeParams, extract_changes

DAY = 86_400.0


def _fused(site_dir, reference, order, sweep=None):
    from edgeagent.bench.registration import Site, survey_picker
    from edgeagent.densify.cloud import DenseParams
    from edgeagent.densify.live import Densifier
    from edgeagent.densify.planesweep import SweepParams
    from edgeagent.registration import register_frame
    from edgeagent.sitemodel.model import SiteModel, SiteModelParams
    from edgeagent.survey.bundle import ReferenceBundle

    site = Site(site_dir)
    bundle = ReferenceBundle.load(reference)
    cfg = Config(site=SiteConfig(aoi=site.aoi))
    pick, _ = survey_picker(bundle, cfg)
    dens = Densifier(bundle, DenseParams(sweep=sweep or SweepParams()), aoi=tuple(site.aoi),
                     sight_max_points=cfg.registration.sight_max_points)
    model = SiteModel.create(tuple(site.aoi), SiteModelParams(z_max=12.0))
    for day, idx in enumerate(order):
        f = site.frames[idx]
        rgb = cv2.cvtColor(cv2.imread(str(f["file"])), cv2.COLOR_BGR2RGB)
        res = register_frame(rgb, bundle, pick(rgb, f), cfg)
        assert res.ok, (idx, res.reason)
        for hour in range(3):  # the same light for two hours
            t = day * DAY + hour * 3600.0
            dense = dens.densify("jib", rgb, res, now=t)
            # As the daemon fuses it: with the depths beyond the AOI (sight points) as free-space evidence.
            assert dense.sight_xyz is not None
            model.fuse(dense.cloud_xyz, dense.camera_centre, t, "jib", dense.cloud_weight, sight=dense.sight_xyz)
    params = ChangeParams(min_persist_s=SiteModelConfig().min_persist_s)
    return extract_changes(model, since=DAY - 1800.0, params=params)


def _voxels(ch) -> int:
    return len(ch.added_xyz) + len(ch.removed_xyz)


@pytest.mark.parametrize(("order", "edge"), [
    pytest.param((3, 4), None, id="low-sun-then-clear"),
    pytest.param((4, 3), None, id="clear-then-low-sun"),
    pytest.param((3, 4), (2, "drop"), id="low-sun-then-clear-edge-band"),
])
def test_a_shadow_that_moved_is_not_a_change(sim_tiny_conditions, sim_tiny, reference_tiny, order, edge):
    from edgeagent.densify.planesweep import SweepParams

    sweep = SweepParams() if edge is None else SweepParams(edge_band_px=edge[0], edge_rule=edge[1])
    plain = _fused(sim_tiny, reference_tiny, order, sweep)
    lit = _fused(sim_tiny_conditions, reference_tiny, order, sweep)
    # Light may cost no more than the control's own noise (twice it, and 20 voxels: 0.3 m^3 at 0.25 m).
    assert _voxels(lit) <= 2 * _voxels(plain) + 20, (_voxels(lit), _voxels(plain),
                                                    [(r.kind, r.voxels) for r in lit.regions][:8])

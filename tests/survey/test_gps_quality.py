"""GPS quality checks (edgeagent.survey.gps_quality) on hand-made flights."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.survey.gps_quality import altitude_drift, check_steps, classify_fixes, parse_std


def _flight():
    n = 20
    truth = np.column_stack([np.arange(n) * 10.0, 5.0 * np.sin(np.arange(n)), np.full(n, 50.0)])
    names = [f"img_{k:02d}.jpg" for k in range(n)]
    rng = np.random.default_rng(1)
    gps = truth + rng.normal(0, [0.5, 0.5, 1.0], truth.shape)
    gps[7:10, :2] += [18.0, 21.0]  # a jump stretch of three photos
    gps[14] = gps[13]  # a stale fix
    model = truth / 4.0 + 100.0  # another scale and origin: check_steps needs no fit
    return names, truth, gps, model


def test_steps_find_the_stale_fix_and_the_jump_into_and_out_of_the_stretch():
    names, truth, gps, model = _flight()
    st = check_steps(names, gps, model, 2.0)
    assert st.scale == pytest.approx(4.0, rel=0.05)
    assert st.stale == {"img_14.jpg": "img_13.jpg"}
    assert st.jump_steps == [7, 10]
    assert st.median_step_m == pytest.approx(10.0, abs=3.0)


def test_classify_names_every_bad_fix_and_no_good_one():
    names, truth, gps, model = _flight()
    st = check_steps(names, gps, model, 2.0)
    inl, why = classify_fixes(names, gps, truth, (2.0, 5.0), st)
    assert sorted(why) == ["img_07.jpg", "img_08.jpg", "img_09.jpg", "img_14.jpg"]
    assert why["img_14.jpg"].startswith("stale fix: the same GPS position as img_13.jpg")
    assert why["img_07.jpg"].startswith("jump: GPS step") and "img_06.jpg and img_07.jpg" in why["img_07.jpg"]
    assert why["img_09.jpg"].startswith("jump:") and "img_09.jpg and img_10.jpg" in why["img_09.jpg"]
    assert why["img_08.jpg"].startswith("jump:")
    assert inl.sum() == 16 and not inl[[7, 8, 9, 14]].any()


def test_a_lone_outlier_is_a_disagreement_and_drift_is_measured():
    names, truth, gps, model = _flight()
    gps = truth.copy()
    gps[3, 1] += 10.0  # sideways: the step lengths barely change, the residual does
    gps[:, 2] += np.linspace(0, 6.0, len(gps))
    st = check_steps(names, gps, model, 2.0)
    inl, why = classify_fixes(names, gps, truth, (2.0, 5.0), st)
    assert list(why) == ["img_03.jpg"] and why["img_03.jpg"].startswith("disagrees with the reconstruction")
    assert altitude_drift(gps, truth, inl) == pytest.approx(6.0, abs=1e-6)


def test_parse_std():
    assert parse_std("2,5") == (2.0, 5.0) and parse_std("1.5") == (1.5, 1.5)
    for bad in ("a,b", "1,2,3", "0,1"):
        with pytest.raises(ValueError):
            parse_std(bad)

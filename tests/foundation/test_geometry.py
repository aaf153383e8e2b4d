"""Pure geometry against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.geometry import (
    apply_transform,
    invert_transform,
    kabsch,
    rotation_angle_deg,
    rotation_from_axis_angle,
    sim3_matrix,
    sim3_parts,
    umeyama,
    yaw_pitch_roll_deg,
)


def test_umeyama_recovers_known_sim3():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(40, 3)) * 5
    r = rotation_from_axis_angle([0.3, -1, 0.4], 1.1)
    m = sim3_matrix(3.7, r, [10.0, -4.0, 2.5])
    got = umeyama(src, apply_transform(m, src))
    assert np.allclose(got, m, atol=1e-9)
    s, r_got, t = sim3_parts(got)
    assert s == pytest.approx(3.7) and np.allclose(r_got, r) and np.allclose(t, [10, -4, 2.5])


def test_kabsch_has_unit_scale_and_handles_reflection_case():
    rng = np.random.default_rng(2)
    src = rng.normal(size=(10, 3))
    r = rotation_from_axis_angle([0, 0, 1], np.pi / 2)
    got = kabsch(src, src @ r.T * 2.0)  # scaled target: kabsch must still return a rotation
    s, r_got, _ = sim3_parts(got)
    assert s == pytest.approx(1.0) and np.linalg.det(r_got) == pytest.approx(1.0)
    assert rotation_angle_deg(r_got, r) < 1e-6


def test_umeyama_rejects_degenerate_input():
    line = np.outer(np.arange(5.0), [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="degenerate"):
        umeyama(line, line + 1)
    with pytest.raises(ValueError, match="at least 3"):
        umeyama(np.zeros((2, 3)), np.zeros((2, 3)))


def test_invert_transform_and_float32_points():
    m = sim3_matrix(0.5, rotation_from_axis_angle([1, 1, 0], 0.3), [1, 2, 3])
    assert np.allclose(invert_transform(m) @ m, np.eye(4))
    pts = np.ones((4, 3), np.float32)
    assert apply_transform(m, pts).dtype == np.float32


def test_rotation_angle_and_heading():
    assert rotation_angle_deg(rotation_from_axis_angle([0, 0, 1], np.radians(30))) == pytest.approx(30)
    # An OpenCV camera looking along +y (north), tilted 20 degrees down, level.
    yaw0 = np.radians(90)
    fwd = np.array([np.cos(yaw0), np.sin(yaw0), 0.0])
    right = np.cross(fwd, [0, 0, 1.0])
    down = np.cross(fwd, right)
    level = np.stack([right, down, fwd], axis=1)
    tilt = rotation_from_axis_angle(right, np.radians(-20))
    yaw, pitch, roll = yaw_pitch_roll_deg(tilt @ level)
    assert yaw == pytest.approx(90) and pitch == pytest.approx(-20) and roll == pytest.approx(0, abs=1e-9)
    rolled = level @ rotation_from_axis_angle([0, 0, 1], np.radians(10))
    assert abs(yaw_pitch_roll_deg(rolled)[2]) == pytest.approx(10)

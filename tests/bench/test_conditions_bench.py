"""bench conditions: the per-condition rows (pure summary of per-frame records)."""

from __future__ import annotations

import pytest

from edgeagent.bench.conditions import ROW_KEYS, summarise


def _f(cond, status="ok", c=0.0, r=0.0, reason=""):
    rec = {"condition": cond, "status": status, "reason": reason}
    if status == "ok":
        rec.update(centre_err_m=c, rot_err_deg=r)
    return rec


def test_rows_count_bands_and_wrong_poses():
    rows = summarise([
        _f("clear", c=0.01, r=0.1), _f("clear", c=0.2, r=1.0), _f("clear", c=0.4, r=4.0), _f("clear", c=3.0, r=0.2),
        _f("night-dark", "rejected", reason="too dark: sensor noise 70.1 grey levels (> 22.2 ...)"),
        _f("night-dark", "rejected", reason="too few 2D-3D pairs: 3 (...); low-contrast frame (fog/haze?): 0.1 %"),
    ])
    assert list(rows) == ["clear", "night-dark"]
    clear = rows["clear"]
    assert set(ROW_KEYS) <= set(clear)
    assert (clear["frames"], clear["ok"]) == (4, 4)
    assert (clear["within_5cm_0.5deg"], clear["within_25cm_2deg"], clear["within_50cm_5deg"]) == (1, 2, 3)
    assert clear["wrong_ok"] == 2  # 4 deg off, and 3 m off
    assert clear["centre_err_median_m"] == pytest.approx(0.3)
    assert clear["rot_err_median_deg"] == pytest.approx(0.6)
    dark = rows["night-dark"]
    assert (dark["frames"], dark["ok"], dark["wrong_ok"]) == (2, 0, 0)
    assert dark["centre_err_median_m"] is None
    assert dark["rejected"] == {"too dark": 1, "too few 2D-3D pairs (low-contrast frame)": 1}

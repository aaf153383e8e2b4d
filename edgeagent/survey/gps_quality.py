"""Quality of a survey's GPS fixes: checks of the fixes alone and against the reconstruction.

Pure functions (numpy in, numpy out); positions are site metres (local ENU or UTM minus an origin),
photos in capture order (file-name order). What the checks look for is what consumer drone GNSS does
wrong (docs/sim.md, "Survey GPS error"): a *stale* fix (the position tag not refreshed: the same
position as an earlier photo while the camera moved), a *jump* (a stretch displaced by multipath or a
re-acquisition: the GPS step between consecutive photos disagrees with the reconstruction's), and a
steady *altitude drift* (barometric height). A photo whose fix is more than :data:`GATE` standard
deviations from the fitted reconstruction is rejected whatever the cause; the reason names the cause
where the sequence shows one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = ["DEFAULT_GPS_STD", "GATE", "StepCheck", "check_steps", "classify_fixes", "altitude_drift", "parse_std"]

#: 1-sigma of a consumer drone's GPS fix relative to the flight's own frame, horizontal and vertical
#: metres (docs/survey.md: single-frequency GNSS without RTK; height 2-3x worse than position).
DEFAULT_GPS_STD = (2.0, 5.0)
#: Rejection gate on the normalised residual sqrt(h^2 / sxy^2 + v^2 / sz^2): the 99.9 % point of a
#: chi-square with 3 degrees of freedom (sqrt(16.27)): one good fix in a thousand is rejected.
GATE = 4.03
#: Two fixes closer than this (metres) are the same fix.
SAME_FIX_M = 1e-3
#: A repeated fix counts as stale when the reconstruction moved more than this (metres) between them.
STALE_MOVED_M = 1.0


def parse_std(text: str) -> tuple[float, float]:
    """``"XY,Z"`` or ``"S"`` (metres, > 0) -> (horizontal, vertical) 1-sigma. ValueError when malformed."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"{text!r}: expected XY,Z in metres, e.g. 2,5") from None
    if len(vals) == 1:
        vals = vals * 2
    if len(vals) != 2 or min(vals) <= 0:
        raise ValueError(f"{text!r}: expected two positive numbers XY,Z in metres")
    return vals[0], vals[1]


@dataclass(frozen=True)
class StepCheck:
    """The GPS fixes checked against each other and against the reconstruction's camera centres.

    ``scale`` metres per model unit (median ratio of GPS to model steps); ``steps`` one row per
    consecutive pair (i-1, i): (GPS step m, model step m scaled); ``stale`` {photo: earlier photo with the
    same fix}; ``jump_steps`` indices i whose step disagrees by more than the gate.
    """

    scale: float
    steps: np.ndarray
    stale: dict[str, str] = field(default_factory=dict)
    jump_steps: list[int] = field(default_factory=list)

    @property
    def median_step_m(self) -> float:
        return float(np.median(self.steps[:, 0])) if len(self.steps) else 0.0


def check_steps(names: Sequence[str], gps: np.ndarray, model: np.ndarray, std_xy: float) -> StepCheck:
    """Step consistency of consecutive fixes and repeated fixes, before any fit.

    ``gps`` (N,3) site metres and ``model`` (N,3) model units, rows in capture order. A step i is a jump
    step when the GPS and the (scaled) model step lengths differ by more than ``GATE * sqrt(2) * std_xy``
    (two fixes' errors). Rotation-free, so it needs no georeference yet.
    """
    gps = np.asarray(gps, dtype=np.float64)
    model = np.asarray(model, dtype=np.float64)
    g = np.linalg.norm(np.diff(gps, axis=0), axis=1)
    m = np.linalg.norm(np.diff(model, axis=0), axis=1)
    ok = (m > 1e-9) & (g > SAME_FIX_M)
    scale = float(np.median(g[ok] / m[ok])) if ok.any() else 1.0
    steps = np.column_stack([g, m * scale]) if len(g) else np.zeros((0, 2))
    stale: dict[str, str] = {}
    for i in range(1, len(gps)):
        d = np.linalg.norm(gps[:i] - gps[i], axis=1)
        j = np.flatnonzero(d < SAME_FIX_M)
        if len(j):
            k = int(j[-1])
            if scale * np.linalg.norm(model[i] - model[k]) > STALE_MOVED_M:
                stale[names[i]] = names[k]
    gate = GATE * np.sqrt(2.0) * std_xy
    jumps = [i + 1 for i in range(len(g)) if abs(g[i] - steps[i, 1]) > gate and names[i + 1] not in stale]
    return StepCheck(scale=scale, steps=steps, stale=stale, jump_steps=jumps)


def classify_fixes(
    names: Sequence[str], gps: np.ndarray, fitted: np.ndarray, std: tuple[float, float] | np.ndarray,
    steps: StepCheck,
) -> tuple[np.ndarray, dict[str, str]]:
    """Which fixes support the georeference, and why each other one does not.

    ``gps`` (N,3) the fixes and ``fitted`` (N,3) the camera centres in the site frame (metres), rows in
    capture order; ``std`` (horizontal, vertical) 1-sigma metres, or (N,2) per fix. Rejected: a stale fix, and any fix whose normalised residual exceeds :data:`GATE`.
    Returns ``(inlier mask, {rejected photo: reason})``.
    """
    gps = np.asarray(gps, dtype=np.float64)
    fitted = np.asarray(fitted, dtype=np.float64)
    r = gps - fitted
    h, v = np.hypot(r[:, 0], r[:, 1]), r[:, 2]
    sd = np.broadcast_to(np.asarray(std, dtype=np.float64), (len(gps), 2))
    norm = np.sqrt((h / sd[:, 0]) ** 2 + (v / sd[:, 1]) ** 2)
    bad = (norm > GATE) | np.array([n in steps.stale for n in names], dtype=bool)
    reasons: dict[str, str] = {}
    for i, n in enumerate(names):
        off = f"{h[i]:.1f} m off horizontally, {v[i]:+.1f} m vertically"
        if n in steps.stale:
            k = list(names).index(steps.stale[n])
            moved = float(np.linalg.norm(fitted[i] - fitted[k]))
            reasons[n] = f"stale fix: the same GPS position as {steps.stale[n]} while the reconstruction moved {moved:.1f} m"
        elif bad[i]:
            j = _jump_of_run(i, bad, steps.jump_steps)
            if j is not None:
                g, m = steps.steps[j - 1]
                reasons[n] = (f"jump: GPS step {g:.1f} m between {names[j - 1]} and {names[j]} where the reconstruction "
                              f"moved {m:.1f} m; {off}")
            else:
                reasons[n] = f"disagrees with the reconstruction: {off} (gate {GATE:g} sigma of {sd[i, 0]:g},{sd[i, 1]:g} m)"
    inl = np.array([n not in reasons for n in names], dtype=bool)
    return inl, reasons


def _jump_of_run(i: int, bad: np.ndarray, jump_steps: Sequence[int]) -> int | None:
    """The jump step into (``j <= i``) or out of (``j > i``) the run of rejected photos holding ``i``."""
    lo = i
    while lo > 0 and bad[lo - 1]:
        lo -= 1
    hi = i
    while hi + 1 < len(bad) and bad[hi + 1]:
        hi += 1
    inside = [j for j in jump_steps if lo <= j <= hi + 1]
    return min(inside, key=lambda j: abs(j - i)) if inside else None


def altitude_drift(gps: np.ndarray, fitted: np.ndarray, inliers: np.ndarray) -> float:
    """Steady vertical drift of the fixes against the reconstruction over the flight (metres, last photo
    minus first): the least-squares slope of the inliers' vertical residuals over the capture index.

    A similarity fit absorbs part of such a drift as a tilt, so this is a lower bound of the real one.
    """
    idx = np.flatnonzero(inliers)
    if len(idx) < 3:
        return 0.0
    v = (np.asarray(gps) - np.asarray(fitted))[idx, 2]
    slope = np.polyfit(idx.astype(np.float64), v, 1)[0]
    return float(slope * (len(inliers) - 1))

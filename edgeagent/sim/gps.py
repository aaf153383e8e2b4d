"""The survey photos' GPS error: what a consumer drone's single-frequency GNSS writes into EXIF.

Pure functions (numpy in, numpy out). :func:`gps_errors` turns the GT camera centres (site frame,
metres, in flight order) into the positions the EXIF gets, and says which photos carry a *fault*
(a jump or a stale fix) rather than ordinary noise. The model and the reasons for its defaults are in
docs/sim.md ("Survey GPS error").

Components, per photo ``i`` taken at ``t_i = i * interval_s``:

* a common offset of the whole flight (``bias_xy``, ``bias_z`` 1-sigma per axis): the slowly varying
  satellite-orbit, clock and atmosphere errors of an uncorrected fix, constant over a short flight;
* a first-order Gauss-Markov wander (``wander_xy``, ``wander_z`` 1-sigma, correlation time ``tau_s``);
* white noise per fix (``noise_xy``, ``noise_z``);
* a steady vertical drift (``drift_z_m_per_min``): barometric altitude drifting with the weather;
* ``jumps`` stretches of ``jump_len`` photos displaced by ``jump_m`` (min, max) metres horizontally
  (multipath or a re-acquisition), and ``stale`` photos whose fix repeats the previous photo's
  (the position tag not refreshed).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["GpsErrorModel", "EXACT", "CONSUMER", "gps_errors", "parse_gps_error"]


@dataclass(frozen=True)
class GpsErrorModel:
    """Parameters of the survey GPS error (metres, seconds); see the module docstring."""

    bias_xy: float = 1.5
    bias_z: float = 3.0
    wander_xy: float = 1.0
    wander_z: float = 1.5
    tau_s: float = 120.0
    noise_xy: float = 0.3
    noise_z: float = 0.5
    drift_z_m_per_min: float = 0.1
    interval_s: float = 2.0
    jumps: int = 1
    jump_len: int = 2
    jump_m: tuple[float, float] = (15.0, 40.0)
    stale: int = 1

    @property
    def exact(self) -> bool:
        return self == EXACT

    def todict(self) -> dict:
        return asdict(self)


#: No error at all: the EXIF holds the GT centres (tests that need an exact georeference opt in).
EXACT = GpsErrorModel(0.0, 0.0, 0.0, 0.0, 120.0, 0.0, 0.0, 0.0, 2.0, 0, 2, (15.0, 40.0), 0)
#: The default: a consumer drone without RTK (docs/sim.md).
CONSUMER = GpsErrorModel()


def parse_gps_error(text: str) -> GpsErrorModel:
    """``exact``, ``consumer`` or ``consumer,key=value,...`` (keys of :class:`GpsErrorModel`;
    ``jump_m=15:40``) -> the model. Raises ValueError naming the bad key or value."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if not parts:
        raise ValueError("empty GPS error model")
    base = {"exact": EXACT, "consumer": CONSUMER}.get(parts[0])
    if base is None:
        raise ValueError(f"GPS error model {parts[0]!r}: expected exact or consumer[,key=value...]")
    fields = base.todict()
    for p in parts[1:]:
        key, _, value = p.partition("=")
        if key not in fields:
            raise ValueError(f"GPS error key {key!r}: expected one of {', '.join(fields)}")
        try:
            if key == "jump_m":
                lo, _, hi = value.partition(":")
                fields[key] = (float(lo), float(hi or lo))
            elif key in ("jumps", "jump_len", "stale"):
                fields[key] = int(value)
            else:
                fields[key] = float(value)
        except ValueError:
            raise ValueError(f"GPS error {key}={value!r}: not a number") from None
    return GpsErrorModel(**fields)


def _gauss_markov(rng: np.random.Generator, t: np.ndarray, sigma: float, tau: float, dims: int) -> np.ndarray:
    """Stationary first-order Gauss-Markov process (N, dims), 1-sigma ``sigma``, correlation time ``tau``."""
    out = np.zeros((len(t), dims))
    if sigma <= 0 or not len(t):
        return out
    out[0] = rng.normal(0.0, sigma, dims)
    for i in range(1, len(t)):
        phi = np.exp(-(t[i] - t[i - 1]) / tau)
        out[i] = phi * out[i - 1] + rng.normal(0.0, sigma * np.sqrt(1 - phi**2), dims)
    return out


def gps_errors(centres: np.ndarray, model: GpsErrorModel, rng: np.random.Generator) -> tuple[np.ndarray, list[str]]:
    """The EXIF positions of photos at ``centres`` (N,3 site metres, flight order) under ``model``.

    Returns ``(positions (N,3) site metres, fault per photo)``: ``""`` for ordinary noise, ``"jump"``
    for a photo inside a jump stretch, ``"stale"`` for a photo that repeats the previous photo's fix.
    Faults never overlap and never touch the first photo.
    """
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    n = len(c)
    t = np.arange(n) * model.interval_s
    err = np.zeros((n, 3))
    err[:, :2] += rng.normal(0.0, model.bias_xy, 2)
    err[:, 2] += rng.normal(0.0, model.bias_z)
    err[:, :2] += _gauss_markov(rng, t, model.wander_xy, model.tau_s, 2)
    err[:, 2] += _gauss_markov(rng, t, model.wander_z, model.tau_s, 1)[:, 0]
    err[:, :2] += rng.normal(0.0, model.noise_xy, (n, 2))
    err[:, 2] += rng.normal(0.0, model.noise_z, n)
    err[:, 2] += model.drift_z_m_per_min * t / 60.0
    pos = c + err
    faults = [""] * n
    # Fault positions: stretches placed at random among photos 1..n-1, separated by a clean photo.
    free = np.ones(n, bool)
    free[0] = False

    def place(length: int) -> int | None:
        starts = [s for s in range(1, n - length + 1) if free[max(0, s - 1) : s + length + 1].all()]
        if not starts:
            return None
        s = int(rng.choice(starts))
        free[s : s + length] = False
        return s

    for _ in range(model.jumps):
        s = place(model.jump_len)
        if s is None:
            break
        mag = rng.uniform(*model.jump_m)
        ang = rng.uniform(0, 2 * np.pi)
        pos[s : s + model.jump_len, :2] += mag * np.array([np.cos(ang), np.sin(ang)])
        for k in range(s, s + model.jump_len):
            faults[k] = "jump"
    for _ in range(model.stale):
        s = place(1)
        if s is None:
            break
        pos[s] = pos[s - 1]
        faults[s] = "stale"
    return pos, faults

"""Time of day, weather, camera response and lenses of the live frames (``sim generate --conditions``).

Pure functions and records (numpy in, numpy out; the ffmpeg round trip of the sub-stream is the one I/O
edge, :func:`substream`). Every parameter is taken from a published source or a device's datasheet
convention, listed in docs/sim.md ("Conditions"); none was fitted to a benchmark figure. Nothing here
reaches a registration method: the condition of a frame is ground truth, recorded in ``sim.json`` and the
camera's ``gt/conditions.json``.

Units: illuminance in lux; a rendered radiance value is albedo x illuminance (lux) of the surface point, as
a white Lambertian surface under illuminance E reflects the luminance E / pi; angles in degrees; the sun's
site-frame direction is a unit vector (x east, y north, z up) towards the sun.
"""

from __future__ import annotations

import math
import subprocess
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime, timedelta, timezone

import cv2
import numpy as np

__all__ = [
    "CONDITIONS", "LENSES", "FrameCondition", "Lamp", "parse_conditions", "solar_position", "sun_vector",
    "daylight", "twilight_illuminance", "plan_conditions", "wide_lens", "fog_transmission", "apply_fog",
    "auto_exposure", "sensor_response", "expose", "substream", "FLOODLIGHTS", "SENSOR",
]

#: Condition names, in the order ``--conditions all`` cycles through them.
CONDITIONS = ("clear", "low-sun", "overcast", "dusk", "night", "night-dark", "fog", "substream")
#: ``--lens`` choices.
LENSES = ("pinhole", "wide")

#: The site's civil time zone: China Standard Time (UTC+8) at GEO_ORIGIN (Shanghai).
UTC_OFFSET_H = 8.0
#: The first day of the live frames (the survey's date, sim.generate.SURVEY_START) and how many days
#: they spread over.
FIRST_DAY = (2026, 3, 2)
DAYS = 14


def parse_conditions(spec: str) -> list[str]:
    """``"all"`` or a comma list of names from :data:`CONDITIONS` -> the names (ValueError naming a bad one)."""
    if spec.strip() == "all":
        return list(CONDITIONS)
    names = [s.strip() for s in spec.split(",") if s.strip()]
    bad = [n for n in names if n not in CONDITIONS]
    if bad or not names:
        raise ValueError(f"unknown condition {', '.join(bad) or spec!r}; expected 'all' or a comma list of "
                         f"{', '.join(CONDITIONS)}")
    return list(dict.fromkeys(names))


# ------------------------------------------------------------------------------------------------ the sun


def solar_position(lat_deg: float, lon_deg: float, when_utc: datetime) -> tuple[float, float]:
    """Sun azimuth (degrees clockwise from north) and elevation (degrees, no refraction) at a place and a
    UTC time: NOAA's "General Solar Position Calculations" (Spencer's 1971 Fourier series for the equation
    of time and the declination; about 0.1 deg from the full ephemeris away from the horizon)."""
    when_utc = when_utc.astimezone(UTC)
    doy = when_utc.timetuple().tm_yday
    hour = when_utc.hour + when_utc.minute / 60.0 + when_utc.second / 3600.0
    g = 2.0 * math.pi / 365.0 * (doy - 1 + (hour - 12.0) / 24.0)
    eqtime = 229.18 * (0.000075 + 0.001868 * math.cos(g) - 0.032077 * math.sin(g)
                       - 0.014615 * math.cos(2 * g) - 0.040849 * math.sin(2 * g))  # minutes
    decl = (0.006918 - 0.399912 * math.cos(g) + 0.070257 * math.sin(g) - 0.006758 * math.cos(2 * g)
            + 0.000907 * math.sin(2 * g) - 0.002697 * math.cos(3 * g) + 0.00148 * math.sin(3 * g))  # rad
    true_solar_min = hour * 60.0 + eqtime + 4.0 * lon_deg  # UTC clock, so no zone offset
    ha = math.radians(true_solar_min / 4.0 - 180.0)
    lat = math.radians(lat_deg)
    cos_zen = math.sin(lat) * math.sin(decl) + math.cos(lat) * math.cos(decl) * math.cos(ha)
    el = 90.0 - math.degrees(math.acos(max(-1.0, min(1.0, cos_zen))))
    az = math.degrees(math.atan2(math.sin(ha), math.cos(ha) * math.sin(lat) - math.tan(decl) * math.cos(lat))) + 180.0
    return az % 360.0, el


def sun_vector(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Unit vector towards the sun in the site frame (x east, y north, z up) from a compass azimuth."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    return np.array([math.cos(el) * math.sin(az), math.cos(el) * math.cos(az), math.sin(el)])


#: IES daylight availability model (IES RP-21, "Calculation of Daylight Availability"; IESNA Lighting
#: Handbook): extraterrestrial solar illuminance, clear-sky extinction coefficient of the direct beam, and
#: the horizontal sky illuminance E = A + B sin(h)^C (klux) of a clear and an overcast sky.
SOLAR_ILLUMINANCE_LX = 127_500.0
CLEAR_EXTINCTION = 0.21
SKY_ABC = {"clear": (0.8, 15.5, 0.5), "overcast": (0.3, 21.0, 1.0)}


def daylight(elevation_deg: float, sky: str) -> tuple[float, float]:
    """(direct-normal sun, horizontal sky) illuminance in lux for a sun at ``elevation_deg`` > 0 under a
    ``"clear"`` or ``"overcast"`` sky (no direct beam through an overcast)."""
    h = math.radians(max(elevation_deg, 0.0))
    a, b, c = SKY_ABC[sky]
    e_sky = 1000.0 * (a + b * math.sin(h) ** c)
    if sky != "clear" or h <= 0.0:
        return 0.0, e_sky
    air_mass = 1.0 / max(math.sin(h), 1e-3)
    return SOLAR_ILLUMINANCE_LX * math.exp(-CLEAR_EXTINCTION * air_mass), e_sky


#: Horizontal illuminance of the clear twilight sky (lux) against the sun's elevation: 800 lux at sunset
#: (the IES clear-sky formula at h = 0), 3.4 lux at the end of civil twilight (-6 deg), 0.008 at -12 and
#: 0.0007 at -18 (astronomical twilight), as tabulated by Schlyter ("Radiometry and photometry in
#: astronomy") and the US Naval Observatory; interpolated in log10.
TWILIGHT = ((-18.0, 0.0007), (-12.0, 0.008), (-6.0, 3.4), (0.0, 800.0))
#: Night sky over a city (lux): skyglow of a large light-polluted city is of the order of 0.01-0.1 lux
#: (Kyba et al., "Cloud coverage acts as an amplifier for ecological light pollution in urban
#: ecosystems", PLoS ONE 2011: up to 0.1 lux under overcast city skies).
CITY_SKYGLOW_LX = 0.05


def twilight_illuminance(elevation_deg: float) -> float:
    """Horizontal sky illuminance (lux) for a sun at ``elevation_deg`` <= 0, at least the city skyglow."""
    h = np.array([p[0] for p in TWILIGHT])
    lg = np.log10([p[1] for p in TWILIGHT])
    return max(float(10.0 ** np.interp(elevation_deg, h, lg, left=lg[0], right=lg[-1])), CITY_SKYGLOW_LX)


# ------------------------------------------------------------------------------------------ night lights


@dataclass(frozen=True)
class Lamp:
    """An isotropic point floodlight: site-frame position (metres) and luminous intensity (candela)."""

    position: tuple[float, float, float]
    candela: float


#: OSHA 29 CFR 1926.56 Table D-3: 5 foot-candles (54 lux) minimum for general construction area lighting.
OSHA_GENERAL_LX = 54.0


def _lamp(x: float, y: float, z: float) -> Lamp:
    # Sized to give OSHA's minimum directly beneath it (inverse square law: E = I / z^2).
    return Lamp((x, y, z), OSHA_GENERAL_LX * z * z)


#: Site floodlights of the ``night`` condition: one on the tower-crane mast top and four 10 m poles off the
#: building's corners; everything else is lit by the city sky only. ``night-dark`` is a night with the site
#: lights off (the city sky only).
FLOODLIGHTS = (
    _lamp(24.0, -20.0, 33.0),
    _lamp(-26.0, -14.0, 10.0), _lamp(22.0, -14.0, 10.0), _lamp(-26.0, 19.0, 10.0), _lamp(22.0, 19.0, 10.0),
)


# ------------------------------------------------------------------------------------------- the camera


@dataclass(frozen=True)
class Sensor:
    """A 1080p CCTV camera's sensor, lens and auto-exposure (sources in docs/sim.md)."""

    pixel_um: float = 2.9  # 1/2.8-inch 1920x1080 sensor (5.6 mm wide)
    full_well_per_um2: float = 3400.0  # e-/um^2 (measured on a Sony small-pixel BSI CMOS)
    read_noise_e: tuple[float, float] = (3.0, 1.5)  # e- at unity and at >= 16x analog gain
    f_number: float = 1.6
    lens_transmission: float = 0.9
    photons_per_lux_s_m2: float = 4.09e15  # at 555 nm: 1 lx = 1/683 W/m^2, h c / lambda = 3.58e-19 J
    quantum_efficiency: float = 0.3  # per colour channel: peak QE ~0.7 behind a Bayer filter's ~1/3 band
    t_min_s: float = 1e-5
    t_max_s: float = 1.0 / 25.0  # one field of a 25 fps stream (slow shutter off)
    spec_lux: float = 0.01  # datasheet minimum illumination: colour, F1.2, AGC on, 30 IRE, 1/30 s
    spec_f_number: float = 1.2
    spec_ire: float = 0.30
    spec_t_s: float = 1.0 / 30.0
    spec_reflectance: float = 0.89  # the white of a standard test chart
    ae_target: float = 0.45  # mean output as a fraction of full scale (mid-scale metering)

    @property
    def full_well_e(self) -> float:
        return self.full_well_per_um2 * self.pixel_um**2

    def electrons_per_lux_s(self, f_number: float | None = None) -> float:
        """Electrons per second per lux of scene illuminance on a white Lambertian surface (albedo 1):
        image-plane illuminance E_i = E rho T / (4 N^2) (the camera equation, on axis)."""
        n = self.f_number if f_number is None else f_number
        area = (self.pixel_um * 1e-6) ** 2
        return self.lens_transmission / (4.0 * n * n) * self.photons_per_lux_s_m2 * area * self.quantum_efficiency

    @property
    def max_gain(self) -> float:
        """The analog x digital gain at which the datasheet's minimum illumination gives its IRE level."""
        e = self.spec_reflectance * self.spec_lux * self.spec_t_s * self.electrons_per_lux_s(self.spec_f_number)
        return self.spec_ire * self.full_well_e / e

    def read_noise(self, gain: float) -> float:
        lo, hi = self.read_noise_e
        return float(lo * (hi / lo) ** (math.log(min(max(gain, 1.0), 16.0)) / math.log(16.0)))


SENSOR = Sensor()
#: Per-frame auto-exposure error: AE holds its exposure while the metered level stays within a dead band;
#: +-1/3 EV is the smallest step of camera exposure scales (ISO 2720 / APEX thirds).
AE_ERROR_EV = 1.0 / 3.0
#: Per-frame white-balance residual: the median angular error of grey-world style AWB is about 4-6 deg
#: (Gijsenij, Gevers, van de Weijer, "Computational Color Constancy: Survey and Experiments", IEEE TIP
#: 2011); a log-normal gain of sigma 0.06 on R and on B gives a median angular error of about 3.5 deg.
WB_SIGMA = 0.06
#: The sub-stream of a 2 MP IP camera: 640x360 at 25 fps, H.264 at 512 kbit/s constant bit rate (the
#: manufacturers' default sub-stream); the frame the daemon reads is the last of SUBSTREAM_FRAMES.
SUBSTREAM = {"size": (640, 360), "fps": 25, "kbps": 512, "frames": 10}
#: Fog: meteorological optical range below 1 km (WMO, Guide to Instruments and Methods of Observation,
#: WMO-No. 8); drawn log-uniformly between dense (100 m) and light fog (1 km).
FOG_MOR_M = (100.0, 1000.0)
#: Koschmieder: contrast falls to the 5 % threshold of the MOR definition, so beta = -ln(0.05) / MOR.
KOSCHMIEDER = -math.log(0.05)


@dataclass(frozen=True)
class FrameCondition:
    """Ground truth of one live frame's condition: what the simulator lit and how the camera exposed it.

    ``local_time`` ISO 8601 with the site's offset; sun compass azimuth / elevation (degrees) and its
    site-frame unit vector; ``sun_lx`` direct-normal and ``sky_lx`` horizontal sky illuminance (lux);
    ``lamps`` the floodlights on; ``fog_mor_m`` the meteorological optical range (None = clear air);
    ``ae_error_ev`` and ``wb_gains`` (R, B) the camera's per-frame errors; ``substream`` H.264 sub-stream.
    """

    name: str
    local_time: str
    sun_azimuth_deg: float
    sun_elevation_deg: float
    sun_direction: tuple[float, float, float]
    sun_lx: float
    sky_lx: float
    overcast: bool
    lamps: tuple[Lamp, ...] = ()
    fog_mor_m: float | None = None
    ae_error_ev: float = 0.0
    wb_gains: tuple[float, float] = (1.0, 1.0)
    substream: bool = False
    exposure: dict = field(default_factory=dict)

    def todict(self) -> dict:
        d = asdict(self)
        d["lamps"] = [{"position": list(lp.position), "candela": round(lp.candela, 1)} for lp in self.lamps]
        for k in ("sun_azimuth_deg", "sun_elevation_deg", "sun_lx", "sky_lx", "ae_error_ev"):
            d[k] = round(float(d[k]), 4)
        d["sun_direction"] = [round(float(v), 6) for v in self.sun_direction]
        d["wb_gains"] = [round(float(v), 4) for v in self.wb_gains]
        if d["fog_mor_m"] is not None:
            d["fog_mor_m"] = round(float(d["fog_mor_m"]), 2)
        return d


def _local(day: int, minutes: float) -> datetime:
    tz = timezone(timedelta(hours=UTC_OFFSET_H))
    return datetime(*FIRST_DAY, tzinfo=tz) + timedelta(days=day, minutes=float(minutes))


def _elevation_minutes(lat: float, lon: float, day: int) -> np.ndarray:
    """The sun's elevation at every minute of local day ``day`` (1440,)."""
    return np.array([solar_position(lat, lon, _local(day, m))[1] for m in range(1440)])


def _time_for(name: str, lat: float, lon: float, day: int, rng: np.random.Generator) -> float:
    """Local minutes after midnight of a frame under condition ``name`` on ``day``."""
    if name in ("clear", "overcast", "substream"):
        return float(rng.uniform(8 * 60, 17 * 60))
    if name in ("night", "night-dark"):
        return float(rng.uniform(21 * 60, 28 * 60)) % 1440.0  # 21:00-04:00
    el = _elevation_minutes(lat, lon, day)
    minutes = np.arange(1440)
    if name == "low-sun":  # clear sky, the sun 2-12 deg above the horizon, morning or evening
        ok = (el >= 2.0) & (el <= 12.0)
    elif name == "dusk":  # evening civil twilight: the sun between 0 and 6 deg below the horizon
        ok = (el <= 0.0) & (el >= -6.0) & (minutes > 12 * 60)
    elif name == "fog":  # radiation fog: from one hour after sunrise until it lifts, late morning
        rise = int(np.argmax(el > 0.0))
        ok = (minutes >= rise + 60) & (minutes <= 10.5 * 60)
    else:
        raise ValueError(f"unknown condition {name!r}")
    pick = minutes[ok]
    return float(pick[rng.integers(len(pick))] + rng.uniform(0.0, 1.0))


def plan_conditions(names: list[str], frames: int, lat: float, lon: float, seed: int, stream: int) -> list[FrameCondition]:
    """Conditions of a camera's ``frames`` live frames: frame i gets ``names[(i + stream) % len(names)]``
    on a seeded day within :data:`DAYS` of :data:`FIRST_DAY` and at a seeded time of that condition's hours.
    ``stream`` (the camera's index) offsets the cycle, so every camera sees every condition."""
    rng = np.random.default_rng([seed, 7, stream])
    out = []
    for i in range(frames):
        name = names[(i + stream) % len(names)]
        day = int(rng.integers(DAYS))
        when = _local(day, _time_for(name, lat, lon, day, rng))
        az, el = solar_position(lat, lon, when)
        overcast = name in ("overcast", "fog")
        if el > 0.0:
            sun_lx, sky_lx = daylight(el, "overcast" if overcast else "clear")
        else:
            sun_lx, sky_lx = 0.0, twilight_illuminance(el)
        lamps = FLOODLIGHTS if name == "night" else ()
        mor = float(np.exp(rng.uniform(*np.log(FOG_MOR_M)))) if name == "fog" else None
        out.append(FrameCondition(
            name=name, local_time=when.isoformat(timespec="seconds"), sun_azimuth_deg=az, sun_elevation_deg=el,
            sun_direction=tuple(float(v) for v in sun_vector(az, el)), sun_lx=sun_lx, sky_lx=sky_lx,
            overcast=overcast, lamps=lamps, fog_mor_m=mor,
            ae_error_ev=float(rng.uniform(-AE_ERROR_EV, AE_ERROR_EV)),
            wb_gains=(float(np.exp(rng.normal(0.0, WB_SIGMA))), float(np.exp(rng.normal(0.0, WB_SIGMA)))),
            substream=name == "substream",
        ))  # fmt: skip
    return out


# --------------------------------------------------------------------------------------------- the lens

#: Radial distortion of wide-angle lenses, COLMAP/OpenCV (k1, k2) on normalised coordinates, between two
#: published calibrations of ~70-80 deg machine-vision lenses of the kind CCTV cameras carry: EuRoC MAV's
#: cam0 (Burri et al., IJRR 2016: k1 = -0.2834, k2 = 0.0740, 79 deg) and KITTI's colour cameras (Geiger et
#: al., IJRR 2013, calib_cam_to_cam: k1 = -0.369, k2 = 0.197, 72 deg).
WIDE_K1 = (-0.369, -0.2834)
WIDE_K2 = (0.0740, 0.197)


def wide_lens(seed: int, camera: int) -> tuple[float, float]:
    """A camera's wide-angle (k1, k2): a seeded point between the two calibrations (one per camera)."""
    t = float(np.random.default_rng([seed, 8, camera]).uniform())
    return (round(WIDE_K1[1] + t * (WIDE_K1[0] - WIDE_K1[1]), 5), round(WIDE_K2[0] + t * (WIDE_K2[1] - WIDE_K2[0]), 5))


# ------------------------------------------------------------------------------------- image formation


def fog_transmission(range_m: np.ndarray, mor_m: float) -> np.ndarray:
    """Koschmieder's law: the fraction of a surface's radiance that reaches the camera over ``range_m``
    (metres; inf = sky -> 0) in air of meteorological optical range ``mor_m``."""
    return np.exp(-KOSCHMIEDER / mor_m * np.asarray(range_m, np.float64)).astype(np.float32)


def apply_fog(radiance: np.ndarray, range_m: np.ndarray, mor_m: float, airlight: float) -> np.ndarray:
    """The atmospheric scattering model (Narasimhan and Nayar, IJCV 2002): I = J t + A (1 - t), with
    t = :func:`fog_transmission` and A the airlight (the horizon sky's radiance, lux-equivalent)."""
    t = fog_transmission(range_m, mor_m)[..., None]
    return radiance * t + np.float32(airlight) * (1.0 - t)


def auto_exposure(mean_radiance: float, error_ev: float, sensor: Sensor = SENSOR) -> tuple[float, float]:
    """(exposure time s, gain) that bring the mean output to the AE target (off by ``error_ev`` stops):
    the shutter first, between its limits, then the gain up to the sensor's maximum."""
    need = sensor.ae_target * 2.0**error_ev * sensor.full_well_e / (sensor.electrons_per_lux_s() * max(mean_radiance, 1e-9))
    t = min(max(need, sensor.t_min_s), sensor.t_max_s)
    gain = min(max(need / t, 1.0), sensor.max_gain)
    return t, gain


def sensor_response(radiance: np.ndarray, t_s: float, gain: float, rng: np.random.Generator,
                    sensor: Sensor = SENSOR) -> np.ndarray:
    """Linear output (fraction of full scale, unclipped) of radiance (lux-equivalent) exposed for ``t_s``
    at ``gain``: photo-electrons with their shot (Poisson, Gaussian approximation) and read noise."""
    e = radiance.astype(np.float32) * np.float32(t_s * sensor.electrons_per_lux_s())
    noise = rng.standard_normal(e.shape, dtype=np.float32)
    sigma = np.sqrt(np.maximum(e, 0.0) + np.float32(sensor.read_noise(gain) ** 2))
    return (e + sigma * noise) * np.float32(gain / sensor.full_well_e)


def expose(radiance: np.ndarray, range_m: np.ndarray, cond: FrameCondition, rng: np.random.Generator,
           blur_px: float = 0.6, sensor: Sensor = SENSOR) -> tuple[np.ndarray, dict]:
    """The 8-bit RGB frame a camera records of ``radiance`` (H, W, 3, lux-equivalent) under ``cond``: fog,
    optical blur, auto-exposure on the mean luminance, sensor noise, the white-balance residual, 8 bits.
    Returns the image and the exposure chosen ``{"t_s", "gain"}``."""
    img = radiance.astype(np.float32)
    if cond.fog_mor_m is not None:
        img = apply_fog(img, range_m, cond.fog_mor_m, cond.sky_lx)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    lum = float((img @ np.array([0.299, 0.587, 0.114], np.float32)).mean())
    t_s, gain = auto_exposure(lum, cond.ae_error_ev, sensor)
    out = sensor_response(img, t_s, gain, rng, sensor)
    out *= np.array([cond.wb_gains[0], 1.0, cond.wb_gains[1]], np.float32)
    return cv2.convertScaleAbs(np.clip(out, 0.0, 1.0), alpha=255.0), {"t_s": t_s, "gain": gain}


def substream(frames_rgb: list[np.ndarray], where: str) -> np.ndarray:
    """The last frame, as the daemon decodes it, of ``frames_rgb`` (uint8 RGB, one size) sent as the
    camera's H.264 sub-stream (:data:`SUBSTREAM`), scaled back to the frames' size (the intrinsics scale
    with it exactly). ``where`` names the frame in errors (RuntimeError on an ffmpeg failure)."""
    h, w = frames_rgb[0].shape[:2]
    sw, sh = SUBSTREAM["size"]
    raw = b"".join(cv2.resize(f, (sw, sh), interpolation=cv2.INTER_AREA).tobytes() for f in frames_rgb)
    kbps = SUBSTREAM["kbps"]
    enc = ["ffmpeg", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{sw}x{sh}",
           "-r", str(SUBSTREAM["fps"]), "-i", "-", "-c:v", "libx264", "-preset", "veryfast", "-b:v", f"{kbps}k",
           "-maxrate", f"{kbps}k", "-bufsize", f"{kbps}k", "-g", "50", "-bf", "0", "-threads", "1",
           "-pix_fmt", "yuv420p", "-f", "h264", "-"]  # fmt: skip
    dec = ["ffmpeg", "-loglevel", "error", "-f", "h264", "-i", "-", "-f", "rawvideo", "-pix_fmt", "rgb24", "-"]
    try:
        bits = subprocess.run(enc, input=raw, capture_output=True, check=True).stdout
        pix = subprocess.run(dec, input=bits, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        err = getattr(exc, "stderr", b"") or b""
        raise RuntimeError(f"{where}: ffmpeg sub-stream round trip failed: {exc} {err.decode(errors='replace')[-300:]}") from exc
    n = len(pix) // (sw * sh * 3)
    if n < 1:
        raise RuntimeError(f"{where}: ffmpeg decoded no sub-stream frame")
    last = np.frombuffer(pix, np.uint8)[(n - 1) * sw * sh * 3 : n * sw * sh * 3].reshape(sh, sw, 3)
    return cv2.resize(last, (w, h), interpolation=cv2.INTER_LINEAR)

"""``generate(out, preset, seed)``: render a synthetic site with its ground truth (layout in docs/sim.md).

Output (``out/``)::

    survey/images/*.jpg                 UAV survey: oblique orbits at ~30 m and ~50 m, nadir grid; GPS and
                                        focal-length EXIF (site frame = local ENU about GEO_ORIGIN)
    survey/gt/{cameras,images,points3D}.txt   COLMAP text model (site frame, metres, z up), no points
    survey/gt/centres.csv               name,x,y,z (camera centres, site frame metres)
    survey/gt/depth/<stem>.npy          z-depth float32 metres, 0 = nothing hit
    cameras/<name>/video.mp4            H.264 yuv420p, one video frame per PNG
    cameras/<name>/frames/NNNNNN.png    the frames (before video compression)
    cameras/<name>/gt/{cameras,images,points3D}.txt, gt/depth/NNNNNN.npy
    gt/cloud_<stage>.ply                dense coloured cloud of the faces the crane cameras see, with normals
    gt/mesh_<stage>.ply                 the exact surface: every box of the stage as a triangle mesh
    gt/plan.ifc                         the as-planned building (IFC4): permanent elements, their first stage
                                        (edgeagent.sim.plan_ifc; not named in sim.json)
    sim.json                            everything else (written last: its presence marks a complete site)
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from edgeagent.errors import SimError
from edgeagent.progress_bars import Progress
from edgeagent.sim.cloud import Coverage, box_faces, write_mesh_ply, write_stage_clouds
from edgeagent.sim.colmap_text import GTImage, colmap_camera, write_model
from edgeagent.sim.gps import CONSUMER, GpsErrorModel, gps_errors
from edgeagent.sim.plan_ifc import write_plan_ifc
from edgeagent.sim.poses import building_centre, camera_schedule, mount_point, survey_plan
from edgeagent.sim.presets import CAMERAS, PRESETS
from edgeagent.sim.render import Intrinsics, Lighting, Renderer
from edgeagent.sim.scene import BUILDING, GROUND_HALF, MAST_HEIGHT, MAST_XY, SITE_HALF, build_site
from edgeagent.sim.textures import TextureBank
from edgeagent.survey.exif import ExifInfo, exif_app1, insert_exif
from edgeagent.survey.georef import enu_to_lla

__all__ = ["generate", "FORMAT", "GEO_ORIGIN", "survey_gps", "rewrite_survey_gps"]

FORMAT = "edgeagent-sim/1"
#: Geographic position of the site origin (WGS84 latitude, longitude, ellipsoidal height). The site frame
#: is the local East-North-Up tangent frame about it (x east, y north, z up): the survey JPEGs' GPS EXIF
#: is the GT camera centre converted with it.
GEO_ORIGIN = {"crs": "EPSG:4326", "lat": 31.2304, "lon": 121.4737, "alt_m": 4.0}
#: Sensor width assumed for the survey EXIF's FocalLength: a 1-inch type sensor (13.2 mm), square pixels.
SURVEY_SENSOR_WIDTH_MM = 13.2
#: Make and Model of the survey EXIF.
SURVEY_MAKE, SURVEY_MODEL = "edgeagent", "edgeagent sim"


class _Progress:
    """The generator's steps as one progress phase on stderr (:class:`edgeagent.progress_bars.Progress`)."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.done = max(total, 1), 0
        self.bars = Progress("sim", quiet=not enabled)

    def step(self, label: str) -> None:
        self.done += 1
        self.bars.phase("generate", self.done, self.total, note=label)
        if self.done >= self.total:
            self.bars.close()


def _finish(rgb: np.ndarray, rng: np.random.Generator, blur: float, noise: float, gain: float) -> np.ndarray:
    """Sensor effects: optical blur (sigma px), exposure gain, Gaussian read noise (sigma grey levels)."""
    img = cv2.GaussianBlur(rgb, (0, 0), blur) if blur > 0 else rgb
    if noise > 0:
        n = rng.standard_normal(img.shape, dtype=np.float32)
        img = cv2.scaleAdd(n, float(noise / (255.0 * gain)), img)
    if img is rgb:
        img = rgb.copy()  # never touch the caller's render: still frames reuse it
    np.maximum(img, 0.0, out=img)
    # Scale to grey levels with a saturating, rounding conversion to 8 bits.
    return cv2.convertScaleAbs(img, alpha=255.0 * gain)


def _write_video(path: Path, frames: list[Path], size: tuple[int, int], fps: float) -> None:
    """Encode PNG frames (in order) to H.264 yuv420p MP4 with ffmpeg, one video frame per PNG."""
    w, h = size
    cmd = [
        "ffmpeg", "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
        "-r", f"{fps:g}", "-i", "-", "-c:v", "libx264", "-preset", "veryfast", "-crf", "18", "-threads", "2",
        "-pix_fmt", "yuv420p", "-g", "10", "-movflags", "+faststart", str(path),
    ]  # fmt: skip
    try:
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    except OSError as e:
        raise SimError(f"{path}: cannot start ffmpeg to encode the video: {e}") from e
    assert proc.stdin is not None
    try:
        for f in frames:
            bgr = cv2.imread(str(f), cv2.IMREAD_COLOR)
            proc.stdin.write(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).tobytes())
        proc.stdin.close()
    except BrokenPipeError:
        pass
    err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    if proc.wait() != 0:
        raise SimError(f"{path}: ffmpeg failed to encode the video: {err.strip()[-400:]}")


def _link(src: Path, dst: Path) -> None:
    """Hard-link ``dst`` to ``src`` (a copy where the file system has no hard links)."""
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def _prepare_out(out: Path) -> None:
    if out.exists():
        if not out.is_dir():
            raise SimError(f"{out}: exists and is not a directory")
        entries = list(out.iterdir())
        if entries and not (out / "sim.json").exists() and not (out / ".sim-incomplete").exists():
            raise SimError(f"{out}: directory is not empty and holds no simulated site; refusing to overwrite it")
        for name in ("survey", "cameras", "gt"):
            if (out / name).exists():
                shutil.rmtree(out / name)
        (out / "sim.json").unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    (out / ".sim-incomplete").write_text("generation in progress or interrupted\n")


def _r(v: Any, nd: int = 6) -> Any:
    """Round floats (and arrays of them) for sim.json."""
    if isinstance(v, np.ndarray):
        return [round(float(x), nd) for x in v.ravel()]
    return round(float(v), nd)


def _unplanned_shift(seed: int, cam_index: int, spec: dict) -> dict:
    """The camera's one sudden unplanned shift: mostly outward off the slewing circle, a little down,
    with a few degrees of turn (site frame metres, degrees); seeded per camera."""
    srng = np.random.default_rng([seed, 2, cam_index])
    radial = np.array([np.cos(np.radians(spec["slew0"])), np.sin(np.radians(spec["slew0"])), 0.0])
    tangential = np.array([-radial[1], radial[0], 0.0])
    trans = (radial * srng.uniform(0.5, 0.8) + tangential * srng.uniform(-0.3, 0.3)
             + np.array([0.0, 0.0, -srng.uniform(0.2, 0.4)]))  # fmt: skip
    return {
        "translation": trans,
        "yaw": float(srng.uniform(2.0, 4.0) * srng.choice([-1, 1])),
        "pitch": float(-srng.uniform(1.0, 2.0)),
        "roll": float(srng.uniform(-1.5, 1.5)),
    }


def _write_survey_gt(gt_dir: Path, shots: list, K: Intrinsics) -> list[dict]:
    """COLMAP text model and centres.csv of the survey; returns the sim.json image records."""
    centres = ["name,x,y,z"]
    records = []
    for shot in shots:
        c = shot.pose.centre
        centres.append(f"{shot.name},{c[0]:.6f},{c[1]:.6f},{c[2]:.6f}")
        records.append({"name": shot.name, "kind": shot.kind, "altitude_m": shot.altitude, "centre": _r(c)})
    write_model(gt_dir, {1: K}, [GTImage(k + 1, shot.name, 1, shot.pose) for k, shot in enumerate(shots)])
    (gt_dir / "centres.csv").write_text("\n".join(centres) + "\n")
    return records


def _survey_exif(K: Intrinsics) -> ExifInfo:
    """Focal-length EXIF of the survey camera (no GPS): FocalLength in mm on a
    :data:`SURVEY_SENSOR_WIDTH_MM` wide sensor, and the 35 mm equivalent by the diagonal (CIPA: the
    diagonal angle of view of a 36 x 24 mm frame; COLMAP's prior is f35 / 43.27 x the image diagonal).
    EXIF stores the 35 mm value as whole millimetres: the prior it gives is within 1 % for the presets."""
    f35 = K.fx * float(np.hypot(36.0, 24.0)) / float(np.hypot(K.width, K.height))
    return ExifInfo(focal_mm=round(K.fx * SURVEY_SENSOR_WIDTH_MM / K.width, 6), focal_35mm=float(round(f35)),
                    make=SURVEY_MAKE, model=SURVEY_MODEL)  # fmt: skip


def _with_gps(info: ExifInfo, centre: np.ndarray) -> ExifInfo:
    """``info`` with the GPS position of site point ``centre`` (metres, local ENU about GEO_ORIGIN)."""
    o = np.array([GEO_ORIGIN["lat"], GEO_ORIGIN["lon"], GEO_ORIGIN["alt_m"]])
    lat, lon, h = enu_to_lla(centre, o)[0]
    return replace(info, latitude=float(lat), longitude=float(lon), altitude=float(h))


#: Camera clock of the first survey photo; photo k is taken ``k * interval_s`` later (DateTimeOriginal).
SURVEY_START = (2026, 3, 2, 10, 0, 0)


def _capture_time(k: int, interval_s: float) -> str:
    """DateTimeOriginal of survey photo ``k`` (whole seconds, as EXIF stores it)."""
    from datetime import datetime, timedelta

    t = datetime(*SURVEY_START) + timedelta(seconds=round(k * interval_s))
    return t.strftime("%Y:%m:%d %H:%M:%S")


def survey_gps(centres: np.ndarray, model: GpsErrorModel, seed: int) -> tuple[np.ndarray, list[str]]:
    """The survey EXIF positions (N,3 site metres) of GT centres in flight order, and each photo's fault
    (``""``, ``"jump"``, ``"stale"``): :func:`edgeagent.sim.gps.gps_errors`, seeded by ``seed``."""
    return gps_errors(centres, model, np.random.default_rng([seed, 5]))


def _write_gps_csv(path: Path, names: list[str], pos: np.ndarray, faults: list[str]) -> None:
    rows = ["name,x,y,z,fault"] + [f"{n},{p[0]:.6f},{p[1]:.6f},{p[2]:.6f},{f}" for n, p, f in zip(names, pos, faults, strict=True)]
    path.write_text("\n".join(rows) + "\n")


def rewrite_survey_gps(site: Path, out_images: Path, model: GpsErrorModel, seed: int = 0) -> Path:
    """Copy the survey JPEGs of the generated ``site`` to ``out_images`` with the EXIF GPS of ``model``
    (pixels, focal and the rest of the EXIF unchanged); writes ``out_images/../gps.csv`` (name,x,y,z,fault,
    site metres) beside it. For tests that need another GPS error than the site was generated with."""
    site, out_images = Path(site), Path(out_images)
    meta = json.loads((site / "sim.json").read_text())
    recs = meta["survey"]["images"]
    names = [r["name"] for r in recs]
    pos, faults = survey_gps(np.array([r["centre"] for r in recs]), model, seed)
    out_images.mkdir(parents=True, exist_ok=True)
    from edgeagent.survey.exif import read_exif

    for k, (name, p) in enumerate(zip(names, pos, strict=True)):
        data = (site / meta["survey"]["images_dir"] / name).read_bytes()
        info = replace(_with_gps(read_exif(site / meta["survey"]["images_dir"] / name), p),
                       datetime_original=_capture_time(k, model.interval_s))
        app1 = exif_app1(info, meta["survey"]["width"], meta["survey"]["height"], sensor_width_mm=SURVEY_SENSOR_WIDTH_MM)
        (out_images / name).write_bytes(insert_exif(data, app1))
    _write_gps_csv(out_images.parent / "gps.csv", names, pos, faults)
    return out_images


def frame_interval_s(cfg: dict) -> float:
    """Seconds between a camera's consecutive frames: ``--interval`` (the capture interval of the daemon's
    cameras, ``cameras.interval_s``), else the preset's ``1 / fps``. The frames' ``time_s`` and the busy
    site's actors run on it; the MP4 replay keeps the preset's fps."""
    return float(cfg.get("interval_s") or 1.0 / float(cfg["fps"]))


def _camera_record(name: str, spec: dict, frames: list, cfg: dict, shift: dict, K: Intrinsics) -> dict:
    """sim.json record of one crane camera: mount, slewing circle, schedule, the shift, every frame."""
    sched, first = [], 0
    for kind, n, amount in cfg["schedule"]:
        sched.append({"kind": kind, "first_frame": first, "frames": n, "amount_deg": amount})
        first += n
    circle_centre = np.array([MAST_XY[0], MAST_XY[1], spec["height"]])
    shift_frame = next((f.index for f in frames if f.shifted), None)
    sh_json = None
    if shift_frame is not None:
        d = frames[shift_frame].pose.centre - circle_centre
        dev = float(np.hypot(np.hypot(d[0], d[1]) - spec["radius"], d[2]))
        sh_json = {"frame": shift_frame, "translation_m": _r(shift["translation"]), "yaw_deg": _r(shift["yaw"]),
                   "pitch_deg": _r(shift["pitch"]), "roll_deg": _r(shift["roll"]), "deviation_from_circle_m": _r(dev)}  # fmt: skip
    frames_json = [
        {
            "index": f.index, "file": f"frames/{f.index:06d}.png", "time_s": round(f.index * frame_interval_s(cfg), 6),
            "stage": f.stage, "segment": f.segment, "kind": f.kind, "slew_deg": _r(f.slew_deg),
            "pan_deg": _r(f.pan_deg), "pitch_deg": _r(f.pitch_deg), "shifted": f.shifted,
            "centre": _r(f.pose.centre),
        }
        for f in frames
    ]  # fmt: skip
    return {
        "name": name, "mount": spec["mount"], "height_m": spec["height"], "radius_m": spec["radius"],
        "mast_xy": list(MAST_XY),
        "slewing_circle": {"centre": _r(circle_centre), "radius_m": spec["radius"], "moves": spec["mount"] == "crane"},
        "width": K.width, "height": K.height, "model": colmap_camera(K)[0], "params": colmap_camera(K)[1],
        "distortion": {"k1": K.k1, "k2": K.k2},
        "fps": cfg["fps"], "interval_s": frame_interval_s(cfg), "n_frames": len(frames), "video": f"cameras/{name}/video.mp4",
        "frames_dir": f"cameras/{name}/frames", "gt_dir": f"cameras/{name}/gt",
        "initial": {"slew_deg": spec["slew0"], "pan_deg": spec["pan0"], "pitch_deg": spec["pitch"],
                    "centre": _r(mount_point(spec["radius"], spec["height"], spec["slew0"]))},
        "schedule": sched, "unplanned_shift": sh_json, "frames": frames_json,
    }  # fmt: skip


def _busy_setup(site, seed: int, cfg: dict, cam_frames: dict):
    from edgeagent.sim.actors import BusyRun

    return BusyRun.make(site, seed, cfg, cam_frames, _finish)


def generate(
    out: Path,
    preset: str = "small",
    seed: int = 0,
    progress: bool = True,
    workers: int | None = None,
    distortion: float = 0.0,
    gps_error: GpsErrorModel = CONSUMER,
    conditions: str | list[str] | None = None,
    lens: str = "pinhole",
    busy: bool = False,
    interval_s: float | None = None,
) -> Path:
    """Render the synthetic site for ``preset`` (tiny, small, paper) and ``seed`` into ``out``.

    Deterministic for a given (preset, seed) except the MP4 bytes (the PNG frames are the reference).
    ``workers``: render threads (default: up to 2, the cores of the target machine). ``distortion``: the
    crane cameras' radial coefficient k1 (COLMAP SIMPLE_RADIAL; 0 = pinhole, the survey is always pinhole).
    ``gps_error``: the survey EXIF's GPS error (:mod:`edgeagent.sim.gps`; ``EXACT`` writes the GT
    centres), recorded in ``survey/gt/gps.csv`` with each photo's fault. ``conditions``: ``"all"`` or condition
    names (:data:`edgeagent.sim.conditions.CONDITIONS`) the live frames cycle through (time of day, weather,
    camera response; None = the default seeded sun); ``lens``: ``"wide"`` gives each crane camera its own
    wide-angle radial distortion (:func:`edgeagent.sim.conditions.wide_lens`). Neither changes the survey.
    ``busy``: workers, trucks, an excavator, the crane's hook and load and a parked van move through the
    crane cameras' frames (:mod:`edgeagent.sim.actors`; the survey is unchanged), with per-frame masks in
    ``cameras/<name>/gt/actors/`` and ``sim.json["busy"]``; False leaves the output as without it.
    ``interval_s``: seconds between a camera's frames (None: the preset's ``1 / fps``, 0.5 s): a site seen at
    a real capture interval, over hours (:func:`frame_interval_s`); the rendered views are the same.
    Returns ``out``. Raises SimError on a bad preset, a distortion that folds inside the image, an unusable
    ``out`` or an ffmpeg failure.
    """
    from edgeagent.sim import conditions as cond_mod
    from edgeagent.sim.pointmap_model import ERROR_MODEL, frame_thumbnail

    out = Path(out)
    if preset not in PRESETS:
        raise SimError(f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
    cfg = PRESETS[preset]
    if interval_s is not None:
        if not (np.isfinite(interval_s) and interval_s > 0):
            raise SimError(f"--interval {interval_s!r}: the seconds between a camera's frames must be > 0")
        cfg = {**cfg, "interval_s": float(interval_s)}
    cw, ch = cfg["camera_size"]
    if lens not in cond_mod.LENSES:
        raise SimError(f"unknown lens {lens!r}; expected one of {', '.join(cond_mod.LENSES)}")
    if lens == "wide" and distortion:
        raise SimError("--lens wide draws each camera's distortion; it cannot be combined with --distortion")
    try:
        cond_names = None if conditions is None else (
            cond_mod.parse_conditions(conditions) if isinstance(conditions, str) else cond_mod.parse_conditions(",".join(conditions)))
    except ValueError as e:
        raise SimError(f"--conditions: {e}") from e
    try:
        K_c = Intrinsics.from_hfov(cw, ch, cfg["camera_hfov"], k1=float(distortion))
        K_cam = {name: (Intrinsics.from_hfov(cw, ch, cfg["camera_hfov"], *cond_mod.wide_lens(seed, ci)) if lens == "wide" else K_c)
                 for ci, name in enumerate(cfg["camera_names"])}  # fmt: skip
    except ValueError as e:
        raise SimError(f"distortion {distortion:g}: {e}") from e
    _prepare_out(out)
    rng = np.random.default_rng([seed, 1])
    site = build_site(seed, removals=bool(cfg.get("removals", False)))
    bank = TextureBank(seed)
    sun_az, sun_el = float(rng.uniform(120.0, 240.0)), float(rng.uniform(40.0, 55.0))
    sun = np.array(
        [np.cos(np.radians(sun_el)) * np.cos(np.radians(sun_az)), np.cos(np.radians(sun_el)) * np.sin(np.radians(sun_az)),
         np.sin(np.radians(sun_el))]
    )  # fmt: skip
    renderers: dict[int, Renderer] = {}

    def renderer(stage: int) -> Renderer:
        if stage not in renderers:
            renderers[stage] = Renderer(site, stage, bank, sun)
        return renderers[stage]

    # Camera schedules first: the tiny survey's arcs are centred on the first camera's view.
    cam_names = list(cfg["camera_names"])
    cam_frames = {}
    shifts = {}
    for ci, name in enumerate(cam_names):
        shifts[name] = _unplanned_shift(seed, ci, CAMERAS[name])
        cam_frames[name] = camera_schedule(CAMERAS[name], cfg["schedule"], cfg["stages"], shifts[name])
    first_centre = cam_frames[cam_names[0]][0].pose.centre
    bc = building_centre()
    arc_centre = float(np.degrees(np.arctan2(first_centre[1] - bc[1], first_centre[0] - bc[0])))
    shots = survey_plan(cfg, arc_centre)
    # Each live frame's condition (ground truth only: sim.json and the camera's gt/conditions.json).
    frame_cond: dict[str, list] = {}
    if cond_names is not None:
        for ci, name in enumerate(cam_names):
            frame_cond[name] = cond_mod.plan_conditions(cond_names, len(cam_frames[name]), GEO_ORIGIN["lat"],
                                                        GEO_ORIGIN["lon"], seed, ci)
    if busy and (cond_names is not None or lens != "pinhole"):
        raise SimError("--busy with --conditions or --lens is not supported yet: the moving things are drawn on the "
                       "plain site's frames; generate them apart")
    busy_run = _busy_setup(site, seed, cfg, cam_frames) if busy else None


    # Survey (stage 0: flown before the crane cameras' period).
    sw, sh = cfg["survey_size"]
    K_s = Intrinsics.from_hfov(sw, sh, cfg["survey_hfov"])
    img_dir = out / "survey" / "images"
    gt_dir = out / "survey" / "gt"
    (gt_dir / "depth").mkdir(parents=True, exist_ok=True)
    img_dir.mkdir(parents=True, exist_ok=True)
    rend0 = renderer(0)
    exif_s = _survey_exif(K_s)
    gps_pos, gps_faults = survey_gps(np.array([shot.pose.centre for shot in shots]), gps_error, seed)

    def survey_task(k: int) -> str:
        shot = shots[k]
        res = rend0.render(K_s, shot.pose)
        irng = np.random.default_rng([seed, 3, k])
        img = _finish(res.rgb, irng, 0.5, 1.5, float(irng.uniform(0.96, 1.04)))
        path = img_dir / shot.name
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, int(cfg["jpeg_quality"])])  # fmt: skip
        if not ok:
            raise SimError(f"{path}: cannot encode survey image")
        info = replace(_with_gps(exif_s, gps_pos[k]), datetime_original=_capture_time(k, gps_error.interval_s))
        app1 = exif_app1(info, sw, sh, sensor_width_mm=SURVEY_SENSOR_WIDTH_MM)
        try:
            path.write_bytes(insert_exif(buf.tobytes(), app1))
        except OSError as exc:
            raise SimError(f"{path}: cannot write survey image ({exc.strerror or exc})") from exc
        np.save(gt_dir / "depth" / f"{Path(shot.name).stem}.npy", res.depth)
        return f"survey {shot.name}"

    # Crane cameras: render each distinct (stage, pose) once; still frames differ only by sensor noise.
    groups: list[tuple[int, str, list]] = []
    for ci, name in enumerate(cam_names):
        cdir = out / "cameras" / name
        (cdir / "frames").mkdir(parents=True, exist_ok=True)
        (cdir / "gt" / "depth").mkdir(parents=True, exist_ok=True)
        last_key = None
        for f in cam_frames[name]:
            key = (f.stage, tuple(np.round(f.pose.matrix.ravel(), 9)))
            if key != last_key:
                groups.append((ci, name, []))
                last_key = key
            groups[-1][2].append(f)
    for st in {f.stage for fr in cam_frames.values() for f in fr}:
        renderer(st)  # build the stage's scene before the workers start

    thumbs: dict[str, np.ndarray] = {}
    # What the crane cameras see is what the ground-truth cloud has to cover (edgeagent.sim.cloud).
    coverage = Coverage(site, box_faces(site, cfg["stages"]))

    def conditioned_frame(ci: int, name: str, f: Any, first: bool, depth_to: Path | None) -> np.ndarray:
        """Render frame ``f`` under its condition and expose it as the camera would (sim.conditions)."""
        c = frame_cond[name][f.index]
        light = Lighting(c.sun_direction, c.sun_lx, c.sky_lx, tuple((lp.position, lp.candela) for lp in c.lamps),
                         overcast=c.overcast)
        rend = renderers[f.stage]
        res = rend.render(K_cam[name], f.pose, on_hits=coverage.mark if first else None, lighting=light)
        ray_len = rend._grid(K_cam[name])[1].reshape(res.depth.shape)
        if depth_to is not None:
            np.save(depth_to, res.depth)
        rng_m = np.where(res.depth > 0, res.depth * ray_len, np.inf)
        frng = np.random.default_rng([seed, 9, ci, f.index])
        img, exposure = cond_mod.expose(res.rgb, rng_m, c, frng)
        if c.substream:
            takes = [img] + [cond_mod.expose(res.rgb, rng_m, c, frng)[0] for _ in range(cond_mod.SUBSTREAM["frames"] - 1)]
            try:
                img = cond_mod.substream(takes, f"{name} frame {f.index}")
            except RuntimeError as exc:
                raise SimError(str(exc)) from exc
        frame_cond[name][f.index] = replace(c, exposure={"t_s": _r(exposure["t_s"], 8), "gain": _r(exposure["gain"], 3)})
        return img

    def camera_task(g: int) -> str:
        ci, name, fr = groups[g]
        cdir = out / "cameras" / name
        if cond_names is not None:
            # Every frame its own light: rendered one by one (the depth is the group's, hard-linked as below).
            first_depth = cdir / "gt" / "depth" / f"{fr[0].index:06d}.npy"
            for k, f in enumerate(fr):
                img = conditioned_frame(ci, name, f, first=k == 0, depth_to=None if k else first_depth)
                if k:
                    _link(first_depth, cdir / "gt" / "depth" / f"{f.index:06d}.npy")
                path = cdir / "frames" / f"{f.index:06d}.png"
                if not cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
                    raise SimError(f"{path}: cannot write frame")
                thumbs[f"{name}/{f.index:06d}.png"] = frame_thumbnail(img)
            return f"{name} {fr[-1].index:06d}.png"
        res = renderers[fr[0].stage].render(K_cam[name], fr[0].pose, on_hits=coverage.mark)
        first_depth = cdir / "gt" / "depth" / f"{fr[0].index:06d}.npy"
        np.save(first_depth, res.depth)
        for f in fr:
            if busy_run is not None:
                img = busy_run.frame(cdir, name, ci, f, res, K_c, bank, sun)
                thumbs[f"{name}/{f.index:06d}.png"] = frame_thumbnail(img)
                continue
            if f is not fr[0]:
                # Same pose and stage: the same depth map; a hard link saves disk and time.
                _link(first_depth, cdir / "gt" / "depth" / f"{f.index:06d}.npy")
            frng = np.random.default_rng([seed, 4, ci, f.index])
            img = _finish(res.rgb, frng, 0.6, 2.0, 1.0)
            path = cdir / "frames" / f"{f.index:06d}.png"
            if not cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
                raise SimError(f"{path}: cannot write frame")
            thumbs[f"{name}/{f.index:06d}.png"] = frame_thumbnail(img)
        return f"{name} {fr[-1].index:06d}.png"

    tasks = [(survey_task, k) for k in range(len(shots))] + [(camera_task, g) for g in range(len(groups))]
    prog = _Progress(len(tasks) + len(cam_names) + len(cfg["stages"]), progress)
    workers = max(1, min(int(workers or os.cpu_count() or 1), 2))
    if workers == 1:
        for fn, arg in tasks:
            prog.step(fn(arg))
    else:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(fn, arg) for fn, arg in tasks]
            for fut in as_completed(futures):
                prog.step(fut.result())

    survey_json = _write_survey_gt(gt_dir, shots, K_s)
    _write_gps_csv(gt_dir / "gps.csv", [shot.name for shot in shots], gps_pos, gps_faults)

    cams_json = []
    for name in cam_names:
        cdir = out / "cameras" / name
        frames = cam_frames[name]
        write_model(cdir / "gt", {1: K_cam[name]}, [GTImage(f.index + 1, f"{f.index:06d}.png", 1, f.pose) for f in frames])
        _write_video(cdir / "video.mp4", [cdir / "frames" / f"{f.index:06d}.png" for f in frames], (cw, ch), cfg["fps"])
        prog.step(f"{name} video.mp4")
        rec = _camera_record(name, CAMERAS[name], frames, cfg, shifts[name], K_cam[name])
        if lens != "pinhole":
            rec["lens"] = lens
        if cond_names is not None:
            # The frames' ground truth of their conditions: never an input of a method.
            per_frame = [frame_cond[name][f.index].todict() for f in frames]
            for fj, cj in zip(rec["frames"], per_frame, strict=True):
                fj["condition"] = cj
            (cdir / "gt" / "conditions.json").write_text(json.dumps({"frames": [
                {"file": f"{f.index:06d}.png", **cj} for f, cj in zip(frames, per_frame, strict=True)]}, indent=1) + "\n")
            rec["conditions_gt"] = f"cameras/{name}/gt/conditions.json"
        cams_json.append(rec)

    # Ground-truth clouds, one per stage used; frame thumbnails for the simulated model's frame look-up.
    (out / "gt").mkdir(parents=True, exist_ok=True)
    keys = sorted(thumbs)
    np.savez(out / "gt" / "frame_thumbs.npz", keys=np.array(keys), thumbs=np.stack([thumbs[k] for k in keys]))
    spacing = float(cfg["cloud_spacing"])
    shade = renderer(cfg["stages"][0]).shade

    def colour(p: np.ndarray, n: np.ndarray, box: np.ndarray, step: float) -> np.ndarray:
        # Albedo and Lambert light without cast shadows: the same colour at every stage.
        col = shade(p, n, box, np.full(len(p), step, np.float32), shadows=False)
        return np.clip(col * 255.0 + 0.5, 0, 255).astype(np.uint8)

    counts = write_stage_clouds(
        {st: out / "gt" / f"cloud_{st}.ply" for st in cfg["stages"]}, site, coverage, spacing, colour, workers=workers
    )
    for st in cfg["stages"]:
        verts, tris, _ = site.mesh(st)
        write_mesh_ply(out / "gt" / f"mesh_{st}.ply", verts, tris)
        prog.step(f"cloud stage {st}")
    write_plan_ifc(out / "gt" / "plan.ifc", site)
    stages_json = [
        {"index": st, "name": site.stage_names[st], "cloud": f"gt/cloud_{st}.ply", "points": counts[st],
         "spacing_m": spacing, "coverage": "faces seen by a crane-camera frame, 1 tile margin",
         "tile_m": coverage.tile, "mesh": f"gt/mesh_{st}.ply"}
        for st in cfg["stages"]
    ]  # fmt: skip

    from edgeagent import __version__

    sx, sy = SITE_HALF
    meta = {
        "format": FORMAT,
        "generator": f"edgeagent {__version__}",
        "preset": preset,
        "seed": seed,
        "frame": "site frame: metres, local East-North-Up about geo_origin (x east, y north, z up), origin near "
                 "the site centre; cameras x right, y down, z forward",
        "pixel_convention": "COLMAP: (0.5, 0.5) is the centre of the top-left pixel; depth = z-depth, 0 = nothing hit",
        "geo_origin": GEO_ORIGIN,
        "site": {"aoi": [-sx, -sy, sx, sy], "building": list(BUILDING), "ground_half_m": GROUND_HALF},
        "crane": {"mast_xy": list(MAST_XY), "mast_height_m": MAST_HEIGHT},
        "sun": {"azimuth_deg": _r(sun_az), "elevation_deg": _r(sun_el), "direction": _r(sun)},
        "stages": stages_json,
        "survey": {
            "images_dir": "survey/images", "gt_dir": "survey/gt", "stage": 0, "width": sw, "height": sh,
            "model": "PINHOLE", "params": [K_s.fx, K_s.fy, K_s.cx, K_s.cy], "images": survey_json,
            "exif": {"gps": True, "gps_error": gps_error.todict(), "gps_csv": "survey/gt/gps.csv",
                     "gps_faults": {n: f for n, f in zip([s.name for s in shots], gps_faults, strict=True) if f},
                     "focal_mm": exif_s.focal_mm, "focal_35mm": exif_s.focal_35mm,
                     "sensor_width_mm": SURVEY_SENSOR_WIDTH_MM, "make": SURVEY_MAKE, "model": SURVEY_MODEL},
        },
        "cameras": cams_json,
        "pointmap_model": ERROR_MODEL,
    }  # fmt: skip
    if cond_names is not None or lens != "pinhole":
        # Only with --conditions / --lens, so that the default site stays byte for byte what it was.
        meta["conditions"] = {
            "names": cond_names, "lens": lens, "utc_offset_h": cond_mod.UTC_OFFSET_H,
            "first_day": "{:04d}-{:02d}-{:02d}".format(*cond_mod.FIRST_DAY), "days": cond_mod.DAYS,
            "survey": {"name": "clear", "sun": "the seeded sun above (sim.json: sun), as without --conditions"},
            "sensor": {"full_well_e": round(cond_mod.SENSOR.full_well_e, 1),
                       "electrons_per_lux_s": round(cond_mod.SENSOR.electrons_per_lux_s(), 3),
                       "max_gain": round(cond_mod.SENSOR.max_gain, 1)},
        }
    if busy_run is not None:
        meta["busy"] = busy_run.record()
    tmp = out / "sim.json.tmp"
    tmp.write_text(json.dumps(meta, indent=1) + "\n")
    tmp.replace(out / "sim.json")
    (out / ".sim-incomplete").unlink(missing_ok=True)
    return out

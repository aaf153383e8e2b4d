"""``edgeagent survey build``: UAV photos -> georeferenced reference bundle (pycolmap SfM).

Phases, each a function below and each resumable from ``<REF>.work/`` (the pycolmap database and the
mapper's models): :func:`scan` -> :func:`open_work` -> :func:`extract` (SIFT) -> :func:`match` ->
:func:`reconstruct` (incremental / global SfM) -> :func:`georeference` -> :func:`write` (the bundle) ->
:func:`describe` (global descriptors); :func:`build_survey` chains them.
The bundle is written to a temporary sibling folder and renamed at the end, so a failure never
leaves a half-written ``REF``.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from edgeagent.errors import BadInputError, EdgeAgentError, SurveyError
from edgeagent.progress_bars import Progress as _Progress
from edgeagent.survey.bundle import NETWORK_SIZE, write_bundle
from edgeagent.survey.exif import read_exif
from edgeagent.survey.georef import is_odm_gcp_list
from edgeagent.survey.georef_apply import georeference_model

__all__ = ["IMAGE_SUFFIXES", "BuildOptions", "scan_images", "build_survey", "work_dir_for", "describe_bundle"]

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp")
MATCHERS = ("exhaustive", "sequential", "spatial")
#: Exhaustive matching up to this many images by default; beyond it sequential (or spatial with GPS).
EXHAUSTIVE_MAX = 300


@dataclass(frozen=True)
class BuildOptions:
    """Options of a survey build (defaults are the CLI's)."""

    georef: str | None = None
    gcp_observations: str | None = None
    gps: bool = False
    utm: bool = False
    #: CRS of the --georef / GCP coordinates (EPSG:nnnn, WKT, PROJ; None: plain site metres); with --gps,
    #: the projected CRS of the site frame (edgeagent.survey.crs).
    crs: str | None = None
    matcher: str | None = None
    #: ``auto`` (incremental, then global SfM if it stalls), ``incremental`` or ``global``.
    mapper: str = "auto"
    overwrite: bool = False
    fresh: bool = False
    num_threads: int = 2
    max_features: int = 8192
    max_image_size: int = 3200
    #: SIFT's first octave: -1 (COLMAP's default) doubles the image first, 0 is ~5x faster with fewer
    #: small-scale features; None picks by size (:func:`first_octave_for`).
    sift_first_octave: int | None = None
    min_registered_fraction: float = 0.5
    network_size: int = NETWORK_SIZE
    ransac_threshold_m: float | None = None
    max_median_residual_m: float | None = None
    #: Fail when fewer than this fraction of the georeference items support the fit (warn below 0.9).
    min_georef_inliers: float = 0.6
    #: GPS 1-sigma (horizontal, vertical) metres for every photo; None: the EXIF/XMP accuracy tags where
    #: present, else :data:`edgeagent.survey.gps_quality.DEFAULT_GPS_STD`.
    gps_std: tuple[float, float] | None = None
    #: GPS / camera centres as position priors in a bundle adjustment after the similarity fit.
    position_priors: bool = True
    #: COLMAP camera model of the estimated cameras (``SIMPLE_RADIAL``, ``OPENCV``, ...).
    camera_model: str = "SIMPLE_RADIAL"
    #: Known intrinsics (:func:`edgeagent.survey.intrinsics.read_intrinsics`): a COLMAP camera line or an
    #: OpenCV calibration YAML; its model replaces ``camera_model``.
    intrinsics: str | None = None
    #: With ``intrinsics``: keep them fixed (True) or refine them from that start, as a prior (False).
    intrinsics_fixed: bool = True
    refine_principal_point: bool = False
    #: GCP names kept out of the fit and reported as check points (with --gps or --georef centres every
    #: GCP of --gcp-observations is one).
    check_points: tuple[str, ...] = ()
    describe: str | None = "vlad"
    seed: int = 0
    #: Work folder (pycolmap database, models); default ``<out>.work`` beside the bundle.
    work: str | None = None


class Progress(_Progress):
    """The survey's phases (scan, extract, match, map, georef, write, describe) on stderr."""

    def __init__(self, stream=None, quiet: bool = False):
        super().__init__("survey", stream, quiet)


#: With ``sift_first_octave`` None: images whose SIFT long side (after ``max_image_size``) exceeds this are
#: not doubled first. A 12-20 MP drone photo is 4000-5500 px: downscaled to 3200 px, doubling it would
#: make SIFT work on 6400 px, several minutes per photo on a small 2-core PC, for small-scale features
#: the full-size image already has; photos of up to 2000 px keep COLMAP's -1 (lund, the sim presets).
AUTO_OCTAVE_MAX_SIDE = 2000


def first_octave_for(opts: BuildOptions, long_side: int) -> int:
    """SIFT first octave of a build: ``opts.sift_first_octave``, or by size when it is None."""
    if opts.sift_first_octave is not None:
        return opts.sift_first_octave
    return -1 if min(long_side, opts.max_image_size) <= AUTO_OCTAVE_MAX_SIDE else 0


def work_dir_for(out: Path) -> Path:
    """The resumable work folder of bundle ``out``: ``<out>.work`` beside it."""
    return out.with_name(out.name + ".work")


def _check_jpeg_end(path: Path) -> str | None:
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(3)
            fh.seek(max(0, size - 4096))
            tail = fh.read()
    except OSError as exc:
        return f"unreadable ({exc.strerror or exc})"
    if head[:2] != b"\xff\xd8":
        return "not a JPEG (no start-of-image marker)"
    if b"\xff\xd9" not in tail:
        return "truncated JPEG (no end-of-image marker)"
    return None


def scan_images(folder: str | os.PathLike) -> tuple[list[str], list[dict[str, str]]]:
    """List the usable survey images of ``folder`` (recursively, names relative to it, sorted).

    Returns ``(usable, skipped)``; ``skipped`` rows are ``{"name", "reason"}`` for non-image files,
    unreadable or corrupt images, and images whose EXIF GPS is out of range (latitude 999: SfM's GPS priors
    would fail far into the build naming no image). Raises :class:`BadInputError` when the folder does not
    exist.
    """
    import cv2

    folder = Path(folder)
    if not folder.is_dir():
        raise BadInputError(f"{folder}: survey image folder does not exist")
    usable, skipped = [], []
    for p in sorted(q for q in folder.rglob("*") if q.is_file()):
        name = p.relative_to(folder).as_posix()
        if any(part.startswith(".") for part in Path(name).parts):
            continue
        if p.suffix.lower() not in IMAGE_SUFFIXES:
            skipped.append({"name": name, "reason": f"not an image (suffix {p.suffix or 'none'!r})"})
            continue
        reason = _check_jpeg_end(p) if p.suffix.lower() in (".jpg", ".jpeg") else None
        if reason is None:
            img = cv2.imread(str(p), cv2.IMREAD_REDUCED_GRAYSCALE_8 | cv2.IMREAD_IGNORE_ORIENTATION)
            if img is None or img.size == 0:
                reason = "unreadable or corrupt image"
            else:
                reason = read_exif(p).gps_problem()
        if reason:
            skipped.append({"name": name, "reason": reason})
        else:
            usable.append(name)
    return usable, skipped


def _camera_mode(folder: Path, names: Sequence[str]) -> tuple[Any, list[str], list[list[str]], int]:
    """Cameras by (image size, EXIF focal, make, model): one shared camera when all images agree, else
    one camera per group (a mixed fleet: each drone's camera estimated once, whatever the photo order).

    Returns ``(mode, names without EXIF focal, groups of names sharing a camera, longest side in pixels,
    to 8 px)``.
    """
    import cv2
    import pycolmap

    groups: dict[tuple, list[str]] = {}
    no_focal = []
    long_side = 0
    for n in names:
        info = read_exif(folder / n)
        if not info.has_focal:
            no_focal.append(n)
        img = cv2.imread(str(folder / n), cv2.IMREAD_REDUCED_GRAYSCALE_8 | cv2.IMREAD_IGNORE_ORIENTATION)
        key = (img.shape[:2], info.focal_mm, info.focal_35mm, info.make, info.model)
        long_side = max(long_side, 8 * max(img.shape[:2]))  # read at 1/8 size
        groups.setdefault(key, []).append(n)
    mode = pycolmap.CameraMode.SINGLE if len(groups) == 1 else pycolmap.CameraMode.AUTO
    return mode, no_focal, [g for g in groups.values()], long_side


def _camera_setup(opts: BuildOptions) -> dict:
    """Camera model and (known) parameters as they enter the database: part of the work fingerprint."""
    if opts.intrinsics:
        from edgeagent.survey.intrinsics import read_intrinsics

        k = read_intrinsics(opts.intrinsics)
        return {"model": k.model, "params": k.params_text, "size": [k.width, k.height], "fixed": opts.intrinsics_fixed}
    return {"model": opts.camera_model.upper()}


def _refine_flags(opts: BuildOptions) -> dict[str, bool]:
    """Which intrinsics bundle adjustment refines: none for fixed known intrinsics."""
    fixed = bool(opts.intrinsics) and opts.intrinsics_fixed
    return {"focal_length": not fixed, "extra_params": not fixed,
            "principal_point": opts.refine_principal_point and not fixed}


def _load_state(work: Path) -> dict:
    try:
        return json.loads((work / "state.json").read_text())
    except (OSError, ValueError):
        return {}


def _save_state(work: Path, state: dict) -> None:
    tmp = work / ".state.json.tmp"
    tmp.write_text(json.dumps(state, indent=2))
    tmp.replace(work / "state.json")


def _clear_work(work: Path) -> None:
    """Remove only what a build puts in its work folder (the folder may be user-given)."""
    for name in ("database.db", "database.db-wal", "database.db-shm", "state.json"):
        (work / name).unlink(missing_ok=True)
    shutil.rmtree(work / "sparse", ignore_errors=True)


def _pick_matcher(opts: BuildOptions, n: int) -> str:
    if opts.matcher:
        if opts.matcher not in MATCHERS:
            raise BadInputError(f"--matcher {opts.matcher!r}: choose one of {', '.join(MATCHERS)}")
        return opts.matcher
    if n <= EXHAUSTIVE_MAX:
        return "exhaustive"
    return "spatial" if opts.gps else "sequential"


def _match_stats(db: Any) -> dict[int, tuple[int, int]]:
    """Per image id: (verified pairs, best pair's inlier count)."""
    import pycolmap

    pair_ids, counts = db.read_two_view_geometry_num_inliers()
    stats: dict[int, list[int]] = {}
    for pid, k in zip(pair_ids, counts, strict=True):
        a, b = pycolmap.pair_id_to_image_pair(pid)
        for i in (a, b):
            s = stats.setdefault(i, [0, 0])
            if k > 0:
                s[0] += 1
            s[1] = max(s[1], int(k))
    return {i: (v[0], v[1]) for i, v in stats.items()}


def _read_models(sparse: Path) -> list[Any]:
    import pycolmap

    models = []
    for d in sorted(p for p in sparse.iterdir() if p.is_dir()) if sparse.is_dir() else []:
        if (d / "images.bin").is_file():
            r = pycolmap.Reconstruction()
            r.read_binary(str(d))
            models.append(r)
    return models


#: ``auto`` mapping: incremental attempts (another seed each) while the largest model registers fewer
#: images than this fraction, then global SfM. The incremental mapper picks its initial pair at random
#: and a poor one (forward motion along a street, a planar facade) can stall it; global SfM has no
#: initial pair.
RETRY_BELOW_FRACTION = 0.9
MAPPERS = ("auto", "incremental", "global")
_ATTEMPTS = {"auto": ("incremental", "incremental", "global"), "incremental": ("incremental",) * 3, "global": ("global",)}


def _map_with_retries(db_path: Path, images: Path, sparse: Path, usable: Sequence[str], opts: BuildOptions,
                      prog: Progress) -> str:
    """Map into ``sparse/<k>``, keeping the attempt whose largest model is biggest; returns its kind."""
    import pycolmap

    if opts.mapper not in MAPPERS:
        raise BadInputError(f"--mapper {opts.mapper!r}: choose one of {', '.join(MAPPERS)}")
    if sparse.exists():
        shutil.rmtree(sparse)
    sparse.mkdir()
    best_n, best_dir, best_kind = -1, None, ""
    attempts = _ATTEMPTS[opts.mapper]
    for attempt, kind in enumerate(attempts):
        trial = sparse / f".attempt{attempt}"
        trial.mkdir()
        counter = [0]

        def _next(counter: list[int] = counter, attempt: int = attempt) -> None:
            counter[0] += 1
            prog.phase("map", min(counter[0], len(usable)), len(usable), note=f"attempt {attempt + 1}")

        try:
            if kind == "incremental":
                mo = pycolmap.IncrementalPipelineOptions()
                mo.num_threads = opts.num_threads
                mo.random_seed = opts.seed + attempt
                mo.mapper.random_seed = opts.seed + attempt
                refine = _refine_flags(opts)
                mo.ba_refine_focal_length = refine["focal_length"]
                mo.ba_refine_extra_params = refine["extra_params"]
                mo.ba_refine_principal_point = refine["principal_point"]
                mo.mapper.abs_pose_refine_focal_length = refine["focal_length"]
                mo.mapper.abs_pose_refine_extra_params = refine["extra_params"]
                recs = pycolmap.incremental_mapping(db_path, images, trial, options=mo, next_image_callback=_next)
            else:
                prog.phase("map", 0, len(usable), note=f"attempt {attempt + 1}: global SfM ...")
                go = pycolmap.GlobalPipelineOptions()
                go.num_threads = opts.num_threads
                go.random_seed = opts.seed
                refine = _refine_flags(opts)
                go.mapper.bundle_adjustment.refine_focal_length = refine["focal_length"]
                go.mapper.bundle_adjustment.refine_extra_params = refine["extra_params"]
                go.mapper.bundle_adjustment.refine_principal_point = refine["principal_point"]
                recs = pycolmap.global_mapping(db_path, images, trial, options=go)
                # Global SfM keeps only well-constrained tracks; retriangulating with the poses fixed,
                # two-view tracks included, roughly triples the tie points (lund: 1874 -> 5315 points,
                # 0.55 px reprojection error).
                tri = pycolmap.IncrementalPipelineOptions()
                tri.num_threads = opts.num_threads
                tri.triangulation.ignore_two_view_tracks = False
                tri.ba_refine_focal_length = refine["focal_length"]
                tri.ba_refine_extra_params = refine["extra_params"]
                tri.ba_refine_principal_point = refine["principal_point"]
                for k in list(recs):
                    (trial / str(k)).mkdir(exist_ok=True)
                    recs[k] = pycolmap.triangulate_points(
                        recs[k], db_path, images, trial / str(k), clear_points=False, options=tri
                    )
                    recs[k].write_binary(str(trial / str(k)))
        except Exception as exc:
            raise SurveyError(f"{db_path}: {kind} mapping failed ({exc})") from exc
        n = max((r.num_reg_images() for r in recs.values()), default=0)
        if n > best_n:
            if best_dir is not None:
                shutil.rmtree(best_dir)
            best_n, best_dir, best_kind = n, trial, kind
        else:
            shutil.rmtree(trial)
        if best_n >= RETRY_BELOW_FRACTION * len(usable) or attempt == len(attempts) - 1:
            break
        prog.info(f"survey: {kind} mapping attempt {attempt + 1} registered {n} of {len(usable)} images, retrying"
                  f"{' with global SfM' if attempts[attempt + 1] == 'global' else ''}")
    for d in best_dir.iterdir():
        d.rename(sparse / d.name)
    best_dir.rmdir()
    return best_kind


@dataclass
class _Build:
    """What the steps of one :func:`build_survey` run hand on: inputs, the work folder and its state."""

    images: Path
    out: Path
    opts: BuildOptions
    prog: Progress
    timings: dict[str, float]
    resumed: list[str]
    usable: list[str] = field(default_factory=list)
    skipped: list[dict[str, str]] = field(default_factory=list)
    mode: Any = None
    no_focal: list[str] = field(default_factory=list)
    groups: list[list[str]] = field(default_factory=list)
    octave: int = -1
    work: Path = Path()
    db_path: Path = Path()
    state: dict = field(default_factory=dict)

    def save(self) -> None:
        _save_state(self.work, self.state)


def build_survey(
    images: str | os.PathLike,
    out: str | os.PathLike,
    options: BuildOptions | None = None,
    *,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Build the reference bundle ``out`` from the survey photos in ``images``; returns the report.

    The report (also the CLI's ``--json``) holds: images found / usable / registered, skipped files and
    images left out with reasons, images without EXIF focal, the georeference (method, residuals in
    site metres), phase timings (s) and the bundle path. Raises :class:`BadInputError` for bad inputs
    (exit 2) and :class:`SurveyError` when the survey does not reconstruct (exit 1); ``out`` is untouched
    in both cases.
    """
    import pycolmap

    opts = options or BuildOptions()
    b = _Build(Path(images), Path(out), opts, progress or Progress(), timings={}, resumed=[])
    t_start = time.perf_counter()
    _check_options(b.out, opts)
    scan(b)
    open_work(b)
    pycolmap.logging.minloglevel = 0 if log.isEnabledFor(logging.DEBUG) else 2
    extract(b)
    matcher, id_of, stats, n_pairs = match(b)
    rec, registered, left_out = reconstruct(b, id_of, stats, n_pairs)
    georef = georeference(b, rec)
    write(b, rec, registered, left_out, matcher, georef)
    descriptors = describe(b)
    b.prog.close()
    b.timings["total_s"] = time.perf_counter() - t_start
    return {
        "bundle": str(b.out),
        "work_dir": str(b.work),
        "images_found": len(b.usable) + len(b.skipped),
        "images_usable": len(b.usable),
        "images_registered": len(registered),
        "registered_fraction": round(len(registered) / len(b.usable), 4),
        "points": rec.num_points3D(),
        "skipped": b.skipped,
        "left_out": left_out,
        "no_exif_focal": b.no_focal,
        "matcher": matcher,
        "mapper": b.state.get("mapped"),
        "resumed": b.resumed,
        "georeference": _short_georef(georef[0]),
        "descriptors": descriptors,
        "timings": {k: round(v, 2) for k, v in b.timings.items()},
        "options": {k: v for k, v in asdict(opts).items() if v is not None} | {"sift_first_octave": b.octave},
    }


def _check_options(out: Path, opts: BuildOptions) -> None:
    """:class:`BadInputError` for an existing ``out`` without ``overwrite`` and contradictory or missing
    georeference files, before any work is done."""
    if out.exists() and not opts.overwrite:
        raise BadInputError(f"{out}: already exists (use --overwrite to replace it)")
    if opts.georef and opts.gps:
        raise BadInputError("--georef and --gps: choose one georeference")
    if opts.georef and not Path(opts.georef).is_file():
        raise BadInputError(f"{opts.georef}: georeference CSV does not exist")
    if opts.gcp_observations and not Path(opts.gcp_observations).is_file():
        raise BadInputError(f"{opts.gcp_observations}: GCP observations file does not exist")
    if opts.gcp_observations and not opts.georef and not is_odm_gcp_list(opts.gcp_observations):
        raise BadInputError("--gcp-observations image,gcp,u,v CSV needs --georef GCPS.csv (name,x,y,z); "
                            "OpenDroneMap's gcp_list.txt carries its own positions")
    from edgeagent.survey.intrinsics import CAMERA_MODELS, read_intrinsics

    if opts.camera_model.upper() not in CAMERA_MODELS:
        raise BadInputError(f"--camera-model {opts.camera_model!r}: choose one of {', '.join(CAMERA_MODELS)}")
    if opts.intrinsics:
        read_intrinsics(opts.intrinsics)
    if opts.check_points and not opts.gcp_observations:
        raise BadInputError("--check-points needs --gcp-observations (the GCPs they name)")


def scan(b: _Build) -> None:
    """The usable photos (at least 2, else :class:`BadInputError`), the skipped files with reasons, the
    images without EXIF focal length and pycolmap's camera mode (one shared camera when all agree)."""
    import pycolmap

    t = time.perf_counter()
    images, prog = b.images, b.prog
    b.usable, b.skipped = scan_images(images)
    for s in b.skipped:
        prog.info(f"survey: skipped {images / s['name']}: {s['reason']}")
    if len(b.usable) < 2:
        listed = f"; skipped: {', '.join(s['name'] for s in b.skipped[:5])}" if b.skipped else ""
        raise BadInputError(f"{images}: {len(b.usable)} usable survey image(s), at least 2 are needed{listed}")
    b.mode, b.no_focal, b.groups, long_side = _camera_mode(images, b.usable)
    if b.opts.intrinsics:
        # One known camera for every photo (their size is checked against it at import).
        b.mode, b.no_focal, b.groups = pycolmap.CameraMode.SINGLE, [], [list(b.usable)]
    b.octave = first_octave_for(b.opts, long_side)
    if b.no_focal:
        prog.info(
            f"survey: warning: {len(b.no_focal)} image(s) without EXIF focal length get a prior of 1.2 x the "
            f"long side: {', '.join(b.no_focal[:5])}{' ...' if len(b.no_focal) > 5 else ''}"
        )
    b.timings["scan_s"] = time.perf_counter() - t
    cams = "one camera" if len(b.groups) == 1 else f"{len(b.groups)} cameras (by size, EXIF focal, make, model)"
    prog.phase("scan", note=f"{len(b.usable)} image(s), {len(b.skipped)} skipped, {cams}")


def open_work(b: _Build) -> None:
    """The work folder (``opts.work`` or ``<out>.work``) and its resumable state: cleared with ``fresh``,
    or when the photos or extraction options differ from the last run's (its fingerprint)."""
    opts = b.opts
    b.work = work = Path(opts.work) if opts.work else work_dir_for(b.out)
    b.db_path = work / "database.db"
    if opts.fresh:
        _clear_work(work)
    work.mkdir(parents=True, exist_ok=True)
    b.state = _load_state(work)
    fingerprint = {
        "images": b.usable,
        "camera_mode": b.mode.name,
        "max_features": opts.max_features,
        "max_image_size": opts.max_image_size,
        "sift_first_octave": b.octave,
        "camera": _camera_setup(opts),
        "camera_groups": b.groups,
    }
    if b.state.get("fingerprint") != fingerprint:
        # Different photos or extraction options: the old database would mix two surveys.
        if b.db_path.exists() or b.state:
            b.prog.info(f"survey: {work}: inputs changed since the last run, starting over")
        _clear_work(work)
        b.state = {"fingerprint": fingerprint}
        b.save()


def extract(b: _Build) -> None:
    """Import the photos into the pycolmap database once, then SIFT in chunks of ``2 x num_threads``
    images, recording each chunk in the state so that an interrupted build resumes where it stopped."""
    import pycolmap

    t = time.perf_counter()
    opts, images, db_path, state, prog = b.opts, b.images, b.db_path, b.state, b.prog
    reader = pycolmap.ImageReaderOptions()
    cam = _camera_setup(opts)
    reader.camera_model = cam["model"]
    if "params" in cam:
        reader.camera_params = cam["params"]
    ext = pycolmap.FeatureExtractionOptions()
    ext.num_threads = opts.num_threads
    ext.max_image_size = opts.max_image_size
    ext.sift.max_num_features = opts.max_features
    ext.sift.first_octave = b.octave
    if not state.get("imported"):
        # All images enter the database first, so that a shared camera is created once, not per chunk.
        pycolmap.Database.open(db_path).close()
        try:
            # One import per camera group, each with one shared camera.
            for group in b.groups:
                pycolmap.import_images(db_path, images, camera_mode=pycolmap.CameraMode.SINGLE, image_names=group,
                                       options=reader)
        except Exception as exc:
            raise SurveyError(f"{images}: cannot import the images into {db_path} ({exc})") from exc
        if "size" in cam:
            try:
                _check_known_size(db_path, cam["size"], opts.intrinsics)
            except BadInputError:
                _clear_work(b.work)
                raise
        state["imported"] = True
        b.save()
    done = set(state.get("extracted", []))
    todo = [n for n in b.usable if n not in done]
    if not todo:
        b.resumed.append("extract")
    chunk = max(1, 2 * opts.num_threads)
    prog.phase("extract", len(done), len(b.usable))
    for k in range(0, len(todo), chunk):
        part = todo[k : k + chunk]
        try:
            pycolmap.extract_features(
                db_path, images, image_names=part, camera_mode=b.mode, reader_options=reader,
                extraction_options=ext, device=pycolmap.Device.cpu,
            )
        except Exception as exc:
            raise SurveyError(f"{images}: SIFT extraction failed on {part} ({exc})") from exc
        done.update(part)
        state["extracted"] = sorted(done)
        b.save()
        prog.phase("extract", len(done), len(b.usable))
    b.timings["extract_s"] = time.perf_counter() - t


def _check_known_size(db_path: Path, size: list[int], source: str) -> None:
    import pycolmap

    db = pycolmap.Database.open(db_path)
    try:
        bad = {(c.width, c.height) for c in db.read_all_cameras()} - {tuple(size)}
    finally:
        db.close()
    if bad:
        raise BadInputError(f"{source}: intrinsics for {size[0]}x{size[1]} images, but the survey has "
                            f"{', '.join(f'{w}x{h}' for w, h in sorted(bad))} images")


def match(b: _Build) -> tuple[str, dict[str, int], dict[int, tuple[int, int]], int]:
    """Match and verify image pairs (exhaustive, sequential or spatial; skipped when the state says this
    matcher already ran). Returns the matcher, image ids by name, per-image match stats and the number
    of verified pairs."""
    import pycolmap

    t = time.perf_counter()
    opts, db_path, state, prog = b.opts, b.db_path, b.state, b.prog
    device = pycolmap.Device.cpu
    matcher = _pick_matcher(opts, len(b.usable))
    if state.get("matched") != matcher:
        prog.phase("match", 0, 1, note=f"{matcher} ...")
        mo = pycolmap.FeatureMatchingOptions()
        mo.num_threads = opts.num_threads
        verify = pycolmap.TwoViewGeometryOptions()
        verify.ransac.random_seed = opts.seed
        try:
            if matcher == "exhaustive":
                pycolmap.match_exhaustive(db_path, matching_options=mo, verification_options=verify, device=device)
            elif matcher == "sequential":
                pycolmap.match_sequential(db_path, matching_options=mo, verification_options=verify, device=device)
            else:
                pycolmap.match_spatial(db_path, matching_options=mo, verification_options=verify, device=device)
        except Exception as exc:
            raise SurveyError(f"{db_path}: {matcher} matching failed ({exc})") from exc
        state["matched"] = matcher
        state.pop("mapped", None)
        b.save()
    else:
        b.resumed.append("match")
    b.timings["match_s"] = time.perf_counter() - t
    db = pycolmap.Database.open(db_path)
    try:
        id_of = {im.name: im.image_id for im in db.read_all_images()}
        stats = _match_stats(db)
        n_pairs = db.num_verified_image_pairs()
    finally:
        db.close()
    prog.phase("match", 1, 1, note=f"{matcher}: {n_pairs} verified image pair(s)")
    return matcher, id_of, stats, n_pairs


def reconstruct(
    b: _Build, id_of: dict[str, int], stats: dict[int, tuple[int, int]], n_pairs: int
) -> tuple[Any, set[str], list[dict[str, str]]]:
    """Incremental / global SfM (skipped when the state holds a model of this mapper option); returns the
    largest model, its registered image names and the images left out with reasons. :class:`SurveyError`
    when nothing reconstructs or the largest model holds under ``min_registered_fraction`` of the photos."""
    t = time.perf_counter()
    opts, state, prog, images, usable = b.opts, b.state, b.prog, b.images, b.usable
    sparse = b.work / "sparse"
    if not state.get("mapped") or state.get("mapper_option") != opts.mapper or state.get("refine", _refine_flags(opts)) != _refine_flags(opts):
        state["mapped"] = _map_with_retries(b.db_path, images, sparse, usable, opts, prog)
        state["mapper_option"] = opts.mapper
        state["refine"] = _refine_flags(opts)
        b.save()
    else:
        b.resumed.append("map")
    models = sorted(_read_models(sparse), key=lambda r: r.num_reg_images(), reverse=True)
    b.timings["map_s"] = time.perf_counter() - t
    if not models:
        best = max((s[1] for s in stats.values()), default=0)
        raise SurveyError(
            f"{images}: the survey does not reconstruct: too few matches ({n_pairs} verified image pair(s), "
            f"best pair {best} inlier match(es); photos need ~60 % overlap and texture)"
        )
    rec = models[0]
    registered = {rec.image(i).name for i in rec.reg_image_ids()}
    other_model = {rec2.image(i).name: k + 2 for k, rec2 in enumerate(models[1:]) for i in rec2.reg_image_ids()}
    left_out = []
    for n in usable:
        if n in registered:
            continue
        pairs, best = stats.get(id_of.get(n, -1), (0, 0))
        if n in other_model:
            reason = f"in a separate model (disconnected part #{other_model[n]})"
        elif pairs == 0:
            reason = "too few matches (no verified image pair)"
        else:
            reason = f"could not be registered ({pairs} verified pair(s), best {best} inlier matches)"
        left_out.append({"name": n, "reason": reason})
    prog.phase("map", len(registered), len(usable), note=f"largest of {len(models)} model(s): {len(registered)} registered")
    for lo in left_out:
        prog.info(f"survey: left out {lo['name']}: {lo['reason']}")
    need = max(2, int(np.ceil(opts.min_registered_fraction * len(usable))))
    if len(registered) < need:
        sizes = [m.num_reg_images() for m in models]
        raise SurveyError(
            f"{images}: the survey does not reconstruct as one model: disconnected parts of sizes {sizes}; the "
            f"largest registers {len(registered)} of {len(usable)} images (need {need}); add photos linking the parts"
        )
    return rec, registered, left_out


def georeference(b: _Build, rec: Any) -> tuple[dict, dict]:
    """The model into the site frame (:func:`~edgeagent.survey.georef_apply.georeference_model`): the
    georeference record (method, residuals in site metres) and the manifest's frame fields."""
    t = time.perf_counter()
    georef, frame = georeference_model(rec, b.images, b.opts, progress=b.prog)
    b.timings["georef_s"] = time.perf_counter() - t
    return georef, frame


def write(
    b: _Build, rec: Any, registered: set[str], left_out: list[dict[str, str]], matcher: str,
    georef: tuple[dict, dict],
) -> None:
    """The registered images' SIFT features and the manifest into the bundle ``out``
    (:func:`~edgeagent.survey.bundle.write_bundle`: a temporary sibling renamed at the end)."""
    import pycolmap

    t = time.perf_counter()
    record, frame = georef
    features = read_features(b.db_path, registered)
    manifest = {
        "source": {
            "kind": "build",
            "images_dir": str(b.images.resolve()),
            "images": b.usable,
            "skipped": b.skipped,
            "left_out": left_out,
            "no_exif_focal": b.no_focal,
            "matcher": matcher,
            "mapper": b.state.get("mapped"),
            "camera_mode": b.mode.name,
            "pycolmap": pycolmap.__version__,
        },
        "georeference": record,
        **frame,
    }
    write_bundle(
        b.out, rec, features, b.images, manifest, network_size=b.opts.network_size, overwrite=b.opts.overwrite,
        progress=lambda d, n: b.prog.phase("write", d, n),
    )
    b.timings["write_s"] = time.perf_counter() - t


def describe(b: _Build) -> str:
    """Global descriptors for retrieval (``opts.describe``, e.g. ``vlad``) or ``skipped``; see
    :func:`describe_bundle` (a failure there is a warning, the bundle stays usable)."""
    t = time.perf_counter()
    descriptors = describe_bundle(b.out, b.opts.describe, b.prog) if b.opts.describe else "skipped"
    b.timings["describe_s"] = time.perf_counter() - t
    return descriptors


def _short_georef(g: dict) -> dict:
    return {k: v for k, v in g.items() if k != "items"} | {"items": len(g.get("items", {}))}


def read_features(db_path: Path, names: set[str] | Sequence[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """SIFT keypoints (pixel-centre convention, original px) and uint8 descriptors per image name."""
    import pycolmap

    db = pycolmap.Database.open(db_path)
    try:
        out = {}
        for im in db.read_all_images():
            if im.name not in names:
                continue
            kp = np.asarray(db.read_keypoints(im.image_id), dtype=np.float32)
            desc = db.read_descriptors(im.image_id)
            d = np.asarray(desc.data if hasattr(desc, "data") else desc)
            if d.dtype != np.uint8:
                d = np.clip(np.round(d), 0, 255).astype(np.uint8)
            # COLMAP keypoints put (0,0) at the top-left pixel's corner; the bundle uses pixel centres.
            out[im.name] = (kp[:, :2] - 0.5, d.reshape(-1, 128))
        return out
    finally:
        db.close()


def describe_bundle(ref: Path, method: str, prog: Progress | None = None) -> str:
    """Compute the bundle's global descriptors with the retrieval stage; a warning (not a failure) when
    the retrieval stage is missing or fails, since ``edgeagent survey describe`` can add them later."""
    prog = prog or Progress()
    try:
        from edgeagent.retrieval.index import build_bundle_descriptors
    except ImportError as exc:
        prog.info(f"survey: warning: no global descriptors ({exc}); run 'edgeagent survey describe {ref}' later")
        return f"missing: {exc}"
    from edgeagent.survey.checksums import seal

    try:
        build_bundle_descriptors(Path(ref), method, progress=lambda d, n: prog.phase("describe", d, n))
    except (EdgeAgentError, OSError) as exc:  # retrieval's and the model's errors: the bundle stays usable (a bug still raises)
        prog.info(f"survey: warning: global descriptors ({method}) failed: {exc}; rerun 'edgeagent survey describe {ref}'")
        return f"failed: {exc}"
    finally:
        seal(Path(ref))  # the descriptors and reference.json changed: checksums follow
    return method

"""``edgeagent survey import``: a COLMAP model made elsewhere -> reference bundle.

COLMAP models carry keypoints (``points2D``) but not their descriptors, which live in COLMAP's database.
We compute SIFT descriptors at the stored keypoint locations with OpenCV: every stored keypoint takes
the descriptor of the OpenCV SIFT detection within ``SNAP_PX`` pixels (so scale and orientation are
SIFT's own); keypoints with no detection nearby get a descriptor at a fixed size, upright. Descriptors
are then normalised as COLMAP does (L1, square root, x512, uint8) so that they match pycolmap SIFT.
"""

from __future__ import annotations

import os
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from edgeagent.errors import BadInputError, SurveyError
from edgeagent.survey.build import BuildOptions, Progress, describe_bundle
from edgeagent.survey.bundle import read_image_bgr, write_bundle
from edgeagent.survey.crs import crs_label, frame_fields, parse_crs, rounded_origin
from edgeagent.survey.georef import is_odm_gcp_list, read_odm_geo_offset
from edgeagent.survey.georef_apply import apply_sim3, georeference_model

__all__ = ["import_colmap", "sift_descriptors_at", "colmap_normalise"]

#: A stored keypoint takes the descriptor of an OpenCV SIFT detection this close (pixels).
SNAP_PX = 1.5
#: Keypoint diameter (pixels) for stored keypoints without a nearby detection.
FALLBACK_SIZE_PX = 12.0


def colmap_normalise(desc: np.ndarray) -> np.ndarray:
    """Float SIFT (N,128) -> COLMAP's uint8 RootSIFT form (L1 normalise, sqrt, x512, clip)."""
    d = np.asarray(desc, dtype=np.float64)
    d = d / np.maximum(np.abs(d).sum(axis=1, keepdims=True), 1e-12)
    d = np.sqrt(d)
    return np.clip(np.round(512.0 * d), 0, 255).astype(np.uint8)


def sift_descriptors_at(gray: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, int]:
    """SIFT descriptors (N,128) uint8 for keypoints ``xy`` (N,2) in pixel-centre convention.

    Returns ``(descriptors, number snapped to a detection)``.
    """
    import cv2
    from scipy.spatial import cKDTree

    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    out = np.zeros((len(xy), 128), dtype=np.uint8)
    if not len(xy):
        return out, 0
    sift = cv2.SIFT_create(nfeatures=0)
    det, det_desc = sift.detectAndCompute(gray, None)
    snapped = np.zeros(len(xy), dtype=bool)
    if det:
        pos = np.array([k.pt for k in det])
        dist, idx = cKDTree(pos).query(xy, distance_upper_bound=SNAP_PX)
        snapped = np.isfinite(dist)
        out[snapped] = colmap_normalise(det_desc[idx[snapped]])
    rest = np.flatnonzero(~snapped)
    if len(rest):
        # class_id carries the row, since OpenCV drops keypoints too close to the border.
        kps = [cv2.KeyPoint(float(xy[j, 0]), float(xy[j, 1]), FALLBACK_SIZE_PX, 0.0, 0.0, 0, int(j)) for j in rest]
        kps2, d = sift.compute(gray, kps)
        if d is not None and len(kps2):
            rows = np.array([k.class_id for k in kps2], dtype=np.int64)
            out[rows] = colmap_normalise(d)
    return out, int(snapped.sum())


def keep_model_crs(rec: Any, crs_text: str) -> tuple[dict, dict]:
    """A model already georeferenced (COLMAP in a known CRS, OpenDroneMap's georeferenced model) keeps
    its CRS: ``crs_text`` is the CRS of its coordinates (EPSG:nnnn, WKT, PROJ, a .prj file) or ODM's
    ``odm_georeferencing_model_geo.txt`` (the CRS line, then the offset the coordinates are relative to).
    The model is shifted in place by its rounded mean so float32 site coordinates stay small; returns
    the ``(georeference record, frame fields)``. Raises :class:`BadInputError` for a geographic CRS (the
    model's coordinates must be metres)."""
    odm = read_odm_geo_offset(crs_text)
    offset = np.zeros(3)
    if odm is not None:
        crs_text, offset = odm
    crs = parse_crs(crs_text, "--crs")
    if crs is None:
        raise BadInputError("--crs local: a model in plain site metres needs no --crs")
    if not crs.is_projected:
        raise BadInputError(f"--crs {crs_label(crs)}: a model's coordinates are metres; give its projected CRS")
    centres = np.array([rec.image(i).projection_center() for i in rec.reg_image_ids()], dtype=np.float64) + offset
    origin = rounded_origin(centres)
    shift = np.eye(4)
    shift[:3, 3] = offset - origin
    apply_sim3(rec, shift)
    record = {"method": "model", "source": f"the imported model's own coordinates in {crs_label(crs)}",
              "model_offset": offset.tolist(), "residuals": None}
    return record, frame_fields(crs, origin)


def import_colmap(
    sparse_dir: str | os.PathLike,
    images: str | os.PathLike,
    out: str | os.PathLike,
    options: BuildOptions | None = None,
    *,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Turn the COLMAP model in ``sparse_dir`` (binary or text) plus its ``images`` into bundle ``out``.

    Georeferences like ``build`` (``--georef`` centres or GCPs, in ``--crs`` when given), or, with a
    ``--crs`` and no ``--georef``, keeps the model's own georeference (:func:`keep_model_crs`); returns
    the same report shape.
    """
    import cv2
    import pycolmap

    opts = replace(options or BuildOptions(), gps=False, position_priors=False)
    prog = progress or Progress()
    sparse_dir, images, out = Path(sparse_dir), Path(images), Path(out)
    t0 = time.perf_counter()
    if out.exists() and not opts.overwrite:
        raise BadInputError(f"{out}: already exists (use --overwrite to replace it)")
    if opts.gcp_observations and not opts.georef and not is_odm_gcp_list(opts.gcp_observations):
        raise BadInputError("--gcp-observations needs --georef GCPS.csv (name,x,y,z)")
    if not sparse_dir.is_dir():
        raise BadInputError(f"{sparse_dir}: COLMAP model folder does not exist")
    if not images.is_dir():
        raise BadInputError(f"{images}: image folder does not exist")
    if not any((sparse_dir / f).is_file() for f in ("images.bin", "images.txt")):
        raise BadInputError(f"{sparse_dir}: no COLMAP model here (need cameras, images and points3D .bin or .txt)")
    try:
        rec = pycolmap.Reconstruction(str(sparse_dir))
    except Exception as exc:
        raise BadInputError(f"{sparse_dir}: cannot read the COLMAP model ({exc})") from exc
    if rec.num_reg_images() < 2 or rec.num_points3D() == 0:
        raise SurveyError(
            f"{sparse_dir}: the model has {rec.num_reg_images()} registered image(s) and "
            f"{rec.num_points3D()} point(s); a reference needs >= 2 images and 3D points"
        )
    names = sorted(rec.image(i).name for i in rec.reg_image_ids())
    missing = [n for n in names if not (images / n).is_file()]
    if missing:
        raise BadInputError(f"{images}: {len(missing)} image(s) of the model are missing, e.g. {missing[:3]}")
    if opts.crs and not opts.georef and not opts.gcp_observations:
        georef, frame = keep_model_crs(rec, opts.crs)
        prog.info(f"survey: the model keeps its CRS {frame['crs']}; site origin {frame['origin']}")
    else:
        georef, frame = georeference_model(rec, images, opts, progress=prog)
    features: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    snapped_total = kp_total = 0
    by_name = {rec.image(i).name: rec.image(i) for i in rec.reg_image_ids()}
    for k, n in enumerate(names):
        im = by_name[n]
        xy = np.array([p.xy for p in im.points2D], dtype=np.float64).reshape(-1, 2) - 0.5
        gray = cv2.cvtColor(read_image_bgr(images / n), cv2.COLOR_BGR2GRAY)
        desc, snapped = sift_descriptors_at(gray, xy)
        features[n] = (xy.astype(np.float32), desc)
        snapped_total += snapped
        kp_total += len(xy)
        prog.phase("describe-kp", k + 1, len(names))
    manifest = {
        "source": {
            "kind": "import",
            "colmap": str(sparse_dir.resolve()),
            "images_dir": str(images.resolve()),
            "images": names,
            "skipped": [],
            "left_out": [],
            "sift_descriptors": "opencv at stored keypoints",
            "snapped_keypoints": snapped_total,
            "keypoints": kp_total,
            "pycolmap": pycolmap.__version__,
        },
        "georeference": georef,
        **frame,
    }
    write_bundle(out, rec, features, images, manifest, network_size=opts.network_size, overwrite=opts.overwrite,
                 progress=lambda d, n: prog.phase("write", d, n))
    descriptors = describe_bundle(out, opts.describe, prog) if opts.describe else "skipped"
    georef_short = {k: v for k, v in georef.items() if k != "items"} | {"items": len(georef.get("items", {}))}
    return {
        "bundle": str(out),
        "images_found": len(names),
        "images_usable": len(names),
        "images_registered": len(names),
        "registered_fraction": 1.0,
        "points": rec.num_points3D(),
        "keypoints": kp_total,
        "snapped_keypoints": snapped_total,
        "skipped": [],
        "left_out": [],
        "georeference": georef_short,
        "descriptors": descriptors,
        "timings": {"total_s": round(time.perf_counter() - t0, 2)},
    }

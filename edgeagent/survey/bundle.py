"""The reference bundle on disk (docs/survey.md, "Bundle layout"): reader and writer.

Layout of ``REF/``::

    reference.json         manifest (format, images in order, georeference, CRS + origin, network size)
    sparse/                COLMAP binary model (cameras.bin, images.bin, points3D.bin), site frame, metres, z up
    features.npz           per image (reference.json order), concatenated: keypoints (M,2) f32 original px,
                           point3d_ids (M,) i64 (-1 = none), descriptors (M,128) u8 SIFT, offsets (n+1,) i64,
                           names; plus a points cache point_ids (P,) i64, points_xyz (P,3) f64, points_rgb (P,3) u8
    images/<stem>.jpg      survey images resized once for the pointmap network (long side 512)
    descriptors.npy        global descriptors (n, D) float32, reference.json order (written by retrieval)
    retrieval/             descriptor model state (written by retrieval)

``features.npz`` is written uncompressed so that the loader can memory-map its members: opening a bundle
of 300 survey images costs one manifest parse, one COLMAP model read and a few mmaps, not a decode of
every descriptor.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from edgeagent.errors import BundleError, SurveyError
from edgeagent.manifest import update_manifest_fields, write_manifest
from edgeagent.pointmap.base import ImageMapping
from edgeagent.survey.checksums import seal

__all__ = [
    "FORMAT",
    "NETWORK_SIZE",
    "Keypoints",
    "TiePoints",
    "SurveyCamera",
    "ReferenceBundle",
    "write_bundle",
    "network_mapping_for",
    "camera_intrinsics",
    "read_image_bgr",
    "update_manifest",
]

#: ``reference.json`` ``format`` value this code reads and writes.
FORMAT = "edgeagent-reference/1"
#: Long side (pixels) of the survey images saved for the pointmap network.
NETWORK_SIZE = 512


@dataclass(frozen=True)
class Keypoints:
    """All SIFT keypoints of one survey image.

    ``xy`` (M,2) float32 in original-image pixels ((0,0) = centre of the top-left pixel, COLMAP's
    convention minus 0.5); ``point3d_ids`` (M,) int64, -1 where the keypoint has no 3D point;
    ``descriptors`` (M,128) uint8 SIFT.
    """

    xy: np.ndarray
    point3d_ids: np.ndarray
    descriptors: np.ndarray


@dataclass(frozen=True)
class TiePoints:
    """The keypoints of one survey image that have a 3D point: survey pixel <-> site coordinates.

    ``xy`` (K,2) float32 original-image pixels; ``xyz`` (K,3) float64 site frame (metres, z up);
    ``point3d_ids`` (K,) int64; ``descriptors`` (K,128) uint8 SIFT.
    """

    xy: np.ndarray
    xyz: np.ndarray
    point3d_ids: np.ndarray
    descriptors: np.ndarray


@dataclass(frozen=True)
class SurveyCamera:
    """Calibration and pose of one survey image.

    ``width``/``height`` pixels of the original image; ``K`` (3,3) float64 pixels (principal point in
    the (0,0)-at-pixel-centre convention, i.e. COLMAP's minus 0.5); ``dist`` OpenCV-order distortion
    ``(k1, k2, p1, p2[, k3])`` (zeros for pinhole models); ``cam_from_world`` (3,4) float64 maps site
    points (metres) to the OpenCV camera frame (x right, y down, z forward); ``centre`` (3,) float64
    site frame (metres).
    """

    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray
    cam_from_world: np.ndarray
    centre: np.ndarray
    #: COLMAP camera model name and its raw parameters (COLMAP's pixel convention).
    model: str = ""
    params: tuple[float, ...] = ()


def network_mapping_for(width: int, height: int, size: int = NETWORK_SIZE) -> ImageMapping:
    """Original ``width`` x ``height`` pixels -> the saved network image (long side ``size``, no crop)."""
    scale = size / float(max(width, height))
    return ImageMapping(
        orig_w=int(width),
        orig_h=int(height),
        net_w=max(1, round(width * scale)),
        net_h=max(1, round(height * scale)),
        scale=scale,
    )


def camera_intrinsics(camera: Any) -> tuple[np.ndarray, np.ndarray]:
    """A pycolmap camera -> ``(K (3,3), dist)`` in pixels with (0,0) at the top-left pixel's centre.

    COLMAP puts (0,0) at the top-left pixel's corner, hence the 0.5 shift of the principal point.
    Distortion is returned in OpenCV order ``(k1, k2, p1, p2[, k3])``.
    """
    name = camera.model.name
    p = [float(v) for v in camera.params]
    if name in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
        fx = fy = p[0]
        cx, cy = p[1], p[2]
        extra = p[3:]
    elif name in ("PINHOLE", "OPENCV", "FULL_OPENCV"):
        fx, fy, cx, cy = p[:4]
        extra = p[4:]
    else:
        raise SurveyError(f"camera {camera.camera_id}: model {name} is not supported (use a pinhole/radial/OpenCV model)")
    if name == "SIMPLE_RADIAL":
        dist = [extra[0], 0.0, 0.0, 0.0]
    elif name == "RADIAL":
        dist = [extra[0], extra[1], 0.0, 0.0]
    elif name == "OPENCV":
        dist = list(extra[:4])
    elif name == "FULL_OPENCV":
        dist = [extra[0], extra[1], extra[2], extra[3], extra[4]]
    else:
        dist = [0.0, 0.0, 0.0, 0.0]
    k = np.array([[fx, 0.0, cx - 0.5], [0.0, fy, cy - 0.5], [0.0, 0.0, 1.0]])
    return k, np.asarray(dist, dtype=np.float64)


def _npz_members(path: Path) -> dict[str, np.ndarray]:
    """Memory-map every member of an uncompressed ``.npz``; decompress the members that are not stored."""
    out: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as zf, open(path, "rb") as fh:
            for info in zf.infolist():
                key = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
                if info.compress_type != zipfile.ZIP_STORED:
                    with zf.open(info) as member:
                        out[key] = np.lib.format.read_array(member, allow_pickle=False)
                    continue
                # The local file header precedes the data: 30 bytes + name + extra field.
                fh.seek(info.header_offset)
                header = fh.read(30)
                name_len = int.from_bytes(header[26:28], "little")
                extra_len = int.from_bytes(header[28:30], "little")
                data_start = info.header_offset + 30 + name_len + extra_len
                fh.seek(data_start)
                version = np.lib.format.read_magic(fh)
                if version == (1, 0):
                    shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
                elif version == (2, 0):
                    shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
                else:
                    with zf.open(info) as member:
                        out[key] = np.lib.format.read_array(member, allow_pickle=False)
                    continue
                if dtype.hasobject:
                    raise BundleError(f"{path}: member {key} holds Python objects")
                if int(np.prod(shape)) == 0:
                    out[key] = np.zeros(shape, dtype=dtype)
                    continue
                out[key] = np.memmap(
                    path, dtype=dtype, mode="r", offset=fh.tell(), shape=shape, order="F" if fortran else "C"
                )
    except (OSError, zipfile.BadZipFile, ValueError) as exc:
        raise BundleError(f"{path}: cannot read features ({exc})") from exc
    return out


class ReferenceBundle:
    """A loaded reference bundle. Use :meth:`load`; every problem raises :class:`SurveyError` naming the path.

    Coordinates are in the site frame (metres, z up); ``origin`` (float64) is the site frame's origin
    expressed in the CRS, applied only at export. ``crs`` is a label (``local``, ``EPSG:NNNN`` or a CRS
    name) and ``crs_wkt`` the CRS itself (WKT2; None for ``local``). Bundles written before the WKT was
    stored carry the label only: an ``EPSG:NNNN`` one is resolved by pyproj when :attr:`crs_wkt` is read.
    """

    def __init__(self, root: Path, manifest: dict, reconstruction: Any, features: dict[str, np.ndarray]):
        self.root = root
        self.manifest = manifest
        self.reconstruction = reconstruction
        entries = manifest["images"]
        self.image_names: list[str] = [e["name"] for e in entries]
        self._entries = {e["name"]: e for e in entries}
        self._features = features
        self._offsets = np.asarray(features["offsets"], dtype=np.int64)
        self._index = {n: i for i, n in enumerate(self.image_names)}
        self.point_ids = np.asarray(features["point_ids"], dtype=np.int64)
        self.points_xyz = np.asarray(features["points_xyz"], dtype=np.float64)
        self.points_rgb = np.asarray(features["points_rgb"], dtype=np.uint8)
        self._row_of_point: np.ndarray | None = None
        self._image_ids = {img.name: iid for iid, img in reconstruction.images.items()}
        self._cameras: dict[str, SurveyCamera] = {}
        self._net_images: dict[str, np.ndarray] = {}
        georef = manifest.get("georeference") or {}
        self.crs: str = str(manifest.get("crs") or "local")
        self.origin = np.asarray(manifest.get("origin", [0.0, 0.0, 0.0]), dtype=np.float64)
        self._crs_wkt: str | None = manifest.get("crs_wkt") or None
        self.aoi: tuple = tuple(manifest.get("aoi") or ())
        self.georeference: dict = georef
        self.descriptors: np.ndarray | None = self._load_descriptors()
        #: What the load-time check covered (``sealed`` False: a bundle written before checksums).
        self.checked = None

    @property
    def crs_wkt(self) -> str | None:
        """The site frame's CRS as WKT2 (None for ``local``); resolved from an old bundle's ``EPSG:NNNN``
        label by pyproj. Raises :class:`SurveyError` for a label pyproj does not know."""
        if self._crs_wkt is None and self.crs != "local":
            from edgeagent.errors import BadInputError
            from edgeagent.survey.crs import crs_wkt, frame_crs

            try:
                self._crs_wkt = crs_wkt(frame_crs({"crs": self.crs}, str(self.root / "reference.json")))
            except BadInputError as exc:
                raise SurveyError(str(exc)) from None
        return self._crs_wkt

    # -- loading ---------------------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike, *, hashes: bool = False) -> ReferenceBundle:
        """Open ``REF/``: manifest, COLMAP model, features (memory-mapped) and global descriptors if any.

        Every load checks file sizes against ``checksums.json`` and walks the COLMAP binaries;
        ``hashes`` also checks every SHA-256 (the daemon's start-up). ``bundle.checked`` says what was
        covered."""
        import pycolmap

        from edgeagent.survey.checksums import verify

        root = Path(path)
        if not root.is_dir():
            raise BundleError(f"{root}: no reference bundle here (not a folder)")
        # Sizes against checksums.json and a bounded-memory walk of the COLMAP binaries, before pycolmap
        # may trust the counts they declare (a truncated points3D.bin would allocate for its count).
        checked = verify(root, hashes=hashes)
        mpath = root / "reference.json"
        try:
            manifest = json.loads(mpath.read_text())
        except FileNotFoundError as exc:
            raise BundleError(f"{mpath}: missing (not a reference bundle; make one with 'edgeagent survey build')") from exc
        except (OSError, ValueError) as exc:
            raise BundleError(f"{mpath}: unreadable manifest ({exc})") from exc
        if manifest.get("format") != FORMAT:
            raise BundleError(f"{mpath}: format is {manifest.get('format')!r}, this edgeagent reads {FORMAT!r}")
        if not isinstance(manifest.get("images"), list) or not manifest["images"]:
            raise BundleError(f"{mpath}: field 'images' is missing or empty")
        sparse = root / "sparse"
        for part in ("cameras.bin", "images.bin", "points3D.bin"):
            if not (sparse / part).is_file():
                raise BundleError(f"{sparse / part}: missing (the bundle's COLMAP model)")
        try:
            rec = pycolmap.Reconstruction()
            rec.read_binary(str(sparse))
        except Exception as exc:  # pycolmap raises plain RuntimeError/ValueError
            raise BundleError(f"{sparse}: cannot read the COLMAP model ({exc})") from exc
        fpath = root / "features.npz"
        if not fpath.is_file():
            raise BundleError(f"{fpath}: missing (per-image keypoints and descriptors)")
        feats = _npz_members(fpath)
        need = ("keypoints", "point3d_ids", "descriptors", "offsets", "names", "point_ids", "points_xyz", "points_rgb")
        missing = [k for k in need if k not in feats]
        if missing:
            raise BundleError(f"{fpath}: missing arrays {missing}")
        names = [str(n) for n in np.asarray(feats["names"])]
        want = [e["name"] for e in manifest["images"]]
        if names != want:
            raise BundleError(f"{fpath}: image names differ from {mpath} (bundle written by two different builds?)")
        if len(feats["offsets"]) != len(names) + 1 or int(feats["offsets"][-1]) != len(feats["keypoints"]):
            raise BundleError(f"{fpath}: offsets do not match the keypoints")
        bundle = cls(root, manifest, rec, feats)
        missing_img = [n for n in names if n not in bundle._image_ids]
        if missing_img:
            raise BundleError(f"{sparse}: images {missing_img[:5]} of {mpath} are not in the COLMAP model")
        bundle.checked = checked
        return bundle

    def _load_descriptors(self) -> np.ndarray | None:
        dpath = self.root / "descriptors.npy"
        if not dpath.is_file():
            return None
        try:
            d = np.load(dpath, mmap_mode="r")
        except (OSError, ValueError) as exc:
            raise BundleError(f"{dpath}: unreadable global descriptors ({exc})") from exc
        if d.ndim != 2 or d.shape[0] != len(self.image_names):
            raise BundleError(
                f"{dpath}: shape {d.shape} does not match {len(self.image_names)} images; "
                "rerun 'edgeagent survey describe'"
            )
        return np.asarray(d, dtype=np.float32)

    # -- per image -------------------------------------------------------------------------------------
    def _i(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise BundleError(f"{self.root}: no survey image named {name!r}") from None

    def keypoints(self, name: str) -> Keypoints:
        """All SIFT keypoints of survey image ``name`` (original-image pixels)."""
        i = self._i(name)
        a, b = int(self._offsets[i]), int(self._offsets[i + 1])
        return Keypoints(
            xy=np.asarray(self._features["keypoints"][a:b], dtype=np.float32),
            point3d_ids=np.asarray(self._features["point3d_ids"][a:b], dtype=np.int64),
            descriptors=np.asarray(self._features["descriptors"][a:b], dtype=np.uint8),
        )

    def point_rows(self, point3d_ids: np.ndarray) -> np.ndarray:
        """Rows of ``points_xyz`` for COLMAP point3D ids (-1 where unknown)."""
        if self._row_of_point is None:
            size = int(self.point_ids.max()) + 1 if len(self.point_ids) else 1
            lut = np.full(size, -1, dtype=np.int64)
            lut[self.point_ids] = np.arange(len(self.point_ids))
            self._row_of_point = lut
        ids = np.asarray(point3d_ids, dtype=np.int64)
        lut = self._row_of_point
        ok = (ids >= 0) & (ids < len(lut))
        out = np.full(ids.shape, -1, dtype=np.int64)
        out[ok] = lut[ids[ok]]
        return out

    def tie_points(self, name: str) -> TiePoints:
        """Keypoints of ``name`` that have a 3D point, with that point's site coordinates (metres)."""
        kp = self.keypoints(name)
        rows = self.point_rows(kp.point3d_ids)
        keep = rows >= 0
        return TiePoints(
            xy=kp.xy[keep],
            xyz=self.points_xyz[rows[keep]],
            point3d_ids=kp.point3d_ids[keep],
            descriptors=kp.descriptors[keep],
        )

    def camera(self, name: str) -> SurveyCamera:
        """Calibration and site-frame pose of survey image ``name``."""
        self._i(name)
        if name not in self._cameras:
            img = self.reconstruction.image(self._image_ids[name])
            cam = self.reconstruction.camera(img.camera_id)
            k, dist = camera_intrinsics(cam)
            cfw = np.asarray(img.cam_from_world().matrix(), dtype=np.float64)
            centre = -cfw[:, :3].T @ cfw[:, 3]
            self._cameras[name] = SurveyCamera(
                width=int(cam.width),
                height=int(cam.height),
                K=k,
                dist=dist,
                cam_from_world=cfw,
                centre=centre,
                model=cam.model.name,
                params=tuple(float(v) for v in cam.params),
            )
        return self._cameras[name]

    def network_mapping(self, name: str) -> ImageMapping:
        """Mapping from the original survey image to its saved network image (pixels)."""
        e = self._entries[self.image_names[self._i(name)]]
        return ImageMapping(
            orig_w=int(e["width"]), orig_h=int(e["height"]), net_w=int(e["net_w"]), net_h=int(e["net_h"]),
            scale=float(e["net_scale"]),
        )

    def network_image(self, name: str) -> np.ndarray:
        """The saved network-size survey image, RGB uint8 (H, W, 3); cached after the first read."""
        import cv2

        if name not in self._net_images:
            e = self._entries[self.image_names[self._i(name)]]
            path = self.root / e["network_image"]
            bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if bgr is None:
                raise BundleError(f"{path}: missing or unreadable network image")
            self._net_images[name] = np.ascontiguousarray(bgr[:, :, ::-1])
        return self._net_images[name]

    def __len__(self) -> int:
        return len(self.image_names)

    def __repr__(self) -> str:
        return f"ReferenceBundle({str(self.root)!r}, images={len(self)}, points={len(self.point_ids)})"


# -- writer --------------------------------------------------------------------------------------------


def _network_file_names(names: Sequence[str]) -> dict[str, str]:
    """``images/<stem>.jpg`` per image, made unique when two names share a stem."""
    out: dict[str, str] = {}
    used: set[str] = set()
    for n in names:
        stem = Path(n).with_suffix("").as_posix().replace("/", "__")
        cand, k = f"{stem}.jpg", 1
        while cand in used:
            cand, k = f"{stem}_{k}.jpg", k + 1
        used.add(cand)
        out[n] = f"images/{cand}"
    return out


def read_image_bgr(path: Path) -> np.ndarray:
    """Read an image as OpenCV BGR uint8 *ignoring EXIF orientation*, as COLMAP does, so pixels agree."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None:
        raise SurveyError(f"{path}: unreadable image")
    return img


def write_bundle(
    out: str | os.PathLike,
    reconstruction: Any,
    features: Mapping[str, tuple[np.ndarray, np.ndarray]],
    image_dir: str | os.PathLike,
    manifest: Mapping[str, Any],
    *,
    network_size: int = NETWORK_SIZE,
    overwrite: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Write a reference bundle atomically: everything goes into a temporary sibling folder, then renamed.

    ``reconstruction`` is a pycolmap model already in the site frame; ``features`` maps each registered
    image name to ``(keypoints (M,2) original px with (0,0) at the top-left pixel's centre, descriptors
    (M,128) uint8)`` in the same order as the model's points2D. ``manifest`` holds extra
    ``reference.json`` fields (georeference, crs, origin, source, ...). Returns the bundle path.
    """
    import cv2

    out = Path(out)
    image_dir = Path(image_dir)
    if out.exists() and not overwrite:
        raise SurveyError(f"{out}: already exists (use --overwrite to replace it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    reg = sorted(
        (reconstruction.image(i) for i in reconstruction.reg_image_ids()), key=lambda im: im.name
    )
    names = [im.name for im in reg]
    if not names:
        raise SurveyError(f"{out}: the model has no registered image, nothing to write")
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        (tmp / "sparse").mkdir()
        (tmp / "images").mkdir()
        reconstruction.write_binary(str(tmp / "sparse"))
        net_files = _network_file_names(names)
        entries, kps, pids, descs, offsets = [], [], [], [], [0]
        for k, im in enumerate(reg):
            if im.name not in features:
                raise SurveyError(f"{out}: no features for registered image {im.name}")
            xy, desc = features[im.name]
            xy = np.asarray(xy, dtype=np.float32).reshape(-1, 2)
            desc = np.asarray(desc, dtype=np.uint8).reshape(-1, 128)
            n2d = im.num_points2D()
            if len(xy) != n2d or len(desc) != n2d:
                raise SurveyError(
                    f"{out}: image {im.name} has {n2d} points2D in the model but {len(xy)} keypoints / "
                    f"{len(desc)} descriptors"
                )
            ids = np.array(
                [p.point3D_id if p.has_point3D() else -1 for p in im.points2D], dtype=np.int64
            ).reshape(-1)
            kps.append(xy)
            pids.append(ids)
            descs.append(desc)
            offsets.append(offsets[-1] + n2d)
            cam = reconstruction.camera(im.camera_id)
            mapping = network_mapping_for(cam.width, cam.height, network_size)
            src = read_image_bgr(image_dir / im.name)
            if src.shape[1] != cam.width or src.shape[0] != cam.height:
                raise SurveyError(
                    f"{image_dir / im.name}: image is {src.shape[1]}x{src.shape[0]} px but the model's camera "
                    f"is {cam.width}x{cam.height}"
                )
            small = cv2.resize(src, (mapping.net_w, mapping.net_h), interpolation=cv2.INTER_AREA)
            if not cv2.imwrite(str(tmp / net_files[im.name]), small, [cv2.IMWRITE_JPEG_QUALITY, 95]):
                raise SurveyError(f"{tmp / net_files[im.name]}: cannot write network image")
            entries.append(
                {
                    "name": im.name,
                    "width": int(cam.width),
                    "height": int(cam.height),
                    "network_image": net_files[im.name],
                    "net_w": mapping.net_w,
                    "net_h": mapping.net_h,
                    "net_scale": mapping.scale,
                    "num_keypoints": int(n2d),
                    "num_tie_points": int((ids >= 0).sum()),
                }
            )
            if progress:
                progress(k + 1, len(reg))
        point_ids = np.array(sorted(reconstruction.point3D_ids()), dtype=np.int64)
        pts = reconstruction.points3D
        xyz = np.array([pts[int(i)].xyz for i in point_ids], dtype=np.float64).reshape(-1, 3)
        rgb = np.array([pts[int(i)].color for i in point_ids], dtype=np.uint8).reshape(-1, 3)
        np.savez(
            tmp / "features.npz",
            keypoints=np.concatenate(kps).astype(np.float32),
            point3d_ids=np.concatenate(pids).astype(np.int64),
            descriptors=np.concatenate(descs).astype(np.uint8),
            offsets=np.asarray(offsets, dtype=np.int64),
            names=np.asarray(names, dtype=str),
            point_ids=point_ids,
            points_xyz=xyz,
            points_rgb=rgb,
        )
        doc = {
            "format": FORMAT,
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "crs": "local",
            "crs_wkt": None,
            "origin": [0.0, 0.0, 0.0],
            "aoi": [],
            "network_size": int(network_size),
            **dict(manifest),
            "images": entries,
        }
        write_manifest(tmp, doc)
        seal(tmp)
        _replace_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _replace_dir(src: Path, dst: Path) -> None:
    """Rename ``src`` to ``dst``; an existing ``dst`` is moved aside first and removed only afterwards."""
    old = None
    if dst.exists():
        old = dst.with_name(f".{dst.name}.old-{os.getpid()}")
        if old.exists():
            shutil.rmtree(old)
        dst.rename(old)
    try:
        src.rename(dst)
    except OSError:
        if old is not None:
            old.rename(dst)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def update_manifest(ref: str | os.PathLike, **fields: Any) -> dict:
    """Rewrite ``reference.json`` with ``fields`` changed (:func:`edgeagent.manifest.update_manifest_fields`,
    atomic) and seal the bundle again; returns the new manifest. :class:`SurveyError` naming the file when
    the manifest is unreadable."""
    doc = update_manifest_fields(ref, SurveyError, **fields)
    seal(Path(ref))
    return doc

"""A geometrically consistent reference bundle made without SfM, for benchmarks and fast tests.

Nadir cameras on a grid at ``height`` metres look at random ground points (z in [0, 2] m); every point
seen by an image is a tie point whose keypoint is its exact projection, so a consumer (PnP, tie-point
lookup) can be checked against known geometry. Non-tie keypoints fill each image up to
``keypoints_per_image``. Descriptors of one 3D point agree across images (plus noise), as SIFT does.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from edgeagent.survey.bundle import write_bundle

__all__ = ["fabricate_bundle"]


def fabricate_bundle(
    out: str | os.PathLike,
    *,
    n_images: int = 300,
    keypoints_per_image: int = 8000,
    n_points: int = 100_000,
    width: int = 1600,
    height: int = 1200,
    focal: float = 1400.0,
    altitude: float = 40.0,
    seed: int = 0,
    overwrite: bool = False,
) -> Path:
    """Write a synthetic bundle to ``out`` (site frame, metres) and return its path.

    The source images (textured noise) are written to ``out``'s sibling ``<out>.src/``.
    """
    import cv2
    import pycolmap

    out = Path(out)
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n_images)))
    spacing = 0.35 * altitude * width / focal  # ~65 % overlap between neighbours
    extent = spacing * side
    pts = np.column_stack(
        [rng.uniform(-0.1 * extent, 1.1 * extent, (n_points, 2)), rng.uniform(0.0, 2.0, n_points)]
    )
    colors = rng.integers(0, 256, (n_points, 3), dtype=np.uint8)
    base_desc = rng.integers(0, 200, (n_points, 128), dtype=np.int16)

    src = out.with_name(out.name + ".src")
    src.mkdir(parents=True, exist_ok=True)
    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera.create_from_model_name(1, "SIMPLE_RADIAL", focal, width, height)
    rec.add_camera_with_trivial_rig(cam)
    # Camera looking straight down: x right = site +x, y down = site -y, z forward = site -z.
    r = np.diag([1.0, -1.0, -1.0])
    k = np.array([[focal, 0, width / 2 - 0.5], [0, focal, height / 2 - 0.5], [0, 0, 1]])
    features: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    tracks: dict[int, list[tuple[int, int]]] = {}
    tex = cv2.resize(rng.integers(0, 256, (height // 8, width // 8, 3), dtype=np.uint8), (width, height))
    for i in range(n_images):
        image_id = i + 1
        name = f"img_{i:04d}.jpg"
        centre = np.array([(i % side + 0.5) * spacing, (i // side + 0.5) * spacing, altitude])
        t = -r @ centre
        cam_pts = pts @ r.T + t
        uv = cam_pts @ k.T
        uv = uv[:, :2] / uv[:, 2:3]
        vis = np.flatnonzero((uv[:, 0] >= 0) & (uv[:, 0] < width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] < height - 1))
        vis = vis[: keypoints_per_image // 2]
        n_fill = max(0, keypoints_per_image - len(vis))
        xy = np.concatenate([uv[vis], rng.uniform([0, 0], [width - 1, height - 1], (n_fill, 2))]).astype(np.float64)
        noise = rng.integers(-8, 9, (len(vis), 128))
        desc = np.concatenate(
            [np.clip(base_desc[vis] + noise, 0, 255), rng.integers(0, 200, (n_fill, 128))]
        ).astype(np.uint8)
        # COLMAP keypoints put (0,0) at the top-left pixel's corner; the bundle stores pixel centres.
        image = pycolmap.Image(name=name, keypoints=xy + 0.5, camera_id=1, image_id=image_id)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(np.column_stack([r, t])))
        features[name] = (xy.astype(np.float32), desc)
        for idx, p in enumerate(vis):
            tracks.setdefault(int(p), []).append((image_id, idx))
        cv2.imwrite(str(src / name), tex)
    for p, obs in tracks.items():
        if len(obs) < 2:
            continue
        track = pycolmap.Track([pycolmap.TrackElement(a, b) for a, b in obs])
        rec.add_point3D(pts[p], track, colors[p])
    manifest = {
        "source": {"kind": "fabricated", "seed": seed, "images": str(src)},
        "georeference": {"method": "fabricated", "residuals": {"median_m": 0.0, "max_m": 0.0, "items": {}}},
    }
    return write_bundle(out, rec, features, src, manifest, overwrite=overwrite)

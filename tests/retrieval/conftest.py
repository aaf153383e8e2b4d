"""Retrieval fixtures: a few real photos (lund, OpenSfM's BSD data) at network size, and a bundle folder."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

LUND = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "lund" / "images"
if not LUND.is_dir():
    LUND = Path("/work/shared/data/lund/images")

#: Six photos of three different buildings (pairs overlap), enough for a codebook and a real ranking.
NAMES = ["01.jpg", "02.jpg", "08.jpg", "09.jpg", "16.jpg", "22.jpg"]


@pytest.fixture(scope="session")
def lund_images() -> dict[str, np.ndarray]:
    """name -> RGB uint8 image, long side 512 (as the bundle's network images)."""
    if not LUND.is_dir():
        pytest.skip(f"{LUND}: lund photos not available")
    out = {}
    for n in NAMES:
        bgr = cv2.imread(str(LUND / n), cv2.IMREAD_COLOR)
        assert bgr is not None, LUND / n
        s = 512 / max(bgr.shape[:2])
        small = cv2.resize(bgr, (round(bgr.shape[1] * s), round(bgr.shape[0] * s)), interpolation=cv2.INTER_AREA)
        out[n] = np.ascontiguousarray(small[:, :, ::-1])
    return out


@pytest.fixture(scope="session")
def trained_vlad(lund_images):
    from edgeagent.retrieval.vlad import VladDescriptor

    v = VladDescriptor(k=32)
    v.train(list(lund_images.values()))
    return v


def write_ref(root: Path, images: dict[str, np.ndarray], features: bool = False) -> Path:
    """A hand-made bundle folder: reference.json + images/<stem>.jpg (+ features.npz from OpenCV SIFT).

    features.npz marks every keypoint as a tie point and records ``features.normalization = L2``
    (OpenCV's SIFT, not COLMAP's RootSIFT).
    """
    (root / "images").mkdir(parents=True, exist_ok=True)
    entries = []
    kps, pids, descs, offsets = [], [], [], [0]
    sift = cv2.SIFT_create(nfeatures=2000)
    for name, rgb in images.items():
        bgr = np.ascontiguousarray(rgb[:, :, ::-1])
        rel = f"images/{Path(name).stem}.jpg"
        assert cv2.imwrite(str(root / rel), bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])
        entries.append({"name": name, "network_image": rel, "width": rgb.shape[1], "height": rgb.shape[0]})
        if features:
            k, d = sift.detectAndCompute(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), None)
            kps.append(np.array([p.pt for p in k], np.float32))
            descs.append(np.clip(d, 0, 255).astype(np.uint8))
            pids.append(np.arange(len(k), dtype=np.int64) + 100_000 * len(entries))
            offsets.append(offsets[-1] + len(k))
    manifest = {"format": "edgeagent-reference/1", "images": entries}
    if features:
        manifest["features"] = {"normalization": "L2"}
        np.savez(
            root / "features.npz",
            keypoints=np.concatenate(kps),
            point3d_ids=np.concatenate(pids),
            descriptors=np.concatenate(descs),
            offsets=np.array(offsets, np.int64),
            names=np.array(list(images), dtype=str),
        )
    (root / "reference.json").write_text(json.dumps(manifest, indent=2))
    return root


def perturb(rgb: np.ndarray) -> np.ndarray:
    """Resized to 80 %, cropped by 5 % on each side and JPEG-recompressed at quality 60."""
    h, w = rgb.shape[:2]
    c = rgb[int(0.05 * h) : int(0.95 * h), int(0.05 * w) : int(0.95 * w)]
    c = cv2.resize(c, (int(c.shape[1] * 0.8), int(c.shape[0] * 0.8)), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", c[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 60])
    assert ok
    return np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[:, :, ::-1])

"""Global descriptors of a reference bundle's survey images (``REF/descriptors.npy`` + ``REF/retrieval/``).

Called at the end of ``edgeagent survey build`` and by ``edgeagent survey describe REF --method M``.
Reads only ``reference.json`` and ``REF/images/`` so it does not depend on the rest of the bundle.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from edgeagent.errors import RetrievalError
from edgeagent.manifest import update_manifest_fields
from edgeagent.retrieval.base import load_image_rgb
from edgeagent.retrieval.methods import STATE_DIR, make_descriptor

__all__ = ["build_bundle_descriptors", "survey_image_paths", "DESCRIPTORS_FILE"]

DESCRIPTORS_FILE = "descriptors.npy"


def survey_image_paths(ref_dir: Path) -> tuple[list[str], list[Path], dict]:
    """(names, network-image paths, manifest) in ``reference.json`` order; RetrievalError naming the file."""
    ref_dir = Path(ref_dir)
    mpath = ref_dir / "reference.json"
    try:
        manifest = json.loads(mpath.read_text())
    except FileNotFoundError:
        raise RetrievalError(f"{mpath}: not found (is {ref_dir} a reference bundle?)") from None
    except (OSError, ValueError) as e:
        raise RetrievalError(f"{mpath}: unreadable manifest ({e})") from None
    entries = manifest.get("images") if isinstance(manifest, dict) else None
    if not isinstance(entries, list):
        raise RetrievalError(f"{mpath}: field 'images' must be a list of image entries")
    if not entries:
        raise RetrievalError(f"{mpath}: empty survey ('images' lists no image), nothing to describe")
    names, paths = [], []
    for i, e in enumerate(entries):
        if not isinstance(e, dict) or not isinstance(e.get("name"), str) or not e["name"]:
            raise RetrievalError(f"{mpath}: images[{i}] has no 'name'")
        name = e["name"]
        if isinstance(e.get("network_image"), str):
            p = ref_dir / e["network_image"]
        else:
            # Without an explicit entry the writer's convention is images/<stem>.jpg.
            p = ref_dir / "images" / (Path(name).with_suffix("").as_posix().replace("/", "__") + ".jpg")
        names.append(name)
        paths.append(p)
    return names, paths, manifest


def build_bundle_descriptors(
    ref_dir: Path,
    method: str = "vlad",
    *,
    progress: Callable[[int, int], None] | None = None,
) -> None:
    """Train ``method`` on the bundle's network images and write ``descriptors.npy`` and its state.

    Writes ``REF/descriptors.npy`` ((n_images, D) float32, unit rows, reference.json order), the
    descriptor state under ``REF/retrieval/`` and ``reference.json["descriptor"]`` =
    ``{"method", "dim", "trained_on", "created", "describe_s", ...}`` (manifest rewritten atomically).
    RetrievalError names the manifest or the image file on any problem (empty survey, unreadable image,
    NaN descriptor).
    """
    ref_dir = Path(ref_dir)
    names, paths, _ = survey_image_paths(ref_dir)
    images = [load_image_rgb(p) for p in paths]
    desc = make_descriptor(method)
    t0 = time.perf_counter()
    desc.train(images)
    train_s = time.perf_counter() - t0
    rows = []
    t1 = time.perf_counter()
    for i, (img, p) in enumerate(zip(images, paths, strict=True)):
        try:
            rows.append(desc.describe(img))
        except RetrievalError as e:
            raise RetrievalError(f"{p}: {e}") from None
        if progress:
            progress(i + 1, len(images))
    describe_s = (time.perf_counter() - t1) / len(images)
    mat = np.stack(rows).astype(np.float32)
    state = desc.save(ref_dir / STATE_DIR)
    tmp = ref_dir / (".descriptors.tmp.npy")
    np.save(tmp, mat)
    os.replace(tmp, ref_dir / DESCRIPTORS_FILE)
    info = {
        "method": desc.method,
        "dim": int(mat.shape[1]),
        "trained_on": len(images),
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "train_s": round(train_s, 3),
        "describe_s": round(describe_s, 4),
        "file": DESCRIPTORS_FILE,
        **state,
    }
    # Re-read right before writing (inside update_manifest_fields) so that fields another stage wrote meanwhile survive.
    update_manifest_fields(ref_dir, RetrievalError, descriptor=info, descriptor_method=desc.method)



"""Pick the survey images for a camera frame: cosine top-k, then geometric re-ranking; per-camera cache.

``Retriever.query(frame)`` ranks the survey images by the cosine similarity of global descriptors
(``REF/descriptors.npy``), keeps ``top_k`` and, with ``rerank``, re-orders them by the number of frame
SIFT features that match the candidate's *tie points* (keypoints with a 3D point, from
``REF/features.npz``) under Lowe's ratio test and survive a RANSAC fundamental-matrix check. Tie points
are what registration uses, so the count is a direct proxy for "this survey image can register the
frame".

``ViewCache`` lets the daemon skip retrieval while a camera looks at the same scene: it keeps, per
camera, the chosen survey image and the frame's similarity to it at choice time, and asks for a new
retrieval once the similarity falls below ``reretrieve_below`` times that value. The same drop flags a
view change (a PTZ move or a crane slew).
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from edgeagent.errors import RetrievalError
from edgeagent.retrieval.base import check_descriptor, check_descriptor_matrix, check_image
from edgeagent.retrieval.vlad import rootsift, sift_features

__all__ = [
    "Candidate",
    "Retriever",
    "SAME_VIEW_NCC",
    "view_thumbnail",
    "ViewCache",
    "ViewDecision",
    "top_k_cosine",
    "reretrieve_needed",
    "view_change_needed",
    "ratio_matches",
    "ransac_inliers",
]


@dataclass(frozen=True)
class Candidate:
    """One retrieved survey image.

    ``score``: cosine similarity of global descriptors in [-1, 1]; ``n_matches``: ratio-test SIFT matches
    with the image's tie points; ``n_verified``: those consistent with one fundamental matrix (RANSAC).
    The two counts are None when re-ranking is off.
    """

    name: str
    index: int
    score: float
    n_matches: int | None = None
    n_verified: int | None = None


def top_k_cosine(matrix: np.ndarray, query: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices and cosine similarities of the ``k`` rows of ``matrix`` (n, D unit rows) closest to ``query``.

    Sorted by decreasing similarity; ``k`` is clipped to n.
    """
    # einsum's single-threaded loop, not BLAS: on a busy 2-core box a multi-threaded sgemv waits for its
    # worker threads to be scheduled (8 ms medians measured through the CLI vs 0.6 ms for einsum).
    s = np.einsum("ij,j->i", matrix, np.asarray(query, dtype=matrix.dtype))
    k = max(1, min(int(k), len(s)))
    if k < len(s):
        idx = np.argpartition(-s, k - 1)[:k]
    else:
        idx = np.arange(len(s))
    idx = idx[np.argsort(-s[idx], kind="stable")]
    return idx, s[idx]


def ratio_matches(desc_a: np.ndarray, desc_b: np.ndarray, ratio: float = 0.8) -> np.ndarray:
    """Lowe ratio-test matches between two sets of unit float32 descriptors -> (m, 2) int index pairs."""
    import cv2

    if len(desc_a) < 1 or len(desc_b) < 2:
        return np.zeros((0, 2), np.int64)
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(
        np.ascontiguousarray(desc_a, np.float32), np.ascontiguousarray(desc_b, np.float32), k=2
    )
    pairs = [(m[0].queryIdx, m[0].trainIdx) for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)


def ransac_inliers(xy_a: np.ndarray, xy_b: np.ndarray, threshold_px: float = 4.0, seed: int = 0) -> int:
    """Matches (m, 2) px in each image consistent with one fundamental matrix (RANSAC); 0 below 8 matches."""
    import cv2

    if len(xy_a) < 8:
        return 0
    cv2.setRNGSeed(seed)
    _, mask = cv2.findFundamentalMat(
        np.asarray(xy_a, np.float64), np.asarray(xy_b, np.float64), cv2.FM_RANSAC, threshold_px, 0.999
    )
    return 0 if mask is None else int(mask.sum())


class _TieFeatures:
    """Tie-point SIFT per survey image, from a ReferenceBundle or straight from ``features.npz``.

    Each image's arrays are made once (under a lock) and then shared read-only by every camera thread."""

    def __init__(self, root: Path, bundle: Any = None, normalization: str = "L1_ROOT"):
        self._lock = threading.Lock()
        self.bundle = bundle
        self.root_sift_stored = normalization.upper() == "L1_ROOT"
        self.cache: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.npz = None
        if bundle is None:
            path = root / "features.npz"
            try:
                z = np.load(path, allow_pickle=False)
                names = [str(n) for n in z["names"]]
                self.npz = {k: z[k] for k in ("keypoints", "point3d_ids", "descriptors", "offsets")}
            except (OSError, KeyError, ValueError) as e:
                raise RetrievalError(f"{path}: cannot read tie-point features for re-ranking ({e})") from None
            self.index = {n: i for i, n in enumerate(names)}
            self.path = path

    def get(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(xy (K, 2) original survey px, RootSIFT (K, 128) float32) of the image's tie points."""
        with self._lock:
            return self._get(name)

    def _get(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        if name in self.cache:
            return self.cache[name]
        if self.bundle is not None:
            tp = self.bundle.tie_points(name)
            xy, desc = np.asarray(tp.xy, np.float32), np.asarray(tp.descriptors)
        else:
            if name not in self.index:
                raise RetrievalError(f"{self.path}: no features for survey image {name!r}")
            i = self.index[name]
            a, b = int(self.npz["offsets"][i]), int(self.npz["offsets"][i + 1])
            keep = self.npz["point3d_ids"][a:b] >= 0
            xy = self.npz["keypoints"][a:b][keep].astype(np.float32)
            desc = self.npz["descriptors"][a:b][keep]
        # Frame features are RootSIFT; COLMAP stores RootSIFT (L1_ROOT) already, OpenCV-style SIFT
        # (L2) is converted, so that both sides live in one space.
        d = desc.astype(np.float32)
        if self.root_sift_stored:
            d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        else:
            d = rootsift(d)
        d.setflags(write=False)
        out = (xy, d)
        self.cache[name] = out
        return out


class Retriever:
    """Survey-image retrieval for camera frames over one reference bundle.

    ``ref``: a bundle folder or a loaded ``edgeagent.survey.bundle.ReferenceBundle``. ``descriptor``
    defaults to the method recorded in ``reference.json["descriptor"]`` with its state from
    ``REF/retrieval/``. Re-ranking reads the tie-point features only when first needed.
    """

    def __init__(
        self,
        ref: Any,
        top_k: int = 3,
        rerank: bool = True,
        *,
        descriptor: Any = None,
        ratio: float = 0.8,
        ransac: bool = True,
        verify_long_side: int = 1024,
        verify_keypoints: int = 2000,
    ):
        from edgeagent.retrieval.methods import load_descriptor

        if isinstance(ref, (str, Path)):
            self.root, self.bundle = Path(ref), None
        else:
            self.root, self.bundle = Path(ref.root), ref
        self.names = self._names()
        dpath = self.root / "descriptors.npy"
        try:
            mat = np.load(dpath, allow_pickle=False)
        except FileNotFoundError:
            raise RetrievalError(f"{dpath}: not found; run `edgeagent survey describe {self.root}`") from None
        except (OSError, ValueError) as e:
            raise RetrievalError(f"{dpath}: unreadable ({e})") from None
        self.matrix = check_descriptor_matrix(mat, str(dpath))
        if len(self.matrix) != len(self.names):
            raise RetrievalError(
                f"{dpath}: {len(self.matrix)} rows but reference.json lists {len(self.names)} images; "
                f"rerun `edgeagent survey describe {self.root}`"
            )
        self.descriptor = descriptor if descriptor is not None else load_descriptor(self.root)
        self.top_k = int(top_k)
        self.rerank = bool(rerank)
        self.ratio = float(ratio)
        self.ransac = bool(ransac)
        self.verify_long_side = int(verify_long_side)
        self.verify_keypoints = int(verify_keypoints)
        self._ties: _TieFeatures | None = None
        self._ties_lock = threading.Lock()

    def _names(self) -> list[str]:
        if self.bundle is not None:
            return list(self.bundle.image_names)
        mpath = self.root / "reference.json"
        try:
            entries = json.loads(mpath.read_text())["images"]
            return [str(e["name"]) for e in entries]
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise RetrievalError(f"{mpath}: cannot read the image list ({e})") from None

    def _sift_normalization(self) -> str:
        # The bundle's SIFT is pycolmap's unless the manifest says otherwise (features.normalization).
        try:
            doc = self.bundle.manifest if self.bundle is not None else json.loads((self.root / "reference.json").read_text())
            feats = doc.get("features")
            return str(feats.get("normalization", "L1_ROOT")) if isinstance(feats, dict) else "L1_ROOT"
        except (OSError, ValueError, AttributeError):
            return "L1_ROOT"

    def describe(self, frame_rgb: np.ndarray) -> np.ndarray:
        """The frame's global descriptor (D,) float32 unit vector."""
        return check_descriptor(self.descriptor.describe(check_image(frame_rgb, "frame")), "frame")

    def rank(self, frame_desc: np.ndarray, k: int | None = None) -> list[Candidate]:
        """Top-k survey images by cosine similarity of a precomputed frame descriptor (no re-ranking)."""
        q = check_descriptor(frame_desc, "frame descriptor")
        if q.size != self.matrix.shape[1]:
            raise RetrievalError(f"frame descriptor has {q.size} values, the bundle's have {self.matrix.shape[1]}")
        idx, s = top_k_cosine(self.matrix, q, self.top_k if k is None else k)
        return [Candidate(self.names[i], int(i), float(v)) for i, v in zip(idx, s, strict=True)]

    def similarity(self, frame_desc: np.ndarray, name: str) -> float:
        """Cosine similarity of a frame descriptor to survey image ``name``."""
        try:
            i = self.names.index(name)
        except ValueError:
            raise RetrievalError(f"survey image {name!r} is not in {self.root}") from None
        return float(self.matrix[i] @ np.asarray(frame_desc, np.float32))

    def verify(self, frame_rgb: np.ndarray, candidates: list[Candidate]) -> list[Candidate]:
        """Count tie-point matches per candidate and re-rank by (verified, matches, score)."""
        with self._ties_lock:
            if self._ties is None:
                self._ties = _TieFeatures(self.root, self.bundle, self._sift_normalization())
        xy_f, d_f = sift_features(frame_rgb, self.verify_long_side, self.verify_keypoints)
        out = []
        for c in candidates:
            xy_s, d_s = self._ties.get(c.name)
            m = ratio_matches(d_f, d_s, self.ratio)
            n_ver = ransac_inliers(xy_f[m[:, 0]], xy_s[m[:, 1]]) if self.ransac else len(m)
            out.append(replace(c, n_matches=len(m), n_verified=n_ver))
        out.sort(key=lambda c: (-c.n_verified, -c.n_matches, -c.score))
        return out

    def query(self, frame_rgb: np.ndarray, frame_desc: np.ndarray | None = None) -> list[Candidate]:
        """Best survey images for a frame ((H, W, 3) uint8 RGB), best first.

        ``frame_desc`` skips describing the frame again when the caller already has it (ViewCache).
        """
        if frame_desc is None:
            frame_desc = self.describe(frame_rgb)
        cands = self.rank(frame_desc)
        return self.verify(frame_rgb, cands) if self.rerank else cands


def reretrieve_needed(sim_now: float, sim_at_choice: float, below: float) -> bool:
    """True when the frame has moved away from the cached survey image.

    ``sim_now`` / ``sim_at_choice``: cosine similarity of the current / choosing frame to the cached
    survey image; ``below``: the config fraction ``[retrieval] reretrieve_below``. A non-finite
    similarity, or a choice that was no better than unrelated (similarity <= 0), always asks again.
    """
    if not (np.isfinite(sim_now) and np.isfinite(sim_at_choice)) or sim_at_choice <= 0.0:
        return True
    return bool(sim_now < below * sim_at_choice)


@dataclass(frozen=True)
class ViewDecision:
    """What :meth:`ViewCache.check` decided for one frame of one camera.

    ``retrieve``: run retrieval for this frame; ``view_changed``: the view moved since the cached choice
    (not set for a camera's first frame), usable as a PTZ-movement / crane-slew signal; ``similarity``:
    the frame's cosine similarity to the cached survey image and ``frame_similarity`` to the frame the
    choice was made on (None without a cached choice); ``cached``: the cached survey image's name.
    """

    retrieve: bool
    view_changed: bool
    similarity: float | None
    cached: str | None
    frame_similarity: float | None = None


#: Thumbnail size (px) and correlation at or above which a frame shows the same view as the frame last
#: described. On the small sim (consecutive crane-camera frames): 1.000 while a camera holds still,
#: 0.22-0.73 across a pan or slew step; H.264 and sensor noise average out at this size.
THUMB_SIZE = (64, 36)
SAME_VIEW_NCC = 0.98


def view_thumbnail(image_rgb: np.ndarray) -> np.ndarray:
    """A (64*36,) float32 zero-mean unit-norm grey thumbnail of an RGB frame (a few ms at 1080p)."""
    import cv2

    grey = cv2.cvtColor(np.ascontiguousarray(image_rgb[..., :3]), cv2.COLOR_RGB2GRAY)
    t = cv2.resize(grey, THUMB_SIZE, interpolation=cv2.INTER_AREA).astype(np.float32).ravel()
    t -= t.mean()
    n = float(np.linalg.norm(t))
    return t / n if n > 1e-6 else t


@dataclass(frozen=True)
class _Choice:
    name: str
    similarity: float
    frame: np.ndarray


def view_change_needed(frame_similarity: float, below: float) -> bool:
    """True when the frame no longer looks like the frame the cached choice was made on.

    Frame-to-frame similarity of an unchanged view stays near 1 (0.91-0.95 with the simulator's sensor
    noise) and falls to 0.5-0.8 after a 3 degree pan, while the similarity to the survey image barely
    moves (both measured by ``edgeagent bench retrieval --sim``); ``below`` <= 0 disables the test.
    """
    if below <= 0.0:
        return False
    return bool(not np.isfinite(frame_similarity) or frame_similarity < below)


class ViewCache:
    """Per-camera cache of the chosen survey image (see the module docstring).

    ``descriptors``/``names``: the bundle's descriptor matrix and image names (``Retriever.matrix`` and
    ``.names``). Two tests ask for a new retrieval: the frame's similarity to the cached survey image
    fell below ``reretrieve_below`` x its value at choice time (:func:`reretrieve_needed`), or its
    similarity to the frame the choice was made on fell below ``view_change_below``
    (:func:`view_change_needed`). Not thread-safe: one worker per camera name.
    """

    def __init__(
        self, descriptors: np.ndarray, names: list[str], reretrieve_below: float = 0.85, view_change_below: float = 0.85
    ):
        if not 0.0 < reretrieve_below <= 1.0:
            raise RetrievalError(f"retrieval.reretrieve_below: expected a fraction in (0, 1], got {reretrieve_below!r}")
        if not 0.0 <= view_change_below <= 1.0:
            raise RetrievalError(f"retrieval.view_change_below: expected a value in [0, 1], got {view_change_below!r}")
        self.matrix = np.asarray(descriptors, np.float32)
        self.index = {n: i for i, n in enumerate(names)}
        self.below = float(reretrieve_below)
        self.view_below = float(view_change_below)
        self._choice: dict[str, _Choice] = {}
        self._thumbs: dict[str, np.ndarray] = {}

    def same_view(self, camera: str, thumb: np.ndarray) -> bool:
        """True when ``camera`` has a cached choice and ``thumb`` (:func:`view_thumbnail`) correlates with
        the thumbnail of the frame last described at least :data:`SAME_VIEW_NCC`: the view has not moved,
        so neither the descriptor nor a retrieval is needed."""
        t = self._thumbs.get(camera)
        if t is None or camera not in self._choice or t.shape != thumb.shape:
            return False
        return bool(float(t @ thumb) >= SAME_VIEW_NCC)

    def remember_view(self, camera: str, thumb: np.ndarray) -> None:
        """Keep ``thumb`` as the thumbnail of ``camera``'s frame just described."""
        self._thumbs[camera] = np.asarray(thumb, np.float32)

    def choice(self, camera: str) -> str | None:
        """The cached survey image for ``camera`` (None if none yet)."""
        c = self._choice.get(camera)
        return c.name if c else None

    def similarity(self, camera: str, frame_desc: np.ndarray) -> float | None:
        """Cosine similarity of a frame descriptor to ``camera``'s cached survey image (None if none)."""
        c = self._choice.get(camera)
        if c is None:
            return None
        return float(self.matrix[self.index[c.name]] @ np.asarray(frame_desc, np.float32))

    def check(self, camera: str, frame_desc: np.ndarray) -> ViewDecision:
        """Decide for one frame descriptor whether ``camera`` needs a new retrieval."""
        c = self._choice.get(camera)
        if c is None:
            return ViewDecision(retrieve=True, view_changed=False, similarity=None, cached=None)
        q = np.asarray(frame_desc, np.float32)
        s = float(self.matrix[self.index[c.name]] @ q)
        fs = float(c.frame @ q)
        moved = reretrieve_needed(s, c.similarity, self.below) or view_change_needed(fs, self.view_below)
        return ViewDecision(retrieve=moved, view_changed=moved, similarity=s, cached=c.name, frame_similarity=fs)

    def needs_retrieval(self, camera: str, frame_desc: np.ndarray) -> bool:
        """Shorthand for ``check(camera, frame_desc).retrieve``."""
        return self.check(camera, frame_desc).retrieve

    def choose(self, camera: str, name: str, frame_desc: np.ndarray) -> float:
        """Cache ``name`` as ``camera``'s survey image; returns the similarity recorded as its baseline."""
        if name not in self.index:
            raise RetrievalError(f"survey image {name!r} is not in the bundle")
        q = np.array(frame_desc, np.float32)
        s = float(self.matrix[self.index[name]] @ q)
        self._choice[camera] = _Choice(name, s, q)
        return s

    def forget(self, camera: str) -> None:
        """Drop the cached choice (e.g. after a failed registration with it)."""
        self._choice.pop(camera, None)
        self._thumbs.pop(camera, None)

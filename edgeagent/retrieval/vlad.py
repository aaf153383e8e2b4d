"""VLAD over RootSIFT: the weights-free global descriptor, trained on the survey's own images.

Pipeline per image (Jégou et al. 2010; Arandjelović & Zisserman 2012/2013 for RootSIFT and intra-norm):
  grey image at ``long_side`` px -> OpenCV SIFT (at most ``max_keypoints``, strongest first) -> RootSIFT
  (L1 normalise, square root) -> hard-assign each to the nearest of ``k`` codebook centres -> per-centre
  sum of residuals -> intra-normalisation (L2 per centre) -> signed square root (power 0.5) -> L2 ->
  optional PCA whitening (fitted on the survey's own VLAD vectors) -> L2.

The codebook is k-means (``cv2.kmeans``, k-means++ seeding, fixed seed) over RootSIFT sampled from the
survey images, so the vocabulary is the site's own: gravel, formwork and columns, not a generic one.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from edgeagent.errors import RetrievalError
from edgeagent.retrieval.base import check_descriptor, check_image, resize_long_side

__all__ = ["VladParams", "VladDescriptor", "rootsift", "sift_features", "vlad_encode", "STATE_FILE"]

#: File under REF/retrieval/ holding the codebook (and PCA) of a trained VLAD descriptor.
STATE_FILE = "codebook.npz"


@dataclass(frozen=True)
class VladParams:
    """VLAD settings; stored with the codebook so that queries use exactly what the survey used."""

    #: Codebook size (descriptor dimension is k * 128 before PCA).
    k: int = 32
    #: Images are downscaled so the long side is at most this many pixels before SIFT.
    long_side: int = 512
    #: SIFT keypoints kept per image (strongest responses); bounds the describe time.
    max_keypoints: int = 1500
    #: RootSIFT vectors sampled from the survey to fit the codebook.
    train_samples: int = 100_000
    #: PCA-whitened output dimension; 0 keeps the raw k*128 VLAD vector.
    pca_dim: int = 0
    #: Fixed seed: the same survey always gives the same codebook.
    seed: int = 0


def rootsift(desc: np.ndarray) -> np.ndarray:
    """SIFT descriptors (M, 128), any scale -> RootSIFT (M, 128) float32 with unit L2 rows."""
    d = np.asarray(desc, dtype=np.float32)
    d = d / np.maximum(np.abs(d).sum(axis=1, keepdims=True), 1e-12)
    return np.sqrt(np.maximum(d, 0.0)).astype(np.float32)


def sift_features(image_rgb: np.ndarray, long_side: int, max_keypoints: int) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV SIFT on the downscaled grey image.

    An image too flat for SIFT's threshold as it is (fog, haze) is equalised first, by the same rule as
    ``registration.contrast = "auto"`` (:func:`edgeagent.contrast.equalise`); any other
    image, a survey image of a clear day included, is described as it is.

    Returns keypoint positions (M, 2) float32 in the *input* image's pixels and RootSIFT descriptors
    (M, 128) float32 (unit L2 rows). M may be 0 for a featureless image.
    """
    import cv2

    from edgeagent.contrast import equalise

    small, s = resize_long_side(image_rgb, long_side)
    grey, _ = equalise(cv2.cvtColor(small, cv2.COLOR_RGB2GRAY), "auto")
    sift = cv2.SIFT_create(nfeatures=int(max_keypoints))
    kps, desc = sift.detectAndCompute(grey, None)
    if desc is None or len(kps) == 0:
        return np.zeros((0, 2), np.float32), np.zeros((0, 128), np.float32)
    xy = np.array([k.pt for k in kps], dtype=np.float32) / np.float32(s)
    return xy, rootsift(desc)


def vlad_encode(desc: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Local descriptors (M, d) and codebook (k, d) -> raw VLAD (k*d,) float32, intra- and power-normalised.

    Not L2-normalised as a whole (the caller does that, after optional PCA). A centre with no assigned
    descriptor contributes zeros.
    """
    x = np.asarray(desc, dtype=np.float32)
    c = np.asarray(centres, dtype=np.float32)
    k, d = c.shape
    out = np.zeros((k, d), np.float32)
    if len(x) == 0:
        return out.reshape(-1)
    d2 = (c * c).sum(1)[None, :] - 2.0 * (x @ c.T)
    assign = np.argmin(d2, axis=1)
    np.add.at(out, assign, x)
    counts = np.bincount(assign, minlength=k).astype(np.float32)
    out -= counts[:, None] * c
    norms = np.linalg.norm(out, axis=1, keepdims=True)
    out = np.where(norms > 1e-12, out / np.maximum(norms, 1e-12), 0.0)
    out = np.sign(out) * np.sqrt(np.abs(out))
    return out.reshape(-1).astype(np.float32)


class VladDescriptor:
    """VLAD over RootSIFT with a survey-trained codebook; see the module docstring."""

    method = "vlad"

    def __init__(self, params: VladParams | None = None, **overrides):
        self.params = VladParams(**{**asdict(params or VladParams()), **overrides})
        self.centres: np.ndarray | None = None
        self.pca_mean: np.ndarray | None = None
        self.pca_proj: np.ndarray | None = None
        self.trained_on = 0

    # ----- state
    @property
    def dim(self) -> int:
        if self.centres is None:
            raise RetrievalError("vlad: descriptor is not trained (no codebook)")
        return int(self.pca_proj.shape[0]) if self.pca_proj is not None else int(self.centres.size)

    def save(self, state_dir: Path) -> dict:
        """Write ``state_dir/codebook.npz``; returns manifest fields (params, state file)."""
        if self.centres is None:
            raise RetrievalError("vlad: cannot save an untrained descriptor")
        state_dir = Path(state_dir)
        state_dir.mkdir(parents=True, exist_ok=True)
        arrays = {"centres": self.centres, "params": np.array(json.dumps(asdict(self.params)))}
        if self.pca_proj is not None:
            arrays.update(pca_mean=self.pca_mean, pca_proj=self.pca_proj)
        arrays["trained_on"] = np.array(self.trained_on)
        tmp = state_dir / (STATE_FILE + ".tmp.npz")
        np.savez(tmp, **arrays)
        tmp.replace(state_dir / STATE_FILE)
        return {"params": asdict(self.params), "state": f"retrieval/{STATE_FILE}"}

    @classmethod
    def load(cls, state_dir: Path) -> VladDescriptor:
        """Read a codebook written by :meth:`save`; RetrievalError naming the file on any problem."""
        path = Path(state_dir) / STATE_FILE
        try:
            with np.load(path, allow_pickle=False) as z:
                params = VladParams(**json.loads(str(z["params"])))
                obj = cls(params)
                obj.centres = z["centres"].astype(np.float32)
                if "pca_proj" in z:
                    obj.pca_mean = z["pca_mean"].astype(np.float32)
                    obj.pca_proj = z["pca_proj"].astype(np.float32)
                obj.trained_on = int(z["trained_on"]) if "trained_on" in z else 0
        except FileNotFoundError:
            raise RetrievalError(f"{path}: VLAD codebook not found (run `edgeagent survey describe REF`)") from None
        except (OSError, KeyError, ValueError, TypeError) as e:
            raise RetrievalError(f"{path}: unreadable VLAD codebook: {e}") from None
        if obj.centres.ndim != 2 or obj.centres.shape[1] != 128 or not np.all(np.isfinite(obj.centres)):
            raise RetrievalError(f"{path}: codebook must be a finite (k, 128) array, got {obj.centres.shape}")
        return obj

    # ----- learning
    def features(self, image_rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Keypoints (M, 2) px in the input image and RootSIFT (M, 128) as used by :meth:`describe`."""
        p = self.params
        return sift_features(check_image(image_rgb, "image"), p.long_side, p.max_keypoints)

    def train(self, images: Sequence[np.ndarray]) -> None:
        """Fit the codebook (and PCA if ``pca_dim``) on the survey's RGB images."""
        if len(images) == 0:
            raise RetrievalError("vlad: cannot train on an empty survey (no images)")
        self.train_features([self.features(img)[1] for img in images])

    def train_features(self, feats: Sequence[np.ndarray]) -> None:
        """Fit on per-image RootSIFT arrays (M_i, 128), as :meth:`features` returns them."""
        import cv2

        if len(feats) == 0:
            raise RetrievalError("vlad: cannot train on an empty survey (no images)")
        p = self.params
        rng = np.random.default_rng(p.seed)
        per_image = max(1, p.train_samples // len(feats))
        pools = [d[rng.choice(len(d), per_image, replace=False)] if len(d) > per_image else d for d in feats]
        data = np.ascontiguousarray(np.concatenate(pools, axis=0), dtype=np.float32)
        if len(data) < p.k:
            raise RetrievalError(
                f"vlad: only {len(data)} SIFT features in {len(feats)} survey images, need at least k={p.k}"
            )
        cv2.setRNGSeed(p.seed)
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 25, 1e-4)
        _, _, centres = cv2.kmeans(data, p.k, None, crit, 1, cv2.KMEANS_PP_CENTERS)
        self.centres = centres.astype(np.float32)
        self.pca_mean = self.pca_proj = None
        self.trained_on = len(feats)
        if p.pca_dim > 0:
            self._fit_pca(np.stack([self._raw(d) for d in feats]))

    def _fit_pca(self, raw: np.ndarray) -> None:
        # Whitening from n survey images can estimate at most n-1 directions; the small-eigenvalue
        # regulariser keeps noise directions from being blown up (Jégou & Chum 2012).
        mean = raw.mean(axis=0)
        x = raw - mean
        _, s, vt = np.linalg.svd(x, full_matrices=False)
        d = min(self.params.pca_dim, max(1, len(raw) - 1))
        eig = (s[:d] ** 2) / max(1, len(raw) - 1)
        reg = eig.mean() * 0.1 + 1e-12
        self.pca_mean = mean.astype(np.float32)
        self.pca_proj = (vt[:d] / np.sqrt(eig + reg)[:, None]).astype(np.float32)

    def _raw(self, desc: np.ndarray) -> np.ndarray:
        v = vlad_encode(desc, self.centres)
        n = float(np.linalg.norm(v))
        return v / n if n > 1e-12 else v

    # ----- use
    def describe_features(self, desc: np.ndarray, what: str = "image") -> np.ndarray:
        """RootSIFT descriptors (M, 128) of one image -> (D,) unit VLAD vector."""
        if self.centres is None:
            raise RetrievalError("vlad: descriptor is not trained (no codebook)")
        v = self._raw(desc)
        if self.pca_proj is not None:
            v = self.pca_proj @ (v - self.pca_mean)
        return check_descriptor(v, what)

    def describe(self, image_rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB -> (D,) float32 unit VLAD vector."""
        _, d = self.features(image_rgb)
        if len(d) == 0:
            raise RetrievalError("vlad: no SIFT features in the image (blank or featureless frame?)")
        return self.describe_features(d)

"""Is a camera frame fit to register? A pure check on the image alone, run before any registration method.

imports: numpy, OpenCV; used by: registration (``register_frame``), pnp (its rejection reasons).

A frame the sensor could not expose (night, a covered lens) or that holds no contrast a feature detector
can use (dense fog, glare) must be refused with the reason, never registered wrong. Every threshold is
derived from the detector the registration uses (OpenCV's SIFT, run on the frame resized to
:data:`edgeagent.registration.pnp.SIFT_MAX_SIDE`) and from sensor physics, not from any simulated frame:

- SIFT's contrast threshold: a difference-of-Gaussians extremum is kept when ``|D| >= 0.04 / 3`` of full
  scale (OpenCV's ``contrastThreshold`` 0.04 over ``nOctaveLayers`` 3; Lowe, IJCV 2004: 0.03), 3.4 grey
  levels. :data:`SIFT_CONTRAST`.
- Noise: the DoG of white noise of std ``s`` between Gaussians of 1.6 and 1.6 x 2^(1/3) px has std
  0.0511 ``s``; at ``s`` above :data:`NOISE_MAX` (0.087, 22 grey levels) the noise alone passes the
  contrast threshold at 3 standard deviations, so the keypoints are mostly noise: a frame that dark was
  exposed at the sensor's gain limit, with too few photons. The noise is estimated with Immerkaer's
  operator (Immerkaer, "Fast noise variance estimation", CVIU 1996), which texture inflates only upwards.
- Too dark: a mean below :data:`DARK_MEAN` (the capture stage's black-frame level, 12 grey levels) means
  auto-exposure ran out of gain.
- Blank: no pattern of luminance spread h gives a DoG response above h times the L1 norm of the DoG
  kernel's positive lobe, so a frame whose spread (1st-99th percentile) is below :data:`BLANK_SPREAD`
  cannot hold one keypoint: a blank picture or an occluded lens.
- Contrast: a keypoint is a pixel whose DoG passes the threshold, so fewer such pixels than
  ``10 x registration.min_inliers`` cannot give ``min_inliers`` inliers even if one match in ten is right.
  Below 1 % of the pixels (:data:`LOW_CONTRAST_FRACTION`) the detector cannot fill its 5000-keypoint budget
  on a 960 x 540 frame (0.96 %): pnp's too-few-matches rejection then says the frame is low-contrast.

**Contrast normalisation** (``registration.contrast``, :func:`sift_grey`): SIFT's threshold is absolute, so a
frame whose contrast fog or haze has scaled down (airlight: ``I = J t + A (1 - t)``, every difference times
the transmission ``t``) loses its keypoints although its noise is far below them. ``clahe`` equalises every
frame's grey image (CLAHE: Zuiderveld, Graphics Gems IV, 1994; OpenCV's defaults, clip 2.0 over 8 x 8
tiles, so no tile's contrast is stretched more than about 2x) before SIFT; ``auto`` equalises only a frame
that cannot fill SIFT's budget as it is (under :data:`LOW_CONTRAST_FRACTION` of its pixels above the
threshold), and leaves every other frame as SIFT always saw it. The gate then judges the image SIFT will see:
its contrast count and its noise (an equalised noisy frame is refused for the noise the stretch amplified);
the mean and the blank-frame spread stay the sensor's.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from edgeagent.contrast import (
    CLAHE_CLIP,
    CLAHE_TILES,
    CONTRAST_MODES,
    LOW_CONTRAST_FRACTION,
    SIFT_CONTRAST,
    SIGMA,
    SIGMA2,
    equalise,
    strong_pixels,
    unit,
)

__all__ = ["FrameQuality", "assess", "equalise", "low_contrast_note", "sift_grey", "SIFT_CONTRAST", "NOISE_MAX", "DARK_MEAN",
           "CLAHE_CLIP", "CLAHE_TILES", "CONTRAST_MODES", "LOW_CONTRAST_FRACTION", "SIGMA"]

#: DoG noise gain for Gaussians of SIGMA and SIGMA * 2^(1/3) on white noise (see the module docstring).
DOG_NOISE_GAIN = float(np.sqrt((1 / SIGMA**2 + 1 / SIGMA2**2 - 4 / (SIGMA**2 + SIGMA2**2)) / (4 * np.pi)))
NOISE_MAX = SIFT_CONTRAST / (3.0 * DOG_NOISE_GAIN)
DARK_MEAN = 12.0 / 255.0


def _dog_gain() -> float:
    """The L1 norm of the DoG kernel's positive lobe: no pattern of luminance spread h gives |DoG| > h x this."""
    r = np.arange(-12, 13, dtype=np.float64)
    g = [np.exp(-(r[:, None] ** 2 + r[None, :] ** 2) / (2 * s * s)) / (2 * np.pi * s * s) for s in (SIGMA, SIGMA2)]
    return float(np.clip(g[0] - g[1], 0.0, None).sum())


#: A frame whose luminance spread (1st to 99th percentile) is below this holds no pattern that can reach
#: SIFT's contrast threshold: blank or occluded.
BLANK_SPREAD = SIFT_CONTRAST / _dog_gain()
#: Candidate pixels needed per required inlier (one match in ten right).
PIXELS_PER_INLIER = 10
#: Long side of the analysed image: the size SIFT sees in pnp.
ANALYSIS_SIDE = 960


@dataclass(frozen=True)
class FrameQuality:
    """The image measures (grey levels as fractions of full scale) and the refusal reason (None = fit).

    ``mean`` luminance, ``noise`` Immerkaer's std estimate, ``contrast_pixels`` how many pixels of the
    analysed image have a DoG response at SIFT's threshold and ``contrast_fraction`` their share.
    """

    mean: float
    noise: float
    contrast_pixels: int
    contrast_fraction: float
    reason: str | None
    #: The measures are of the equalised image SIFT sees (``registration.contrast``), mean and spread aside.
    equalised: bool = False

    def todict(self) -> dict:
        return {"mean": round(self.mean, 4), "noise": round(self.noise, 4), "contrast_pixels": self.contrast_pixels,
                "contrast_fraction": round(self.contrast_fraction, 6), "equalised": self.equalised, "reason": self.reason}


def _resized_grey(frame_rgb: np.ndarray, max_side: int) -> tuple[np.ndarray, float]:
    """The uint8 grey image at ``max_side`` px long side at most (INTER_AREA) and the scale factor."""
    grey = cv2.cvtColor(np.ascontiguousarray(frame_rgb[..., :3]), cv2.COLOR_RGB2GRAY)
    h, w = grey.shape
    f = min(1.0, max_side / max(h, w))
    if f < 1.0:
        grey = cv2.resize(grey, (round(w * f), round(h * f)), interpolation=cv2.INTER_AREA)
    return grey, f


def _spread(grey: np.ndarray) -> float:
    """The 1st-99th percentile luminance spread of ``grey`` (float) smoothed at 2 px."""
    lo, hi = np.percentile(cv2.GaussianBlur(grey, (0, 0), 2.0), [1, 99])
    return float(hi - lo)


def sift_grey(frame_rgb: np.ndarray, max_side: int = ANALYSIS_SIDE, contrast: str = "none") -> tuple[np.ndarray, float, bool]:
    """The grey image SIFT detects on (uint8, ``max_side`` px long side at most), its scale factor, and
    whether it was equalised: ``contrast`` ``none`` as it is, ``clahe`` always, ``auto`` when under
    :data:`LOW_CONTRAST_FRACTION` of its pixels pass SIFT's threshold as it is (module docstring)."""
    grey, f = _resized_grey(frame_rgb, max_side)
    grey, equalised = equalise(grey, contrast)
    return grey, f, equalised


def noise_std(grey: np.ndarray) -> float:
    """Immerkaer's estimate of the white-noise std of ``grey`` (H, W float): sqrt(pi/2) / (6 (W-2)(H-2))
    x sum |grey * N| with the 3x3 operator N = [[1,-2,1],[-2,4,-2],[1,-2,1]]."""
    k = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    r = cv2.filter2D(grey, cv2.CV_32F, k, borderType=cv2.BORDER_REFLECT)[1:-1, 1:-1]
    return float(np.sqrt(np.pi / 2.0) * np.abs(r).mean() / 6.0)


def assess(frame_rgb: np.ndarray, min_inliers: int = 30, contrast: str = "none") -> FrameQuality:
    """Measure ``frame_rgb`` (H, W, 3 uint8 RGB) as SIFT will see it under ``contrast``
    (``registration.contrast``, :func:`sift_grey`) and say why it cannot be registered, if it cannot:
    ``"too dark: ..."``, ``"blank/occluded: ..."`` or ``"low contrast (fog/haze?): ..."``."""
    grey_u8, _ = _resized_grey(frame_rgb, ANALYSIS_SIDE)
    grey = unit(grey_u8)
    mean = float(grey.mean())
    raw_strong = strong_pixels(grey)
    eq, equalised = equalise(grey_u8, contrast, strong=raw_strong)  # the one resize and DoG, shared
    seen = unit(eq) if equalised else grey
    noise = noise_std(seen)
    strong = strong_pixels(seen) if equalised else raw_strong
    frac = strong / seen.size
    after = " after equalising" if equalised else ""
    need = PIXELS_PER_INLIER * int(min_inliers)
    reason = None
    if mean < DARK_MEAN:
        reason = f"too dark: mean luminance {255 * mean:.1f} grey levels (< {255 * DARK_MEAN:.0f}: exposure ran out of gain)"
    elif noise > NOISE_MAX:
        reason = (f"too dark: sensor noise {255 * noise:.1f} grey levels{after} (> {255 * NOISE_MAX:.1f}: the noise alone "
                  f"passes SIFT's contrast threshold; too few photons)")
    elif raw_strong < need and (spread := _spread(grey)) < BLANK_SPREAD:
        # The sensor's picture holds no pattern: what an equalisation would find in it is its noise.
        reason = (f"blank/occluded: luminance spread {255 * spread:.1f} grey levels, {raw_strong} pixels above "
                  f"SIFT's contrast threshold (< {need})")
    elif strong < need:
        reason = (f"low contrast (fog/haze?): {strong} pixels above SIFT's contrast threshold{after} "
                  f"(< {need} = {PIXELS_PER_INLIER} x registration.min_inliers)")
    return FrameQuality(mean, noise, strong, frac, reason, equalised)


def low_contrast_note(frame_rgb: np.ndarray) -> str:
    """``"; low-contrast frame (fog/haze?): X % of pixels above SIFT's contrast threshold"`` when under
    :data:`LOW_CONTRAST_FRACTION`, else ``""``: appended to a too-few-matches rejection."""
    q = assess(frame_rgb, min_inliers=0)
    if q.contrast_fraction >= LOW_CONTRAST_FRACTION:
        return ""
    return (f"; low-contrast frame (fog/haze?): {100 * q.contrast_fraction:.2f} % of pixels above SIFT's contrast "
            f"threshold (< {100 * LOW_CONTRAST_FRACTION:g} %)")

"""Pure decisions of the capture stage: frame checks, reconnect backoff, connection-quality label.

No I/O and no threads here, so each rule is tested directly on numpy arrays and numbers.
"""

from __future__ import annotations

import hashlib
import random
from collections import deque
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "BLACK_MAX_MEAN",
    "BLACK_MAX_STD",
    "REJECT_REASONS",
    "frame_digest",
    "frame_problem",
    "backoff_delay",
    "connection_quality",
    "EventWindow",
    "CameraStats",
    "Frame",
]

#: A frame whose mean grey level (0-255) is at most this and whose spread is tiny is "black" (a covered
#: lens, a camera that lost its sensor, an encoder sending blank frames).
BLACK_MAX_MEAN = 12.0
BLACK_MAX_STD = 4.0
REJECT_REASONS = ("black", "frozen", "undecodable")


def frame_digest(image: np.ndarray) -> bytes:
    """A 16-byte digest of the pixel bytes; equal digests mean identical frames."""
    return hashlib.blake2b(np.ascontiguousarray(image).data, digest_size=16).digest()


def frame_problem(image: np.ndarray | None, previous_digest: bytes | None) -> tuple[str | None, bytes | None]:
    """Why ``image`` (H, W, 3 uint8) must be rejected: ``"undecodable"``, ``"black"``, ``"frozen"`` or None.

    ``previous_digest`` is the digest of the last decoded frame checked; "frozen" means bit-identical to
    it (a live sensor always has noise, a stuck encoder repeats the same picture). Returns the reason and
    this frame's digest (None when undecodable) for the next call.
    """
    if image is None or not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3 or min(image.shape[:2]) < 16:
        return "undecodable", None
    digest = frame_digest(image)
    # Grey level on a subsample: cheap and enough to tell a blank picture from a scene.
    small = image[::8, ::8].astype(np.float32)
    if float(small.mean()) <= BLACK_MAX_MEAN and float(small.std()) <= BLACK_MAX_STD:
        return "black", digest
    if previous_digest is not None and digest == previous_digest:
        return "frozen", digest
    return None, digest


def timeout_ms(seconds: float) -> int:
    """OpenCV's ``CAP_PROP_*_TIMEOUT_MSEC`` value for a timeout in seconds (a finite, positive number:
    config validation guarantees it; anything else is a ValueError here, never an overflow in a child)."""
    if not 0.0 < seconds < 2**31 / 1000.0:
        raise ValueError(f"timeout {seconds!r} s out of range")
    return max(1, int(seconds * 1000.0))


def backoff_delay(attempt: int, initial_s: float, max_s: float, rng: random.Random | None = None) -> float:
    """Seconds to wait before reconnect attempt ``attempt`` (0 = first retry).

    Exponential (``initial_s * 2**attempt``, capped at ``max_s``) with "equal jitter": half the step is
    fixed, half uniform random, so that cameras that dropped together do not reconnect in lock-step.
    """
    step = min(max_s, initial_s * (2.0 ** min(attempt, 30)))
    r = (rng or random).random()
    return step / 2.0 + r * step / 2.0


def connection_quality(state: str, fps: float, nominal_fps: float, stalls_1h: int, reconnects_1h: int) -> str:
    """Label a camera's connection ``good``, ``fair`` or ``poor`` from its last hour.

    good: live, at least 80 % of the nominal frame rate (when known), no stall or reconnect in the last
    hour; fair: live with at most 3 stalls + reconnects and at least half the nominal rate; poor: anything
    else (including not live).
    """
    if state != "live":
        return "poor"
    troubles = stalls_1h + reconnects_1h
    ratio = fps / nominal_fps if nominal_fps > 0 else 1.0
    if troubles == 0 and ratio >= 0.8:
        return "good"
    if troubles <= 3 and ratio >= 0.5:
        return "fair"
    return "poor"


class EventWindow:
    """Timestamps of events (stalls, reconnects) counted over a sliding window (seconds)."""

    def __init__(self, window_s: float = 3600.0):
        self.window_s = window_s
        self._times: deque[float] = deque()
        self.total = 0

    def add(self, t: float) -> None:
        self._times.append(t)
        self.total += 1

    def count(self, now: float) -> int:
        while self._times and self._times[0] < now - self.window_s:
            self._times.popleft()
        return len(self._times)


@dataclass(frozen=True)
class Frame:
    """One decoded camera frame: ``rgb`` (H, W, 3) uint8, ``captured_at`` UNIX seconds, ``index`` counts
    accepted frames of this camera since the reader started (a consumer skips an index it has seen)."""

    camera: str
    rgb: np.ndarray = field(repr=False)
    captured_at: float
    index: int


@dataclass(frozen=True)
class CameraStats:
    """A camera's stream health at ``updated`` (UNIX s); ``url`` and ``last_error`` are masked."""

    camera: str
    url: str
    state: str  # live, reconnecting, down
    fps: float  # frames decoded per second over the last few seconds
    nominal_fps: float  # what the stream announces (0 if unknown)
    frames: int  # frames decoded since start
    accepted: int  # sampled frames that passed the checks
    rejected: dict[str, int]  # sampled frames rejected, by reason (black, frozen, undecodable)
    frozen_run: int  # consecutive identical sampled frames right now
    stalls_1h: int
    reconnects_1h: int
    reconnects: int  # since start
    last_frame_at: float | None
    last_error: str
    quality: str  # good, fair, poor
    width: int
    height: int
    updated: float

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

"""Frames from a grabber child to the daemon through shared memory instead of a pickled pipe message.

A 1920x1080 RGB frame is 6.2 MB. Pickled through the pipe every ``SAMPLE_PERIOD_S`` (0.5 s) it cost the
child 12 ms and the parent 5 ms of CPU per frame (a micro-benchmark of ``Connection.send`` of one frame,
on the shared 2-core machine), and the parent's supervisor thread held the GIL while it
unpickled, for frames the daemon mostly never used (it registers one frame per ``interval_s``). Now the
child writes each sampled frame into a small ring of slots in one shared file under ``/dev/shm`` and sends
only ``(seq, captured_at)``; the daemon copies a frame out of the ring only when a tick asks for it.

Layout: :data:`SLOTS` slots, each a 64-byte header (int64 sequence number, float64 capture time) then
``height * width * 3`` bytes of RGB. A writer marks the slot's sequence -1, writes the pixels, then sets the
new sequence; a reader copies and then checks that the sequence did not change (a seqlock), so a slot
overwritten during the copy is never handed on as a frame. With 3 slots and 0.5 s between frames, a copy
(about 2 ms) would have to take over a second to be overtaken.

The child creates the file (``O_EXCL``, mode 0600); the parent maps it and unlinks it at once, so nothing is
left in ``/dev/shm`` once both have closed it, however either ends. Where ``/dev/shm`` is missing or not
writable the grabber falls back to sending frames through the pipe.
"""

from __future__ import annotations

import contextlib
import mmap
import os
from pathlib import Path

import numpy as np

__all__ = ["FrameRing", "SLOTS", "SHM_DIR"]

#: Slots in a ring (the newest frame and two older ones).
SLOTS = 3
#: Bytes before each slot's pixels: sequence number (int64) and capture time (float64), padded.
HEADER = 64
#: Where ring files live (tmpfs on Linux).
SHM_DIR = Path("/dev/shm")


class FrameRing:
    """A ring of ``slots`` RGB frames of ``height`` x ``width`` in one memory-mapped file."""

    def __init__(self, path: Path, mm: mmap.mmap, height: int, width: int, slots: int):
        self.path = Path(path)
        self.height, self.width, self.slots = int(height), int(width), int(slots)
        self._mm = mm
        self.frame_bytes = self.height * self.width * 3
        self.slot_bytes = HEADER + self.frame_bytes
        self._seq = 0

    @staticmethod
    def size(height: int, width: int, slots: int = SLOTS) -> int:
        return int(slots) * (HEADER + int(height) * int(width) * 3)

    @classmethod
    def create(cls, name: str, height: int, width: int, slots: int = SLOTS, folder: Path = SHM_DIR) -> FrameRing:
        """Create the ring file ``folder/name`` (writer side). OSError when it cannot be made."""
        path = Path(folder) / name
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            os.ftruncate(fd, cls.size(height, width, slots))
            mm = mmap.mmap(fd, cls.size(height, width, slots))
        except OSError:
            os.close(fd)
            path.unlink(missing_ok=True)
            raise
        os.close(fd)
        ring = cls(path, mm, height, width, slots)
        for i in range(ring.slots):
            ring._header(i)[0] = -1
        return ring

    @classmethod
    def attach(cls, path: str | Path, height: int, width: int, slots: int, *, unlink: bool = True) -> FrameRing:
        """Map a ring a grabber created (reader side) and, by default, unlink its file at once."""
        path = Path(path)
        fd = os.open(path, os.O_RDWR)
        try:
            if os.fstat(fd).st_size != cls.size(height, width, slots):
                raise OSError(f"{path}: size {os.fstat(fd).st_size} is not that of {slots} frames of {width}x{height}")
            mm = mmap.mmap(fd, cls.size(height, width, slots))
        finally:
            os.close(fd)
            if unlink:
                path.unlink(missing_ok=True)
        return cls(path, mm, height, width, slots)

    def _header(self, slot: int) -> np.ndarray:
        off = slot * self.slot_bytes
        return np.frombuffer(self._mm, dtype=np.int64, count=2, offset=off)

    def _pixels(self, slot: int) -> np.ndarray:
        off = slot * self.slot_bytes + HEADER
        return np.frombuffer(self._mm, dtype=np.uint8, count=self.frame_bytes, offset=off).reshape(self.height, self.width, 3)

    def fits(self, image: np.ndarray) -> bool:
        return image.shape == (self.height, self.width, 3) and image.dtype == np.uint8

    def write(self, bgr: np.ndarray, captured_at: float) -> int:
        """Write one BGR frame as RGB into the next slot; return its sequence number (1, 2, ...)."""
        import cv2

        self._seq += 1
        slot = self._seq % self.slots
        head = self._header(slot)
        head[0] = -1
        cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB, dst=self._pixels(slot))
        head[1:2] = np.array([captured_at], np.float64).view(np.int64)
        head[0] = self._seq
        return self._seq

    def read(self, seq: int) -> np.ndarray | None:
        """A copy of frame ``seq`` (H, W, 3 uint8 RGB), or None when its slot was overwritten meanwhile."""
        slot = int(seq) % self.slots
        head = self._header(slot)
        if int(head[0]) != seq:
            return None
        out = self._pixels(slot).copy()
        return out if int(head[0]) == seq else None

    def captured_at(self, seq: int) -> float | None:
        head = self._header(int(seq) % self.slots)
        return float(head[1:2].view(np.float64)[0]) if int(head[0]) == seq else None

    def close(self) -> None:
        # A numpy view still referring to it (BufferError): the mapping goes with the last view.
        with contextlib.suppress(BufferError, ValueError):
            self._mm.close()

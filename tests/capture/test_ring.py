"""The shared-memory frame ring between a grabber child and the daemon (real files, real mmap)."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.capture.ring import FrameRing


def _bgr(h: int, w: int, value: int) -> np.ndarray:
    img = np.zeros((h, w, 3), np.uint8)
    img[..., 0] = value  # blue
    img[..., 2] = 255 - value  # red
    return img


def test_frames_written_as_rgb_are_read_back_and_the_file_is_gone_once_mapped(tmp_path):
    writer = FrameRing.create("cam", 6, 8, slots=3, folder=tmp_path)
    reader = FrameRing.attach(writer.path, 6, 8, 3)
    assert not writer.path.exists()  # unlinked by the reader: nothing to leak whoever dies first
    seq = writer.write(_bgr(6, 8, 10), 1234.5)
    rgb = reader.read(seq)
    assert rgb is not None and rgb.shape == (6, 8, 3)
    assert (rgb[..., 0] == 245).all() and (rgb[..., 2] == 10).all()  # BGR -> RGB
    assert reader.captured_at(seq) == 1234.5
    rgb[:] = 0  # a copy, not a view into the ring
    assert (reader.read(seq)[..., 0] == 245).all()
    writer.close()
    reader.close()


def test_an_overwritten_slot_is_never_returned_as_the_old_frame(tmp_path):
    writer = FrameRing.create("cam", 4, 4, slots=3, folder=tmp_path)
    reader = FrameRing.attach(writer.path, 4, 4, 3)
    first = writer.write(_bgr(4, 4, 1), 1.0)
    for v in range(2, 5):  # three more frames: the first one's slot is reused
        last = writer.write(_bgr(4, 4, v), float(v))
    assert reader.read(first) is None and reader.captured_at(first) is None
    assert reader.read(last)[0, 0, 2] == 4
    assert reader.read(last + 1) is None  # not written yet


def test_attach_checks_the_size(tmp_path):
    writer = FrameRing.create("cam", 4, 4, slots=3, folder=tmp_path)
    with pytest.raises(OSError, match="size"):
        FrameRing.attach(writer.path, 8, 8, 3)
    assert not writer.path.exists()


def test_create_refuses_an_existing_file(tmp_path):
    (tmp_path / "cam").write_bytes(b"x")
    with pytest.raises(FileExistsError):
        FrameRing.create("cam", 4, 4, folder=tmp_path)

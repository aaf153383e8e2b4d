"""The daemon's heartbeat outside the database: ``<database>.beat``, for when the database cannot be written.

On a full disk the ``agent`` row may stop updating, and ``status`` (another process) would report a live
daemon as "not running". So the daemon also keeps a small JSON file beside the database, rewritten in
place every heartbeat: a fixed-size record (:data:`BEAT_SIZE` bytes, padded with spaces) written with
``pwrite`` at offset 0 over blocks allocated when the file was made, so a rewrite needs no new disk space.
It carries the beat time and, while database writes fail, since when and why (``store_failing_since``,
``store_error``). The readers (:class:`edgeagent.store.reader.StoreReader`) take the fresher of the row
and the file, and ask the instance lock (:func:`edgeagent.store.lock.daemon_holds_lock`) whether a daemon
is alive at all. A clean stop removes the file; a crash leaves a stale one, which ages like the row.

Fields (times UNIX s, UTC): ``pid``, ``version``, ``started``, ``beat``, ``site_name``, ``status`` (the
one-line summary), ``store_failing_since`` (null when writes work), ``store_error`` (masked).
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import Any

from edgeagent.jsonio import dumps
from edgeagent.redact import redact

__all__ = ["BEAT_SIZE", "BeatFile", "beat_path", "read_beat"]

#: Bytes of the record; longer status lines and errors are shortened to fit.
BEAT_SIZE = 2048


def beat_path(database: str | os.PathLike[str]) -> Path:
    """The heartbeat file beside ``database``."""
    db = Path(database)
    return db.with_name(db.name + ".beat")


def _encode(info: dict[str, Any]) -> bytes:
    info = {k: redact(v) if isinstance(v, str) else v for k, v in info.items()}
    data = dumps(info).encode()
    for key in ("store_error", "status"):  # shorten the free-text fields until it fits
        if len(data) < BEAT_SIZE:
            break
        text = str(info.get(key) or "")
        info[key] = text[: max(0, len(text) - (len(data) - BEAT_SIZE + 1) - 3)] + "..."
        data = dumps(info).encode()
    if len(data) >= BEAT_SIZE:
        data = dumps({"pid": info.get("pid"), "beat": info.get("beat")}).encode()
    return data.ljust(BEAT_SIZE - 1) + b"\n"


class BeatFile:
    """The daemon's writer of ``<database>.beat``: :meth:`open` once (while the disk has room), then
    :meth:`write` each heartbeat; :meth:`close` removes it. Writes raise ``OSError`` (the agent logs it)."""

    def __init__(self, database: str | os.PathLike[str]):
        self.path = beat_path(database)
        self._fd: int | None = None

    def open(self) -> BeatFile:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            os.ftruncate(fd, 0)
            # Allocate every block now: later rewrites then never need free space.
            os.pwrite(fd, b" " * (BEAT_SIZE - 1) + b"\n", 0)
            os.fsync(fd)
        except OSError:
            os.close(fd)
            with contextlib.suppress(OSError):
                self.path.unlink()
            raise
        self._fd = fd
        return self

    def write(self, info: dict[str, Any]) -> None:
        """Rewrite the record in place (no fsync: the readers share the page cache; a power cut loses
        only a heartbeat)."""
        if self._fd is None:
            raise OSError(f"{self.path}: not open")
        os.pwrite(self._fd, _encode(info), 0)

    def close(self, *, remove: bool = True) -> None:
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = None
        if remove:
            with contextlib.suppress(OSError):
                self.path.unlink()


def read_beat(database: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The record in ``<database>.beat``, or None when there is none (or it cannot be read or parsed,
    e.g. caught mid-write: the reader then relies on the database row)."""
    try:
        text = beat_path(database).read_bytes()[:BEAT_SIZE].decode("utf-8")
        info = json.loads(text)
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    if not isinstance(info, dict) or not isinstance(info.get("beat"), (int, float)):
        return None
    return info

"""One daemon per database: an exclusive ``flock`` on the database file itself, and one on ``<database>.lock``
(beside the real file, symlinks resolved), held for the process's life.

Two writers on one database (a manual ``edgeagent run`` beside the service) would stream the same
cameras twice and interleave their heartbeats. The lock on the database file is what makes it sure: a
deleted lock file, or the database reached through a symlink or another path, still meets it (a flock
belongs to the file, whatever the name). A database that does not exist yet is not made here (the store
builds a new one beside its path and renames it into place): the daemon calls
:meth:`InstanceLock.lock_database` once its store is open, which locks the file as it is then. The lock file carries the PID and is what readers probe
(:func:`daemon_holds_lock`): a reader never opens the database file outside SQLite, because closing such
a descriptor would drop its own connection's POSIX locks. flock and SQLite's fcntl locks do not interact
on a local file system (on NFS flock is emulated with fcntl locks: keep the database on a local disk).
The locks are advisory and tied to the open files: the kernel drops them when the process dies in any way
(kill -9 included), so a stale lock file never blocks a restart. Readers (``status``, ``dashboard``,
``export``) never take them. Release only after the process' SQLite connections are closed.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import time
from pathlib import Path

from edgeagent.errors import StoreError

__all__ = ["InstanceLock", "daemon_holds_lock", "lock_path"]


def lock_path(database: str | os.PathLike[str]) -> Path:
    """The lock file beside ``database`` (beside the file a symlink points to: one lock file per database)."""
    db = Path(os.path.realpath(database))
    return db.with_name(db.name + ".lock")


class InstanceLock:
    """``InstanceLock(db).acquire()`` or raise :class:`StoreError` naming the PID that holds it."""

    def __init__(self, database: str | os.PathLike[str]):
        self.database = Path(database)
        self.path = lock_path(database)
        self._fd: int | None = None
        self._db_fd: int | None = None

    def acquire(self) -> InstanceLock:
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise StoreError(f"{self.path}: cannot create the database lock file: {exc.strerror}") from None
        try:
            _flock_exclusive(fd)
            # The database file itself when it is there (none is made here: a daemon that fails before its
            # database opens leaves no file); lock_database() takes it once the store has made it.
            db_fd = self._lock_db_file()
        except BlockingIOError:
            os.close(fd)
            raise self._held_elsewhere() from None
        except BaseException:
            os.close(fd)
            raise
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd, self._db_fd = fd, db_fd
        return self

    def lock_database(self) -> None:
        """Hold the flock on the database file as it is now, after the store opened (or created) it: a new
        database is built beside its path and renamed onto it, so the file locked before may be another
        inode, or there was none. StoreError when another process holds the file's lock."""
        if self._fd is None:
            raise StoreError(f"{self.database}: lock_database() before acquire()")
        try:
            st = os.stat(self.database)
        except OSError as exc:
            raise StoreError(f"{self.database}: cannot lock the database: {exc.strerror}") from None
        if self._db_fd is not None:
            held = os.fstat(self._db_fd)
            if (held.st_dev, held.st_ino) == (st.st_dev, st.st_ino):
                return
        try:
            db_fd = self._lock_db_file()
        except BlockingIOError:
            raise self._held_elsewhere() from None
        old, self._db_fd = self._db_fd, db_fd
        if old is not None:
            with contextlib.suppress(OSError):
                os.close(old)  # a replaced inode: no SQLite connection uses it

    def _lock_db_file(self) -> int | None:
        """An fd holding LOCK_EX on the database file, None when there is no file (BlockingIOError: held)."""
        try:
            db_fd = os.open(self.database, os.O_RDONLY | os.O_CLOEXEC)
        except FileNotFoundError:
            return None
        except OSError as exc:
            raise StoreError(f"{self.database}: cannot open the database to lock it: {exc.strerror}") from None
        try:
            _flock_exclusive(db_fd)
        except BaseException:
            os.close(db_fd)  # no SQLite connection is open on it here: nothing of ours to drop
            raise
        return db_fd

    def _held_elsewhere(self) -> StoreError:
        holder = _read_pid(self._fd) if self._fd is not None else None
        if holder is None:
            with contextlib.suppress(OSError), open(self.path, "rb") as f:
                text = f.read(32).decode(errors="replace").strip()
                holder = int(text) if text.isdigit() else None
        who = f"pid {holder}" if holder else "another process"
        return StoreError(
            f"{self.database}: another edgeagent daemon ({who}) is running on this database "
            f"(lock {self.path}); stop it first (systemctl stop edgeagent) or give this one its own storage.database")

    def release(self) -> None:
        for fd in (self._fd, self._db_fd):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)  # closing drops the flock; the files stay (removing the lock file would race)
        self._fd = self._db_fd = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self) -> InstanceLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def _flock_exclusive(fd: int, tries: int = 5, pause_s: float = 0.05) -> None:
    """``LOCK_EX | LOCK_NB``, tried a few times: a reader's probe (:func:`daemon_holds_lock`) holds a
    shared lock for microseconds and must not make a starting daemon think another one runs."""
    for i in range(tries):
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return
        except BlockingIOError:
            if i == tries - 1:
                raise
            time.sleep(pause_s)


def daemon_holds_lock(database: str | os.PathLike[str]) -> bool | None:
    """Whether a daemon holds ``database``'s instance lock now: True, False, or None when it cannot be
    told (no lock file: the daemon never ran here, or an older one; unreadable). Takes and drops a shared
    ``flock`` at once: a running daemon (holding the exclusive one) is not disturbed, and a daemon starting
    at that very moment retries its lock for a moment (:func:`_flock_exclusive`)."""
    try:
        fd = os.open(lock_path(database), os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return None
    finally:
        os.close(fd)  # drops our shared lock, if we got it
    return False


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
        return int(text) if text.isdigit() else None
    except OSError:
        return None

"""The single-instance lock belongs to the database file: a deleted lock file or the database reached
through a symlink or another spelling of its path never lets a second writer in (a real second process)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from edgeagent.errors import StoreError
from edgeagent.store import Store
from edgeagent.store.lock import InstanceLock, daemon_holds_lock, lock_path

ROOT = Path(__file__).resolve().parents[2]


def _try_in_another_process(db: Path) -> subprocess.CompletedProcess[str]:
    code = ("import sys\nfrom edgeagent.errors import StoreError\nfrom edgeagent.store.lock import InstanceLock\n"
            f"try:\n    InstanceLock({str(db)!r}).acquire()\nexcept StoreError as e:\n    print(e); sys.exit(3)\n")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})


def test_a_deleted_lock_file_does_not_admit_a_second_writer(tmp_path):
    db = tmp_path / "e.db"
    with Store.open(db):
        pass
    with InstanceLock(db):
        lock_path(db).unlink()  # someone tidied the state folder
        proc = _try_in_another_process(db)
        assert proc.returncode == 3, proc.stdout + proc.stderr
        assert "another edgeagent daemon" in proc.stdout and str(db) in proc.stdout


def test_a_symlinked_or_respelled_path_meets_the_same_lock(tmp_path):
    real = tmp_path / "data" / "e.db"
    real.parent.mkdir()
    with Store.open(real):
        pass
    link = tmp_path / "link.db"
    link.symlink_to(real)
    assert lock_path(link) == lock_path(real)
    with InstanceLock(real):
        for other in (link, tmp_path / "data" / ".." / "data" / "e.db"):
            proc = _try_in_another_process(other)
            assert proc.returncode == 3, proc.stdout + proc.stderr
        assert daemon_holds_lock(link) is True
    assert _try_in_another_process(link).returncode == 0  # released: free again


def test_the_lock_keeps_the_database_usable(tmp_path):
    db = tmp_path / "e.db"
    with InstanceLock(db), Store.open(db) as s:  # a fresh (empty) file is a new database for SQLite
        s.raise_alarm("store_failing", "x", severity="critical")
        assert len(s.active_alarms()) == 1
    with pytest.raises(StoreError), InstanceLock(db), InstanceLock(db):
        pass


def test_a_new_database_is_locked_once_the_store_made_it(tmp_path):
    db = tmp_path / "fresh.db"
    lock = InstanceLock(db).acquire()
    try:
        assert not db.exists()  # nothing made before the daemon's checks pass
        with Store.open(db):  # built beside the path and renamed onto it
            lock.lock_database()
            lock_path(db).unlink()
            proc = _try_in_another_process(db)
            assert proc.returncode == 3, proc.stdout + proc.stderr
            assert "another edgeagent daemon" in proc.stdout
            lock.lock_database()  # the same file again: nothing to do
    finally:
        lock.release()
    assert _try_in_another_process(db).returncode == 0

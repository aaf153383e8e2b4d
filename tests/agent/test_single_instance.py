"""One daemon per database: a second `edgeagent run` on the same database is refused with the first's PID."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from edgeagent.errors import StoreError
from edgeagent.store.lock import InstanceLock, lock_path
from tests.agent.conftest import render_config, wait_for


def test_the_lock_is_exclusive_names_its_holder_and_dies_with_it(tmp_path):
    db = tmp_path / "edgeagent.db"
    with InstanceLock(db), pytest.raises(StoreError, match=f"pid {os.getpid()}"):
        InstanceLock(db).acquire()
    InstanceLock(db).acquire().release()  # released: free again
    # A holder killed with SIGKILL leaves the file but not the lock.
    code = f"import time; from edgeagent.store.lock import InstanceLock; InstanceLock({str(db)!r}).acquire(); print('held', flush=True); time.sleep(60)"
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(StoreError, match=f"pid {holder.pid}"):
            InstanceLock(db).acquire()
    finally:
        holder.kill()
        holder.wait()
    assert lock_path(db).exists()
    InstanceLock(db).acquire().release()


def test_a_second_daemon_on_the_same_database_is_refused_with_the_first_pid(reference_tiny, tmp_path, notify_socket):
    state = tmp_path / "state"
    state.mkdir()
    config = tmp_path / "site.toml"
    config.write_text(render_config(state, reference_tiny, {}))  # no cameras: the heartbeat alone
    env = {**os.environ, "NOTIFY_SOCKET": str(notify_socket.path), "OMP_NUM_THREADS": "1"}
    first = subprocess.Popen([sys.executable, "-m", "edgeagent", "run", "--config", str(config)], env=env,
                             stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for(lambda: notify_socket.seen("READY=1") or first.poll() is not None, 120)
        assert first.poll() is None, first.communicate()[1][-3000:]
        env2 = {k: v for k, v in os.environ.items() if k != "NOTIFY_SOCKET"}
        second = subprocess.run([sys.executable, "-m", "edgeagent", "run", "--config", str(config)], env=env2,
                                capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
        assert second.returncode == 1, second.stderr[-2000:]
        assert f"pid {first.pid}" in second.stderr and "another edgeagent daemon" in second.stderr
        assert first.poll() is None  # the first one is untouched
    finally:
        first.terminate()
        first.communicate(timeout=30)
    assert first.returncode == 0

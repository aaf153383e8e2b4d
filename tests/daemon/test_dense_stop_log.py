"""A densify dropped at stop leaves a log line (issue 33): the pending frames dropped when the queue stops,
and the dense cloud that was being made when it stopped, each named with its camera (a real SQLite store;
the densify step is the held stand-in of test_dense.py)."""

from __future__ import annotations

import logging
import time

from tests.daemon.test_dense import Dense, _job, _queue
from tests.daemon.test_dense import store as store  # noqa: F401 - the fixture


def test_frames_dropped_at_stop_are_logged(store, caplog):  # noqa: F811 - the fixture
    logger = logging.getLogger("edgeagent.daemon")
    logger.addHandler(caplog.handler)  # the CLI's logging setup may have stopped propagation
    caplog.set_level(logging.INFO, logger="edgeagent.daemon")
    dense = Dense()
    q = _queue(store, dense, ["a", "b"])
    q.start()
    try:
        dense.hold.clear()
        running = _job(store, "a", 100.0, 0)
        q.submit(running)
        assert dense.entered.wait(10.0)  # a's frame is being densified
        q.submit(_job(store, "b", 101.0, 1))  # b's waits
        assert q.stop(0.0) is False  # b's pending frame dropped now; a's still running
        dense.hold.set()  # a's dense cloud comes back after the stop
        deadline = time.monotonic() + 20
        while q._thread.is_alive() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not q._thread.is_alive()
    finally:
        dense.hold.set()
        q.stop(5.0)
        logger.removeHandler(caplog.handler)
    lines = [r.getMessage() for r in caplog.records]
    assert "densify: frames of b dropped at stop (their sparse clouds stay)" in lines
    assert (f"camera a: dense cloud of registration {running.registration_id} dropped at stop "
            "(the sparse one stays)") in lines
    c = q.counters()
    assert c["a"]["skipped"]["stopped"] == 1 and c["b"]["skipped"]["stopped"] == 1

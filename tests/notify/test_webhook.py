"""Webhooks to a real ``http.server`` receiver on loopback: signed, 5xx retried, and nothing lost when the
process is killed with SIGKILL between the alarm's commit and its send."""

from __future__ import annotations

import hashlib
import hmac
import json
import signal
import subprocess
import sys
import textwrap
import time

from edgeagent.config import NotifyConfig
from edgeagent.notify import OutboxSender
from edgeagent.notify.sinks import REPLAY_WINDOW_S, SIGNATURE_HEADER, TIMESTAMP_HEADER, verify_signature
from edgeagent.store.db import Store
from tests.agent.conftest import wait_for

SECRET = "hm4c-Secret"


class _Cam:
    name, url, mount, enabled = "cam", "rtsp://127.0.0.1/x", "fixed", True


def _cfg(url: str) -> NotifyConfig:
    return NotifyConfig(kind="webhook", url=url, secret=SECRET, backoff_initial_s=0.1, backoff_max_s=0.3, timeout_s=2.0)


def test_signed_webhooks_and_5xx_retried(receiver, tmp_path, caplog):
    with Store.open(tmp_path / "e.db") as store:
        store.upsert_camera(_Cam())
        sender = OutboxSender.from_config(store, [_cfg(receiver.url)], "site", poll_s=0.1)
        sender.start()
        try:
            store.raise_alarm("pose_drift", "moved", camera="cam", severity="critical", time=5.0)
            store.clear_alarm("pose_drift", camera="cam", time=6.0)
            sender.wake()
            assert wait_for(lambda: len(receiver.requests) == 2, 10)
        finally:
            sender.stop()
        assert receiver.answered == 4  # the first two answers were 503: retried, not skipped
        assert sender.progress[sender.sinks[0].name].retries == 2
        stored = repr(store.query("SELECT * FROM outbox_sinks")) + repr(store.query("SELECT * FROM outbox"))
        assert SECRET not in stored and SECRET not in repr(sender.sinks[0].cfg)
    bodies = []
    for headers, body in receiver.requests:
        # What docs/alarms.md tells a receiver to compute: HMAC-SHA256 keyed with the secret's UTF-8 bytes
        # over "<timestamp>." + body, the timestamp within the replay window of the receiver's clock.
        stamp = headers[TIMESTAMP_HEADER]
        want = "sha256=" + hmac.new(SECRET.encode("utf-8"), stamp.encode() + b"." + body, hashlib.sha256).hexdigest()
        assert headers[SIGNATURE_HEADER] == want
        assert abs(time.time() - int(stamp)) < REPLAY_WINDOW_S
        assert verify_signature(SECRET, body, stamp, headers[SIGNATURE_HEADER], now=time.time())
        # a replay: the same request presented after the window is refused, and so is a re-stamped one
        assert not verify_signature(SECRET, body, stamp, headers[SIGNATURE_HEADER], now=int(stamp) + REPLAY_WINDOW_S + 1)
        assert not verify_signature(SECRET, body, str(int(stamp) + 5), headers[SIGNATURE_HEADER], now=int(stamp) + 10)
        bodies.append(json.loads(body))
    assert [(b["kind"], b["state"], b["time"]) for b in bodies] == [("pose_drift", "raised", 5.0), ("pose_drift", "cleared", 6.0)]
    assert headers["X-Edgeagent-Event"] == bodies[-1]["id"]
    assert SECRET not in caplog.text


def test_kill_9_between_commit_and_send_loses_nothing(receiver, tmp_path):
    """The alarms are committed while the receiver is unreachable, then the process dies (SIGKILL);
    a new sender on the same database delivers every one of them, in order."""
    receiver.fail_first = 0
    db = tmp_path / "e.db"
    code = textwrap.dedent(f"""
        import os, signal
        from edgeagent.config import NotifyConfig
        from edgeagent.notify import OutboxSender
        from edgeagent.store.db import Store
        class Cam:
            name, url, mount, enabled = "cam", "rtsp://127.0.0.1/x", "fixed", True
        store = Store.open({str(db)!r})
        store.upsert_camera(Cam())
        cfg = NotifyConfig(kind="webhook", url={receiver.url!r}, timeout_s=1.0)
        sender = OutboxSender.from_config(store, [cfg], "site")
        store.set_sinks([s.name for s in sender.sinks])
        for i in range(5):
            store.raise_alarm(f"k{{i}}", "m", camera="cam", severity="critical", time=float(i))
        os.kill(os.getpid(), signal.SIGKILL)  # committed, never sent
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert receiver.requests == []
    with Store.open(db) as store:
        sender = OutboxSender.from_config(store, [_cfg(receiver.url)], "site", poll_s=0.1)
        sender.start()
        try:
            assert wait_for(lambda: len(receiver.requests) >= 5, 10)
        finally:
            sender.stop()
        assert store.outbox_sinks()[sender.sinks[0].name].pending == 0
    assert [json.loads(b)["kind"] for _h, b in receiver.requests] == [f"k{i}" for i in range(5)]


def test_a_failing_database_backs_the_sender_off_instead_of_resending(receiver, tmp_path):
    """The cursor cannot be committed (another writer holds the database): the delivered event is not
    re-sent at every pass; the sender backs off and delivers nothing twice meanwhile."""
    import sqlite3

    receiver.fail_first = 0
    with Store.open(tmp_path / "e.db", busy_timeout_ms=100) as store:
        store.upsert_camera(_Cam())
        cfg = NotifyConfig(kind="webhook", url=receiver.url, backoff_initial_s=30.0, backoff_max_s=30.0, timeout_s=2.0)
        sender = OutboxSender.from_config(store, [cfg], "site", poll_s=0.05)
        store.set_sinks([s.name for s in sender.sinks])
        store.raise_alarm("pose_drift", "moved", camera="cam", severity="critical")
        other = sqlite3.connect(tmp_path / "e.db", isolation_level=None)
        other.execute("BEGIN IMMEDIATE")  # holds the write lock: outbox_mark fails (busy)
        try:
            for _ in range(5):
                sender.drain_once()
        finally:
            other.execute("ROLLBACK")
            other.close()
        p = sender.progress[sender.sinks[0].name]
        assert len(receiver.requests) == 1 and p.failures == 1 and "locked" in p.last_error
        sender.stop()

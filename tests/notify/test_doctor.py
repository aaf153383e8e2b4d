"""``edgeagent doctor`` checks that each configured sink answers (real broker, real receiver)."""

from __future__ import annotations

from edgeagent.config import parse_config
from edgeagent.doctor import _notify_checks
from tests.notify.conftest import free_port


def test_doctor_checks_each_sink(mosquitto, receiver, tmp_path):
    closed = free_port()
    cfg = parse_config(f"""
[site]
state_dir = "{tmp_path}"
[[notify]]
kind = "mqtt"
url = "{mosquitto.url}"
timeout_s = 3.0
[[notify]]
kind = "webhook"
url = "{receiver.url}"
[[notify]]
kind = "mqtt"
url = "mqtt://edge:Hunter2pw@127.0.0.1:{closed}"
timeout_s = 2.0
""")
    checks = _notify_checks(cfg)
    assert [c.ok for c in checks] == [True, True, False]
    assert "cannot connect" in checks[2].detail and "Hunter2pw" not in checks[2].detail and "edge:***@" in checks[2].detail
    assert receiver.answered == 0  # the check sends no event

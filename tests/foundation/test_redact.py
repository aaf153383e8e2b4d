"""Masking of camera passwords in URLs, free text, log records and exceptions."""

from __future__ import annotations

import logging

from edgeagent.errors import StreamError
from edgeagent.logs import setup_logging
from edgeagent.redact import mask_url, redact

URL = "rtsp://admin:p%40ss:w0rd@10.0.0.5:554/Streaming/Channels/101"


def test_mask_url_keeps_user_host_port_and_path():
    assert mask_url("rtsp://admin:hunter2@cam.local:554/live?x=1") == "rtsp://admin:***@cam.local:554/live?x=1"
    assert mask_url("rtsp://cam.local/live") == "rtsp://cam.local/live"
    assert mask_url("/videos/replay.mp4") == "/videos/replay.mp4"


def test_redact_free_text_with_several_urls():
    text = "failed rtsp://a:one@h1/x then rtsp://b:two@h2:8554/y, giving up"
    out = redact(text)
    assert "one" not in out and "two" not in out
    assert "rtsp://a:***@h1/x" in out and "rtsp://b:***@h2:8554/y" in out


def test_password_with_colon_and_escape():
    out = redact(f"open {URL} timed out")
    assert "w0rd" not in out and "p%40ss" not in out


def test_exception_text_is_masked():
    err = StreamError(f"cannot open {URL}")
    assert "w0rd" not in str(err) and "w0rd" not in repr(err)


def test_log_records_and_tracebacks_are_masked(capsys):
    setup_logging("INFO")
    log = logging.getLogger("edgeagent.test")
    log.warning("camera %s down", "rtsp://u:topsecret@h/x")
    try:
        raise RuntimeError("rtsp://u:topsecret@h/x refused")
    except RuntimeError:
        log.exception("while reading")
    err = capsys.readouterr().err
    assert "topsecret" not in err
    assert "rtsp://u:***@h/x" in err
    assert "RuntimeError" in err  # the traceback is kept, only the password is gone

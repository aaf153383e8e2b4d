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


import pytest  # noqa: E402

from edgeagent.redact import has_secret  # noqa: E402

NASTY = ["Secr3t@Tail", "pa:ss", "p%40ss%3Aw", "two words", "pässwörd€", "a@b:c d%"]


@pytest.mark.parametrize("pw", NASTY)
def test_nasty_passwords_are_masked_whole_in_urls_and_text(pw):
    url = f"rtsp://admin:{pw}@cam.local:554/live"
    assert mask_url(url) == "rtsp://admin:***@cam.local:554/live"
    text = redact(f"camera cab: cannot open {url}: 401 Unauthorized")
    pieces = [p for p in pw.replace("@", " ").replace(":", " ").replace("%", " ").split() if len(p) > 1]
    assert not any(p in text for p in pieces), text
    assert "cam.local:554/live: 401 Unauthorized" in text


@pytest.mark.parametrize("key", ["password", "PASS", "pwd", "token", "key", "api_key"])
def test_secret_query_parameters_are_masked(key):
    url = f"rtsp://cam.local/live?channel=1&{key}=hunter2&subtype=0"
    assert mask_url(url) == f"rtsp://cam.local/live?channel=1&{key}=***&subtype=0"
    assert has_secret(url)
    assert "hunter2" not in redact(f"opening {url} failed")


def test_urls_without_secrets_are_unchanged():
    for url in ("rtsp://cam.local:8554/live?channel=1", "/videos/replay.mp4", "rtsp://[::1]:8554/x"):
        assert mask_url(url) == url and not has_secret(url)
    assert redact("timeout at 12:30 after 3 tries; see http://host:80/x") == "timeout at 12:30 after 3 tries; see http://host:80/x"

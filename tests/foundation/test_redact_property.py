"""Every URL form that carries a secret comes out masked: a property test over generated URLs, through
``mask_url``, free-text ``redact``, a real log line, a real SQLite row and a metric label, plus the
config-permission warning for each form."""

from __future__ import annotations

import logging
import os
import sqlite3
import string

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from edgeagent.config import load_config
from edgeagent.notify import sink_name
from edgeagent.redact import RedactingFilter, has_secret, mask_url, redact
from edgeagent.store.db import Store

ALNUM = string.ascii_letters + string.digits
#: Secrets: 16 to 48 letters and digits holding both (webhook tokens, API keys, passwords).
secrets_ = st.text(ALNUM, min_size=16, max_size=48).filter(
    lambda s: any(c.isdigit() for c in s) and any(c.isalpha() for c in s))
hosts = st.sampled_from(["hooks.slack.com", "discord.com", "127.0.0.1", "cam.local", "[::1]", "10.0.0.5:554"])
schemes = st.sampled_from(["https", "http", "rtsp", "rtsps", "mqtt", "mqtts"])
names = st.text(string.ascii_lowercase, min_size=1, max_size=8)
param_names = st.sampled_from(["token", "key", "api-key", "API_KEY", "apikey", "access_token", "auth", "sig",
                               "signature", "password", "x-api-key", "auth_token", "client_secret", "Token"])


@st.composite
def secret_urls(draw) -> tuple[str, str]:
    """``(url, secret)``: one URL form with ``secret`` in it."""
    secret, scheme, host = draw(secrets_), draw(schemes), draw(hosts)
    path = "/" + "/".join(draw(st.lists(names, max_size=3)))
    form = draw(st.sampled_from(["password", "user-only", "query", "path-param", "slack", "discord", "segment"]))
    if form == "password":
        url = f"{scheme}://{draw(names)}:{secret}@{host}{path}"
    elif form == "user-only":
        url = f"{scheme}://{secret}@{host}{path}"
    elif form == "query":
        url = f"{scheme}://{host}{path}?a=1&{draw(param_names)}={secret}&b=2"
    elif form == "path-param":
        url = f"{scheme}://{host}{path};{draw(param_names)}={secret}"
    elif form == "slack":
        url = f"https://hooks.slack.com/services/T{draw(st.text(ALNUM, min_size=8, max_size=10))}/B0123456/{secret}"
    elif form == "discord":
        url = f"https://discord.com/api/webhooks/{draw(st.integers(10**17, 10**19))}/{secret}-_{secret[::-1]}"
    else:
        url = f"{scheme}://{host}{path}/{secret}/more"
    return url, secret


@settings(max_examples=300, deadline=None)
@given(secret_urls())
def test_no_secret_survives_masking(case):
    url, secret = case
    assert secret not in mask_url(url)
    assert secret not in redact(f"camera x: cannot open {url}: refused")
    assert secret not in redact(f"'{url}'")
    assert secret not in sink_name("webhook", url)
    assert has_secret(url)


def test_ordinary_camera_urls_are_left_readable():
    for url in ["rtsp://cam.local:554/Streaming/Channels/101", "rtsp://10.0.0.5/h264Preview_01_main",
                "https://alerts.example.com/edgeagent?x=1", "rtsp://cam/live;unicast"]:
        assert mask_url(url) == url and not has_secret(url)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(secret_urls())
def test_no_secret_in_a_log_line_or_a_database_row(tmp_path_factory, case):
    url, secret = case
    record = logging.LogRecord("edgeagent.test", logging.WARNING, __file__, 1, "camera %s down", (url,), None)
    RedactingFilter().filter(record)
    assert secret not in record.getMessage()
    db = tmp_path_factory.mktemp("db") / "e.db"

    class Cam:
        name, mount, enabled = "cam", "fixed", True

    Cam.url = url
    with Store.open(db) as store:
        store.upsert_camera(Cam())
        store.set_sinks([sink_name("webhook", url)])
    con = sqlite3.connect(db)
    try:
        dump = "\n".join(con.iterdump())
    finally:
        con.close()
    assert secret not in dump


FORMS = {
    "slack": "https://hooks.slack.com/services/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",
    "semicolon": "rtsp://127.0.0.1/live;token=Xk9aQ2mZp4Lr8sTv",
    "api-key": "rtsp://127.0.0.1/live?api-key=Xk9aQ2mZp4Lr8sTv",
    "user-only": "rtsp://Xk9aQ2mZp4Lr8sTv@127.0.0.1/live",
}


@pytest.mark.parametrize("form", sorted(FORMS))
def test_the_permission_warning_fires_for_every_secret_form(tmp_path, caplog, form):
    url = FORMS[form]
    cfg = tmp_path / "site.toml"
    kind = "webhook" if url.startswith("https") else None
    if kind:
        cfg.write_text(f'[[notify]]\nkind = "webhook"\nurl = "{url}"\n')
    else:
        cfg.write_text(f'[[cameras]]\nname = "cam"\nurl = "{url}"\n')
    os.chmod(cfg, 0o644)
    with caplog.at_level(logging.WARNING, logger="edgeagent.config"):
        load_config(cfg)
    assert "chmod 600" in caplog.text
    assert "Xk9aQ2mZp4Lr8sTv" not in caplog.text

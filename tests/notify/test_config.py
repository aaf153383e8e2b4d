"""The [[notify]] and [http] config: defaults, every problem with its key path, secrets never shown."""

from __future__ import annotations

import pytest

from edgeagent.config import parse_config
from edgeagent.errors import ConfigError


def test_defaults_and_a_valid_sink():
    cfg = parse_config('[[notify]]\nkind = "mqtt"\nurl = "mqtts://edge:Pw0rd@broker.local:8883"\n')
    (n,) = cfg.notify
    assert (n.topic_prefix, n.min_severity, n.secret) == ("edgeagent", "warning", "")
    assert cfg.http.listen == "127.0.0.1:9108"
    assert "Pw0rd" not in repr(n) and "Pw0rd" not in repr(cfg) and n.masked_url == "mqtts://edge:***@broker.local:8883"


def test_bad_sinks_name_their_key_path_without_the_secret():
    text = """
[http]
listen = "9108"
[[notify]]
kind = "mqtt"
url = "https://u:Pw0rd@host/x"
[[notify]]
kind = "webhook"
url = "mqtt://host"
secret = "S3cr3tKey"
min_severity = "loud"
[[notify]]
kind = "apprise"
url = "mailto://x"
[[notify]]
kind = "mqtt"
url = "mqtt://host"
secret = "S3cr3tKey"
topic_prefix = "a/#"
"""
    with pytest.raises(ConfigError) as info:
        parse_config(text, "site.toml")
    problems = info.value.problems
    joined = "\n".join(problems)
    assert any(p.startswith("http.listen:") for p in problems)
    assert any(p.startswith("notify[0].url: a mqtt sink needs a mqtt:// or mqtts:// URL") for p in problems)
    assert any(p.startswith("notify[1].url: a webhook sink needs") for p in problems)
    assert any(p.startswith("notify[1].min_severity:") for p in problems)
    assert any(p.startswith("notify[2].kind: 'apprise' is not supported") for p in problems)
    assert any(p.startswith("notify[3].topic_prefix:") for p in problems)
    assert any(p.startswith("notify[3].secret: only webhook sinks") for p in problems)
    assert "Pw0rd" not in joined and "S3cr3tKey" not in joined


def test_the_endpoint_can_be_turned_off():
    assert parse_config('[http]\nlisten = ""\n').http.listen == ""

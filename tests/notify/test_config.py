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


def _problems(text: str) -> list[str]:
    with pytest.raises(ConfigError) as info:
        parse_config(text, "site.toml")
    return info.value.problems


@pytest.mark.parametrize(("prefix", "why"), [
    ("$SYS/edge", "'$'"), ("$share/g", "'$'"), ("a/+/b", "wildcards"), ("#", "wildcards"),
    ("edge\\u0000x", "NUL"), ("edge\\nx", "control"), ("e" * 129, "at most 128"), ("", "expected a topic"),
])
def test_mqtt_topic_prefix_follows_mqtt_rules(prefix, why):
    problems = _problems(f'[[notify]]\nkind = "mqtt"\nurl = "mqtt://127.0.0.1"\ntopic_prefix = "{prefix}"\n')
    (p,) = [p for p in problems if p.startswith("notify[0].topic_prefix:")]
    assert why in p


@pytest.mark.parametrize("prefix", ["edgeagent", "site/a/edge", "e" * 128, "bau-stelle_1"])
def test_good_topic_prefixes_validate(prefix):
    cfg = parse_config(f'[[notify]]\nkind = "mqtt"\nurl = "mqtt://127.0.0.1"\ntopic_prefix = "{prefix}"\n')
    assert cfg.notify[0].topic_prefix == prefix


def test_names_have_a_length_limit_and_sinks_distinct_names():
    long = "c" * 65
    problems = _problems(f'[[cameras]]\nname = "{long}"\nurl = "rtsp://127.0.0.1/x"\n'
                         '[[notify]]\nkind = "webhook"\nurl = "http://127.0.0.1/a"\nname = "ops"\n'
                         '[[notify]]\nkind = "webhook"\nurl = "http://127.0.0.1/b"\nname = "ops"\n'
                         '[[notify]]\nkind = "webhook"\nurl = "http://127.0.0.1/c"\nname = "a/b"\n')
    assert any(p.startswith("cameras[0].name: expected at most 64 characters (it has 65)") for p in problems)
    assert any(p.startswith("notify[1].name: two sinks are called 'ops'") for p in problems)
    assert any(p.startswith("notify[2].name: expected letters") for p in problems)
    ok = parse_config(f'[[cameras]]\nname = "{long[:64]}"\nurl = "rtsp://127.0.0.1/x"\n')
    assert ok.cameras[0].name == long[:64]

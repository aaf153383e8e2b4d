"""Every value that passes validation runs; every value that would fail at run time is refused with its
key path (issue: `inf` timeouts overflowing, bad ports crashing `--validate-config`, negative counts)."""

from __future__ import annotations

import dataclasses
import random
import string
import subprocess
import sys
import typing
from urllib.parse import urlsplit

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from edgeagent.capture.health import backoff_delay, timeout_ms
from edgeagent.config import RANGES, Config, config_problems, load_config
from edgeagent.monitor import AlarmMonitor, StreamObservation
from edgeagent.redact import mask_url
from edgeagent.registration.result import RegistrationResult

CAM = {"name": "north", "url": "rtsp://127.0.0.1:8554/north"}


def problems(table: dict) -> list[str]:
    cfg, found = config_problems(table, "site.toml")
    assert (cfg is None) == bool(found)
    return found


@pytest.mark.parametrize(
    ("table", "path"),
    [
        ({"capture": {"open_timeout_s": float("inf")}}, "capture.open_timeout_s"),
        ({"cameras": [{**CAM, "interval_s": float("inf")}]}, "cameras[0].interval_s"),
        ({"cameras": [{**CAM, "interval_s": float("nan")}]}, "cameras[0].interval_s"),
        ({"cameras": [{**CAM, "url": "rtsp://127.0.0.1:99999/x"}]}, "cameras[0].url"),
        ({"cameras": [{**CAM, "url": "rtsp://127.0.0.1:abc/x"}]}, "cameras[0].url"),
        ({"cameras": [{**CAM, "url": "rtsp:///nohost"}]}, "cameras[0].url"),
        ({"cameras": [{**CAM, "url": "gopher://127.0.0.1/x"}]}, "cameras[0].url"),
        ({"storage": {"retention_interval_s": -5.0}}, "storage.retention_interval_s"),
        ({"alarms": {"stream_down_s": -1.0}}, "alarms.stream_down_s"),
        ({"alarms": {"frozen_frames": -3}}, "alarms.frozen_frames"),
        ({"retrieval": {"reretrieve_below": 7.0}}, "retrieval.reretrieve_below"),
        ({"pointmap": {"intra_op_threads": -4}}, "pointmap.intra_op_threads"),
        ({"site": {"aoi": [0.0, 0.0, float("inf"), 5.0]}}, "site.aoi[2]"),
        ({"capture": {"backoff_initial_s": 10.0, "backoff_max_s": 5.0}}, "capture.backoff_max_s"),
    ],
)
def test_values_that_fail_at_run_time_are_refused_with_their_key(table, path):
    found = problems(table)
    assert any(p.startswith(f"{path}:") for p in found), found


def test_a_bad_port_in_validate_config_exits_2_naming_the_key(tmp_path):
    cfg = tmp_path / "site.toml"
    cfg.write_text('[site]\nreference = "/nonexistent"\n[[cameras]]\nname = "a"\nurl = "rtsp://u:pw@127.0.0.1:99999/x"\n')
    done = subprocess.run([sys.executable, "-m", "edgeagent", "run", "--config", str(cfg), "--validate-config"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    out = done.stdout + done.stderr
    assert "cameras[0].url" in out and ":pw@" not in out and "u:***@127.0.0.1" in out


def test_a_wrongly_typed_url_hides_none_of_the_cameras_other_problems():
    found = problems({"cameras": [{"name": "bad name!", "url": 42, "interval_s": -1.0, "mount": "crane"}]})
    keys = {p.split(":")[0] for p in found}
    assert {"cameras[0].url", "cameras[0].name", "cameras[0].interval_s", "cameras[0].mast_xy", "cameras[0].jib_radius_m"} <= keys


def test_every_numeric_key_has_a_documented_range():
    """A new numeric key must get a range in config.RANGES (the test for new keys, not for old ones)."""
    missing = []
    for f in dataclasses.fields(Config):
        tp = typing.get_type_hints(Config)[f.name]
        if f.name == "cameras":
            tp, section = typing.get_args(tp)[0], "cameras"
        elif dataclasses.is_dataclass(tp):
            section = f.name
        else:
            continue
        for g in dataclasses.fields(tp):
            if typing.get_type_hints(tp)[g.name] in (int, float) and f"{section}.{g.name}" not in RANGES:
                missing.append(f"{section}.{g.name}")
    assert not missing, f"numeric keys without a range in config.RANGES: {missing}"


def test_a_password_in_the_query_string_triggers_the_permission_warning(tmp_path, caplog):
    import logging
    import os

    path = tmp_path / "site.toml"
    path.write_text('[[cameras]]\nname = "a"\nurl = "rtsp://127.0.0.1:8554/x?password=hunter2"\n')
    os.chmod(path, 0o644)
    logging.getLogger("edgeagent").addHandler(caplog.handler)
    try:
        with caplog.at_level(logging.WARNING, logger="edgeagent"):
            cfg = load_config(path)
    finally:
        logging.getLogger("edgeagent").removeHandler(caplog.handler)
    assert any("readable by other users" in r.getMessage() for r in caplog.records)
    assert "hunter2" not in repr(cfg.cameras[0]) and "hunter2" not in cfg.cameras[0].masked_url


# ------------------------------------------------------------------------------------ property test

_SECTIONS = {f.name: typing.get_type_hints(Config)[f.name] for f in dataclasses.fields(Config) if f.name not in ("cameras", "notify", "source")}
_CAMERA_TP = typing.get_args(typing.get_type_hints(Config)["cameras"])[0]
_NOTIFY_TP = typing.get_args(typing.get_type_hints(Config)["notify"])[0]

_numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-10, max_value=1e5),
    st.integers(min_value=-(2**40), max_value=2**40),
    st.integers(min_value=-3, max_value=200),
)
_good_urls = st.builds(lambda h, p: f"rtsp://{h}{p}/live", st.sampled_from(["127.0.0.1", "u:p@ss w@127.0.0.1"]),
                       st.sampled_from(["", ":8554"]))
_urls = st.one_of(
    _good_urls,
    _good_urls,
    st.builds(lambda s, h, p, q: f"{s}://{h}{p}/live{q}",
              st.sampled_from(["rtsp", "rtsps", "http", "gopher", "RTSP"]),
              st.sampled_from(["127.0.0.1", "user:pa@ss@127.0.0.1", "u:p w@localhost", ""]),
              st.sampled_from(["", ":8554", ":0", ":99999", ":abc", ":-1"]),
              st.sampled_from(["", "?password=x", "?channel=1&token=y"])),
    st.text(string.printable, max_size=30),
)


def _in_range(key, tp):
    low, high, _ = RANGES[key]
    if tp is int:
        return st.integers(min_value=int(low) + (0 if RANGES[key][2] else 1), max_value=int(min(high, 10_000)))
    return st.floats(min_value=low, max_value=min(high, 1e4), exclude_min=not RANGES[key][2])


def _value_for(tp, key=""):
    if tp is bool:
        return st.one_of(st.booleans(), _numbers)
    if tp in (int, float):
        wrong = st.one_of(_numbers, st.sampled_from(["3", True]))
        if key in RANGES:  # mostly valid values, so the run-time half of the property is exercised too
            return st.one_of(_in_range(key, tp), _in_range(key, tp), _in_range(key, tp), wrong)
        return wrong
    if tp is str:
        return st.one_of(st.text(max_size=12), st.sampled_from(["none", "simulated", "m.onnx", "pnp", "2dfm-ransac"]))
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        return st.one_of(st.sampled_from(typing.get_args(tp)), st.text(max_size=5))
    if origin is tuple:
        return st.one_of(st.lists(_numbers, max_size=5), st.lists(st.text(max_size=5), max_size=3))
    return st.none()


def _table_for(cls, section, overrides=None):
    hints = typing.get_type_hints(cls)
    keys = [f.name for f in dataclasses.fields(cls)]
    strategies = {k: (overrides or {}).get(k, _value_for(hints[k], f"{section}.{k}")) for k in keys}
    return st.lists(st.sampled_from(keys), unique=True).flatmap(
        lambda chosen: st.fixed_dictionaries({k: strategies[k] for k in chosen}))


_camera = st.fixed_dictionaries(
    {"name": st.sampled_from(["a", "b", "c", "bad name"]), "url": _urls},
).flatmap(lambda base: _table_for(_CAMERA_TP, "cameras", {"url": _urls, "mount": st.sampled_from(["fixed", "ptz", "crane", "x"]), "name": st.just(base["name"])}).map(lambda t: {**base, **t}))

_notify_urls = st.sampled_from(["mqtt://u:pw@127.0.0.1:1883", "mqtts://127.0.0.1", "https://127.0.0.1/hook",
                                 "http://127.0.0.1:0/x", "gopher://x", "mqtt://:pw@", ""])
_notify = _table_for(_NOTIFY_TP, "notify", {"url": _notify_urls})

_config_tables = st.fixed_dictionaries(
    {},
    optional={**{name: _table_for(tp, name) for name, tp in _SECTIONS.items()},
              "cameras": st.lists(_camera, max_size=3), "notify": st.lists(_notify, max_size=2)},
)


def _run_what_the_daemon_derives(cfg: Config) -> None:
    """The conversions the daemon makes from config values, with the real code, none of which may raise."""
    from apscheduler.triggers.interval import IntervalTrigger

    for cam in cfg.cameras:
        IntervalTrigger(seconds=cam.interval_s)
        parts = urlsplit(cam.url)
        _ = parts.port  # the reader parses it too
        assert cam.masked_url == mask_url(cam.url)
    IntervalTrigger(seconds=cfg.storage.retention_interval_s)
    from edgeagent.notify import make_sink

    for n in cfg.notify:
        make_sink(n, cfg.site.name)  # parses the URL as the sender does
        assert mask_url(n.url) == n.masked_url
    timeout_ms(cfg.capture.open_timeout_s)
    timeout_ms(cfg.capture.read_timeout_s)
    for attempt in (0, 5, 60):
        backoff_delay(attempt, cfg.capture.backoff_initial_s, cfg.capture.backoff_max_s, random.Random(0))
    import numpy as np

    from edgeagent.retrieval.retriever import ViewCache

    ViewCache(np.eye(2, dtype=np.float32), ["a", "b"], cfg.retrieval.reretrieve_below, cfg.retrieval.view_change_below)
    mon = AlarmMonitor(cfg.alarms, cfg.cameras, registration=cfg.registration)
    for cam in cfg.cameras:
        mon.observe_registration(cam.name, RegistrationResult(status="failed", method="pnp", reason="x"), 1.0)
        mon.observe_stream(cam.name, StreamObservation(state="down", last_frame_time=None), 1e6)


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_config_tables)
def test_random_configs_are_either_refused_by_key_or_run(table):
    cfg, found = config_problems(table, "site.toml")
    if found:
        assert cfg is None
        roots = {*_SECTIONS, "cameras", "notify"}
        for p in found:
            root = p.split(":")[0].split(".")[0].split("[")[0]
            assert root in roots, f"problem without a key path: {p!r}"
        return
    _run_what_the_daemon_derives(cfg)


@pytest.mark.parametrize(
    ("values", "key"),
    [
        ({"ransac_threshold_m": 0.1, "max_inlier_rmse_m": 0.35}, "registration.max_inlier_rmse_m"),
        ({"ransac_threshold_rel": 0.01, "max_inlier_rmse_rel": 0.05}, "registration.max_inlier_rmse_rel"),
        ({"ransac_threshold_rel": 0.0, "max_inlier_rmse_rel": 0.01}, "registration.max_inlier_rmse_rel"),
    ],
)
def test_thresholds_that_make_the_rmse_check_impossible_are_refused(values, key):
    # The residual RMSE is over the pairs within 3x the RANSAC distance: a limit at 3x or above can never fail.
    from edgeagent.config import Config, RegistrationConfig, _check_values

    problems: list[str] = []
    _check_values(Config(registration=RegistrationConfig(**values)), problems)
    assert any(pr.startswith(key) for pr in problems), problems
    ok: list[str] = []
    _check_values(Config(), ok)
    assert not ok, ok

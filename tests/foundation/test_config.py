"""Config: every error names its key path; defaults round-trip; secrets masked."""

from __future__ import annotations

import dataclasses
import logging
import os
import tomllib
from pathlib import Path

import pytest

from edgeagent.config import CameraConfig, Config, load_config, parse_config
from edgeagent.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "configs" / "site.example.toml"
SECRET = "s3cr3t-pa55"

CAMERA = f"""
[[cameras]]
name = "north"
url = "rtsp://admin:{SECRET}@127.0.0.1:8554/north"
mount = "fixed"
"""


def problems_of(text: str) -> list[str]:
    with pytest.raises(ConfigError) as info:
        parse_config(text, "site.toml")
    assert "site.toml" in str(info.value)
    return info.value.problems


def test_empty_config_gives_defaults():
    assert parse_config("") == Config()


def test_example_config_documents_every_key_with_its_default():
    table = tomllib.loads(EXAMPLE.read_text())
    defaults = Config()
    for section in dataclasses.fields(Config):
        if section.name in ("cameras", "notify", "source"):
            continue
        documented = table[section.name]
        default = getattr(defaults, section.name)
        keys = {f.name for f in dataclasses.fields(default)}
        assert set(documented) == keys, f"[{section.name}] in the example differs from the config fields"
        for key in keys:
            want = getattr(default, key)
            got = documented[key]
            if isinstance(want, tuple):
                got = tuple(got)
            assert got == want, f"{section.name}.{key}: example says {got!r}, default is {want!r}"
    # Every camera key is documented in the example's comments.
    text = EXAMPLE.read_text()
    for f in dataclasses.fields(CameraConfig):
        assert f"#   {f.name}" in text, f"cameras.{f.name} is not documented in the example"
    from edgeagent.config import NotifyConfig

    for f in dataclasses.fields(NotifyConfig):
        assert f"#   {f.name}" in text or f", {f.name}" in text, f"notify.{f.name} is not documented in the example"


def test_example_config_loads(tmp_path):
    cfg = parse_config(EXAMPLE.read_text(), str(EXAMPLE))
    assert cfg.cameras[0].mount == "crane"
    assert cfg.cameras[0].mast_xy == (0.0, 0.0)


def test_unknown_key_names_its_path():
    problems = problems_of("[registration]\nmethd = 'pnp'\n")
    assert len(problems) == 1
    assert problems[0].startswith("registration.methd: unknown key")
    assert "method" in problems[0]  # lists the known keys


def test_unknown_section_and_camera_key():
    problems = problems_of("[sitee]\nname = 'x'\n" + CAMERA + "intervall_s = 3\n")
    assert any(p.startswith("sitee: unknown key") for p in problems)
    assert any(p.startswith("cameras[0].intervall_s: unknown key") for p in problems)


def test_every_problem_is_reported_with_value_and_expectation():
    text = """
[site]
aoi = [10, 0, 0, 5]
[registration]
method = "icp"
ransac_max_iters = "many"
[capture]
transport = "quic"
[[cameras]]
name = "a"
url = "rtsp://h/a"
mount = "tripod"
[[cameras]]
name = "b"
url = "rtsp://h/b"
mount = "crane"
"""
    problems = problems_of(text)
    joined = "\n".join(problems)
    assert "site.aoi: expected [xmin, ymin, xmax, ymax]" in joined
    assert "registration.method: expected one of '2dfm-ransac', 'pnp', got 'icp'" in joined
    assert "registration.ransac_max_iters: expected an integer, got 'many'" in joined
    assert "capture.transport: expected one of 'tcp', 'udp', got 'quic'" in joined
    assert "cameras[0].mount: expected one of 'fixed', 'ptz', 'crane', got 'tripod'" in joined
    assert "cameras[1].mast_xy: crane mounts need the mast position" in joined
    assert "cameras[1].jib_radius_m" in joined


def test_missing_required_camera_keys():
    problems = problems_of("[[cameras]]\nmount = 'fixed'\n")
    assert "cameras[0].name: required key is missing" in problems
    assert "cameras[0].url: required key is missing" in problems


def test_duplicate_camera_names_and_2dfm_without_model():
    text = CAMERA + CAMERA + "[registration]\nmethod = '2dfm-ransac'\n"
    problems = problems_of(text)
    assert any("cameras[1].name: duplicate camera name 'north'" in p for p in problems)
    assert any(p.startswith("registration.method: '2dfm-ransac' needs a pointmap model") for p in problems)


def test_bad_toml_names_the_file():
    with pytest.raises(ConfigError, match=r"site.toml: not valid TOML"):
        parse_config("[site\n", "site.toml")


def test_missing_file(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(ConfigError, match="nope.toml: config file not found"):
        load_config(missing)


def test_types_are_converted_and_frozen():
    cfg = parse_config("[registration]\nransac_threshold_m = 1\n[site]\naoi = [0, 0, 10, 20]\n")
    assert cfg.registration.ransac_threshold_m == 1.0 and isinstance(cfg.registration.ransac_threshold_m, float)
    assert cfg.site.aoi == (0.0, 0.0, 10.0, 20.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.site.name = "x"  # type: ignore[misc]


def test_bool_is_not_an_integer():
    problems = problems_of("[registration]\nmin_inliers = true\n")
    assert problems == ["registration.min_inliers: expected an integer, got True"]


def test_password_masked_in_repr_str_and_errors():
    cfg = parse_config(CAMERA)
    cam = cfg.cameras[0]
    assert cam.url.endswith("@127.0.0.1:8554/north") and SECRET in cam.url  # the reader needs it
    for text in (repr(cam), str(cam), repr(cfg), cam.masked_url):
        assert SECRET not in text
    assert "rtsp://admin:***@127.0.0.1:8554/north" in repr(cam)
    problems = problems_of(CAMERA + "mount = 1\n")
    assert all(SECRET not in p for p in problems)


def test_password_masked_in_bad_url_value():
    with pytest.raises(ConfigError) as info:
        parse_config(f"[[cameras]]\nname = 'x'\nurl = ['rtsp://u:{SECRET}@h/x']\n", "c.toml")
    assert SECRET not in str(info.value)
    assert all(SECRET not in p for p in info.value.problems)


def test_world_readable_config_with_password_warns(tmp_path, caplog):
    path = tmp_path / "site.toml"
    path.write_text(CAMERA)
    os.chmod(path, 0o644)
    logging.getLogger("edgeagent").addHandler(caplog.handler)  # the edgeagent tree does not propagate
    with caplog.at_level(logging.WARNING, logger="edgeagent"):
        load_config(path)
    assert any("readable by other users" in r.getMessage() for r in caplog.records)
    caplog.clear()
    os.chmod(path, 0o600)
    with caplog.at_level(logging.WARNING, logger="edgeagent"):
        load_config(path)
    assert not caplog.records
    assert all(SECRET not in r.getMessage() for r in caplog.records)
    logging.getLogger("edgeagent").removeHandler(caplog.handler)


def test_database_path_default_and_override():
    assert parse_config("[site]\nstate_dir = '/x'\n").database_path == Path("/x/edgeagent.db")
    assert parse_config("[storage]\ndatabase = '/y/db.sqlite'\n").database_path == Path("/y/db.sqlite")

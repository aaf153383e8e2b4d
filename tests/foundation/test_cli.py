"""The CLI in process: validate-config, exit codes, --help, docs parity."""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from edgeagent.cli import COMMANDS, build_parser, main

ROOT = Path(__file__).resolve().parents[2]
SECRET = "pa55word-xyz"


def test_validate_config_ok(tmp_path, capsys):
    (tmp_path / "ref").mkdir()
    (tmp_path / "ref" / "reference.json").write_text("{}")
    path = tmp_path / "site.toml"
    path.write_text(f"[site]\nname = 'x'\nreference = '{tmp_path / 'ref'}'\n"
                    "[[cameras]]\nname = 'north'\nurl = 'rtsp://127.0.0.1/x'\n")
    assert main(["run", "--config", str(path), "--validate-config"]) == 0
    assert capsys.readouterr().out.strip() == "ok"


def test_validate_config_warns_about_an_empty_reference_that_run_would_refuse(tmp_path, capsys):
    path = tmp_path / "site.toml"
    path.write_text("[site]\nname = 'x'\n")
    assert main(["run", "--config", str(path), "--validate-config"]) == 0  # the text is valid ...
    out = capsys.readouterr().out
    assert "warning: site.reference is empty" in out and "no [[cameras]]" in out  # ... but says what run lacks
    assert out.strip().splitlines()[-1].startswith("ok, with 2 warning(s)")


def test_validate_config_misspelt_key_exits_2_naming_key_without_password(tmp_path, capsys):
    path = tmp_path / "site.toml"
    path.write_text(
        f"[[cameras]]\nname = 'north'\nurl = 'rtsp://admin:{SECRET}@127.0.0.1/x'\nintervl_s = 5\n[registration]\nmethod = 'icp'\n"
    )
    os.chmod(path, 0o600)
    assert main(["run", "--config", str(path), "--validate-config"]) == 2
    out = capsys.readouterr()
    assert "cameras[0].intervl_s: unknown key" in out.out
    assert "registration.method: expected one of" in out.out
    assert SECRET not in out.out + out.err


def test_validate_config_missing_file_exits_2(tmp_path, capsys):
    assert main(["run", "--config", str(tmp_path / "none.toml"), "--validate-config"]) == 2
    assert "none.toml: config file not found" in capsys.readouterr().out


def test_help_lists_every_design_command():
    text = build_parser().format_help()
    for name in COMMANDS:
        assert re.search(rf"^\s+{name}\s", text, re.M), f"{name} missing from --help"


def test_a_named_command_gets_its_own_parser_only_and_the_rest_all(capsys):
    """``edgeagent progress ...`` builds the parser of progress alone (no benchmark imported for it); no
    command, a top-level option first, or a word that is no command: every command, as before."""
    one = build_parser(["--log-level", "WARNING", "progress", "--config", "x.toml"])
    (sub,) = [a for a in one._actions if isinstance(a, argparse._SubParsersAction)]
    assert list(sub.choices) == ["progress"]
    for argv in ([], ["--help"], ["--log-level", "INFO"], ["nosuch"], ["--version", "progress"]):
        (sub,) = [a for a in build_parser(argv)._actions if isinstance(a, argparse._SubParsersAction)]
        assert list(sub.choices) == list(COMMANDS), argv
    with pytest.raises(SystemExit):
        main(["progress", "--help"])
    assert "--ifc" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["nosuch"])
    assert "invalid choice: 'nosuch'" in capsys.readouterr().err


def test_console_script_runs_as_a_process(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(f"[[cameras]]\nname='a'\nurl='rtsp://u:{SECRET}@h/a'\nmout='ptz'\n")
    proc = subprocess.run(
        [sys.executable, "-m", "edgeagent", "run", "--config", str(path), "--validate-config"],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2
    assert "cameras[0].mout" in proc.stdout
    assert SECRET not in proc.stdout + proc.stderr


def test_unexpected_error_is_one_line_without_traceback(tmp_path, capsys):
    # doctor on a config whose state dir cannot be created reports a failed check, not a traceback.
    blocker = tmp_path / "file"
    blocker.write_text("x")
    path = tmp_path / "site.toml"
    path.write_text(f"[site]\nstate_dir = '{blocker}/sub'\n")
    code = main(["doctor", "--config", str(path)])
    out = capsys.readouterr()
    assert code == 1
    assert "state dir writable" in out.out and "Traceback" not in out.err


def test_doctor_passes_on_this_machine(capsys):
    assert main(["doctor"]) == 0, capsys.readouterr().out


@pytest.mark.parametrize("name", COMMANDS)
def test_every_command_documented_in_readme(name):
    readme = (ROOT / "README.md").read_text()
    assert re.search(rf"edgeagent {name}\b", readme), f"`edgeagent {name}` is not documented in README.md"

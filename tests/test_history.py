"""edgeagent history against the store fixture (a real SQLite file written through Store), checked back
by parsing its CSV and JSON."""

from __future__ import annotations

import csv
import io
import json
import sqlite3
from datetime import UTC, datetime

import pytest

from edgeagent.cli import main
from edgeagent.commands.history import parse_since
from edgeagent.errors import BadInputError
from edgeagent.store.reader import StoreReader, write_history_csv
from tests.fixtures.store import FILLED_NOW, FILLED_PASSWORD, N_PER_CAMERA
from tests.tui.sample_db import write_config

T0 = FILLED_NOW - 10.0 * N_PER_CAMERA


@pytest.fixture
def site(filled_db, tmp_path):
    return write_config(tmp_path, filled_db)


def test_csv_file_has_every_registration_oldest_first(site, filled_db, tmp_path, capsys):
    out = tmp_path / "history.csv"
    assert main(["history", "--config", str(site), "--csv", str(out)]) == 0
    assert f"{out}: 60 registration(s)" in capsys.readouterr().err
    rows = list(csv.DictReader(out.open(newline="")))
    assert len(rows) == 3 * N_PER_CAMERA
    assert [float(r["time"]) for r in rows] == sorted(float(r["time"]) for r in rows)
    first = rows[0]  # crane-north's first registration: ok, pnp
    assert first["camera"] == "crane-north" and first["status"] == "ok" and first["method"] == "pnp"
    assert float(first["time"]) == T0 + 10.0
    assert first["time_utc"] == datetime.fromtimestamp(T0 + 10.0, UTC).strftime("%Y-%m-%dT%H:%M:%S.000Z")
    assert first["survey_image"] == "IMG_0000.jpg"
    assert (int(first["n_matches"]), int(first["n_pairs"]), int(first["n_inliers"])) == (400, 200, 150)
    assert float(first["inlier_ratio"]) == pytest.approx(0.75) and float(first["inlier_rmse_m"]) == pytest.approx(0.05)
    assert (float(first["centre_x"]), float(first["centre_y"]), float(first["centre_z"])) == pytest.approx((12.0, 0.0, 30.0))
    assert float(first["timing_retrieval_ms"]) == 12.0 and float(first["timing_registration_ms"]) == 80.0
    failed = [r for r in rows if r["status"] == "failed"]
    assert len(failed) == 3 and all(r["reason"] == "no matches with survey image" for r in failed)
    assert all(r["centre_x"] == "" and r["inlier_rmse_m"] == "" for r in failed)  # unknown, not zero
    with sqlite3.connect(filled_db) as con:  # every row, nothing made up
        assert [r["id"] for r in rows] == [str(i) for (i,) in con.execute("SELECT id FROM registrations ORDER BY time, id")]
    assert FILLED_PASSWORD not in out.read_text()


def test_json_filters_by_camera_and_since(site, capsys):
    since = T0 + 150.0  # gate registers at T0 + 10 (i + 1) + 1: i = 14..19, every 5th (i % 5 == 4) rejected
    assert main(["history", "--config", str(site), "--camera", "gate", "--since", str(since), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["cameras"] == ["gate"] and doc["since"] == since and doc["count"] == 6
    assert {r["camera"] for r in doc["rows"]} == {"gate"}
    assert all(r["time"] >= since for r in doc["rows"])
    assert [r["status"] for r in doc["rows"]] == ["rejected", "ok", "ok", "ok", "ok", "rejected"]
    rejected = doc["rows"][0]
    assert rejected["reason"].startswith("inlier ratio 0.08") and rejected["inlier_rmse_m"] == 0.9
    assert rejected["timings_ms"] == {"retrieval": 26.0, "registration": 108.0, "store": 3.0}


def test_csv_to_stdout_is_the_default(site, capsys):
    assert main(["history", "--config", str(site), "--camera", "ptz-east", "--camera", "gate"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert len(rows) == 2 * N_PER_CAMERA and {r["camera"] for r in rows} == {"gate", "ptz-east"}


def test_iso_since_equals_unix_since(site, capsys):
    since = T0 + 150.0
    iso = datetime.fromtimestamp(since, UTC).strftime("%Y-%m-%dT%H:%M:%S")
    assert parse_since(iso) == since and parse_since(iso + "+00:00") == since and parse_since(str(since)) == since
    assert main(["history", "--config", str(site), "--since", iso, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["count"] == 3 * 6  # i = 14..19 of each camera


def test_bad_input_exits_2_naming_the_problem(site, tmp_path, capsys):
    assert main(["history", "--config", str(site), "--camera", "nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown camera(s) 'nope'; known: crane-north, gate, ptz-east" in err
    assert main(["history", "--config", str(site), "--since", "yesterday"]) == 2
    assert "--since 'yesterday': not a time" in capsys.readouterr().err
    assert main(["history", "--config", str(site), "--csv", "-", "--json"]) == 2
    assert "both write to stdout" in capsys.readouterr().err
    assert main(["history", "--config", str(site), "--csv", str(tmp_path / "no" / "dir.csv")]) == 2
    assert "dir.csv: cannot write the CSV file" in capsys.readouterr().err
    with pytest.raises(BadInputError):
        parse_since("nan")


def test_missing_database_exits_1(tmp_path, capsys):
    site = write_config(tmp_path, tmp_path / "missing.db")
    assert main(["history", "--config", str(site), "--json"]) == 1
    assert "database not found: the daemon has not run yet" in capsys.readouterr().err


def test_history_reads_without_writing(filled_db):
    before = filled_db.read_bytes()
    with StoreReader(filled_db) as reader:
        buf = io.StringIO()
        columns = write_history_csv(reader.history(), buf)
    assert columns[:4] == ["id", "time_utc", "time", "camera"] and "timing_store_ms" in columns
    assert filled_db.read_bytes() == before

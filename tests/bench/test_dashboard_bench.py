"""edgeagent bench dashboard on a tiny database: it builds what it says and prints its figures."""

from __future__ import annotations

import json
import sqlite3

from edgeagent.bench.dashboard import measure
from edgeagent.cli import main


def test_measure_builds_the_database_and_times_the_first_screen(tmp_path):
    db = tmp_path / "bench.db"
    out = measure(db, cameras=2, days=0.5, interval_s=600.0, repeat=1)
    assert out["registrations"] == 2 * 72 and out["bytes"] == db.stat().st_size
    with sqlite3.connect(db) as con:
        assert con.execute("SELECT count(*) FROM registrations").fetchone()[0] == 144
        assert con.execute("SELECT count(*) FROM thumbnails").fetchone()[0] == 2
    assert len(out["first_screen_s"]) == 1 and out["first_screen_median_s"] > 0 and out["snapshot_read_s"] > 0
    again = measure(db, cameras=2, days=0.5, interval_s=600.0, repeat=1)  # an existing file is reused
    assert again["reused"] is True


def test_the_command_prints_one_json_object(tmp_path, capsys):
    assert main(["bench", "dashboard", "--cameras", "1", "--days", "0.1", "--repeat", "1", "--json",
                 "--db", str(tmp_path / "b.db")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["cameras"] == 1 and out["registrations"] == 28 and set(out) >= {"first_screen_median_s", "detail_read_s"}

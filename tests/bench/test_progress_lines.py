"""A bench's progress off a terminal (a log, CI, a pipe): whole lines, never \\r-joined, at most one per interval."""

from __future__ import annotations

from edgeagent.bench import registration


def test_off_a_terminal_progress_is_whole_lines_at_most_one_per_interval(capsys, monkeypatch):
    monkeypatch.setattr(registration, "_last_line", [-float("inf")])
    for i in range(5):
        registration._progress(f"frame {i}")
    err = capsys.readouterr().err
    assert err == "frame 0\n"  # the first at once, the rest within the interval held back
    monkeypatch.setattr(registration, "_last_line", [-float("inf")])  # the interval has passed
    registration._progress("frame 5")
    assert capsys.readouterr().err == "frame 5\n"

"""Progress of long commands: whole lines off a terminal (logs, journald), rich bars on one."""

from __future__ import annotations

import io

from edgeagent.progress_bars import Progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_off_a_terminal_a_phase_prints_a_line_per_tenth_and_never_a_carriage_return():
    out = io.StringIO()
    prog = Progress("survey", out)
    for k in range(1, 101):
        prog.phase("extract", k, 100)
    prog.phase("match", note="exhaustive ...")
    prog.info("survey: left out x.jpg: no matches")
    prog.close()
    text = out.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    extract = [ln for ln in lines if ln.startswith("survey extract")]
    # The first report, one per tenth (10, 20, ... 90) and the last.
    assert [ln.split("] ")[1].split()[0] for ln in extract] == ["1/100", *(f"{10 * t}/100" for t in range(1, 11))]
    assert lines[-2] == "survey match      exhaustive ..." and lines[-1] == "survey: left out x.jpg: no matches"


def test_on_a_terminal_the_phases_are_rich_bars_and_info_lines_stay_whole():
    out = _Terminal()
    with Progress("sim", out) as prog:
        assert prog.tty
        for k in range(1, 6):
            prog.phase("generate", k, 5, note=f"frame {k}")
        prog.info("a line of its own")
    text = out.getvalue()
    assert "5/5" in text and "frame 5" in text and "a line of its own" in text
    assert "\x1b[" in text  # drawn in place with terminal control codes, not printed line by line
    assert "[####" not in text  # the plain renderer was not used


def test_quiet_prints_nothing():
    out = _Terminal()
    prog = Progress("survey", out, quiet=True)
    prog.phase("extract", 1, 2)
    prog.info("x")
    prog.close()
    assert out.getvalue() == ""

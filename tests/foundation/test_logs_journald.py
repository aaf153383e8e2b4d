"""journald priorities: ``<N>`` prefixes on every line when stderr is the journal, plain text otherwise."""

from __future__ import annotations

import logging
import os
import subprocess
import sys

from edgeagent.logs import JournalFormatter, stderr_is_journal, syslog_priority


def _record(level: int, msg: str, exc: bool = False) -> logging.LogRecord:
    exc_info = None
    if exc:
        try:
            raise ValueError("boom")
        except ValueError:
            exc_info = sys.exc_info()
    return logging.LogRecord("edgeagent.agent", level, __file__, 1, msg, None, exc_info)


def test_each_level_gets_its_syslog_priority():
    fmt = JournalFormatter("%(name)s: %(message)s")
    got = [fmt.format(_record(lv, "m")) for lv in (logging.DEBUG, logging.INFO, logging.WARNING, logging.ERROR, logging.CRITICAL)]
    assert got == ["<7>edgeagent.agent: m", "<6>edgeagent.agent: m", "<4>edgeagent.agent: m", "<3>edgeagent.agent: m",
                   "<2>edgeagent.agent: m"]
    assert syslog_priority(logging.WARNING + 5) == 4 and syslog_priority(5) == 7


def test_every_line_of_a_traceback_keeps_the_priority():
    lines = JournalFormatter("%(message)s").format(_record(logging.ERROR, "first\nsecond", exc=True)).split("\n")
    assert len(lines) > 3 and all(line.startswith("<3>") for line in lines)
    assert lines[-1] == "<3>ValueError: boom"


def test_journal_stream_is_recognised_by_device_and_inode(tmp_path):
    with open(tmp_path / "err", "w") as f:
        st = os.fstat(f.fileno())
        assert stderr_is_journal(f, {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"})
        assert not stderr_is_journal(f, {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino + 1}"})  # inherited, not ours
        assert not stderr_is_journal(f, {})


def test_setup_logging_prefixes_under_journald_and_stays_plain_otherwise(tmp_path):
    code = ("import logging, os, sys\n"
            "st = os.fstat(2)\n"
            "if sys.argv[1] == 'journal': os.environ['JOURNAL_STREAM'] = f'{st.st_dev}:{st.st_ino}'\n"
            "from edgeagent.logs import setup_logging\n"
            "setup_logging('INFO')\n"
            "logging.getLogger('edgeagent.x').error('camera down rtsp://u:Secr3t@h/x')\n"
            "logging.getLogger('edgeagent.x').info('fine')\n")
    for mode, want in (("journal", ["<3>edgeagent.x: camera down rtsp://u:***@h/x", "<6>edgeagent.x: fine"]),
                       ("plain", ["ERROR edgeagent.x: camera down rtsp://u:***@h/x", "INFO edgeagent.x: fine"])):
        err = tmp_path / f"{mode}.log"
        with open(err, "w") as f:
            subprocess.run([sys.executable, "-c", code, mode], stderr=f, check=True, timeout=60)
        assert err.read_text().splitlines() == want

"""The skip allow-list (a pytest plugin, loaded by the root conftest).

A skipped test is a test that did not run, so a run with a skip whose reason is not listed here fails,
and a broken import can never turn into a quiet skip while CI stays green.
"""

from __future__ import annotations

import re

import pytest

#: Skip reasons that may end a run green: the machine, not the project, lacks a feature. Each pattern is
#: matched against the skip's reason; everything the set-up script installs (ffmpeg, onnx, laspy, torch,
#: the pinned Textual, systemd-analyze, the lund photos in ../shared) is not here, so missing it fails.
#: The one exception is a *strict* xfail of a target the docs report as missed, with its measured figure: it
#: runs every time and fails the run the day it passes (XPASS), so the docs and this list get updated.
SKIP_ALLOWED: dict[str, str] = {
    r"this kernel has no PR_SET_MDWE": "the MemoryDenyWriteExecute check needs Linux >= 6.3",
    r"systemd-analyze has no --offline": "offline security scoring needs systemd >= 250",
    r"chown to root needs root": "the service install's config-folder ownership can only be set by root",
}

_unlisted: list[tuple[str, str]] = []


def _reason(report: pytest.TestReport) -> str:
    if hasattr(report, "wasxfail"):
        return f"xfail: {report.wasxfail}"
    longrepr = report.longrepr
    if isinstance(longrepr, tuple) and len(longrepr) == 3:
        return str(longrepr[2]).removeprefix("Skipped: ")
    return str(longrepr)


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if report.skipped:
        reason = _reason(report)
        if not any(re.search(pattern, reason) for pattern in SKIP_ALLOWED):
            _unlisted.append((report.nodeid, reason))


def pytest_terminal_summary(terminalreporter, exitstatus, config) -> None:
    if _unlisted:
        terminalreporter.section("skips not on the allow-list (conftest.SKIP_ALLOWED)", red=True)
        for nodeid, reason in _unlisted:
            terminalreporter.line(f"{nodeid}: {reason}")


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if _unlisted and session.exitstatus == 0:
        session.exitstatus = 1

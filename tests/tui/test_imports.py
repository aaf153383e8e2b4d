"""The dashboard never imports the pipeline, and the core never imports Textual (checked in subprocesses)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

PIPELINE = ("edgeagent.registration", "edgeagent.pointmap", "edgeagent.capture", "edgeagent.daemon",
            "edgeagent.survey", "edgeagent.retrieval")
HEAVY = ("open3d", "pycolmap", "onnxruntime", "cv2", "laspy")


def _modules_after_import(module: str) -> set[str]:
    code = f"import json, sys; import {module}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def test_dashboard_imports_no_pipeline_and_no_heavy_library():
    mods = _modules_after_import("edgeagent.tui.app")
    assert "textual" in mods  # the check itself works
    loaded = sorted(m for m in mods if m.split(".")[0] in HEAVY or any(m == p or m.startswith(p + ".") for p in PIPELINE))
    assert loaded == [], f"the dashboard pulls in {loaded}"


def test_status_and_export_commands_import_light():
    # `edgeagent status` and the export module the dashboard's `e` uses are light too until used.
    for module in ("edgeagent.tui.report", "edgeagent.export", "edgeagent.commands.export"):
        mods = _modules_after_import(module)
        bad = sorted(m for m in mods if m.split(".")[0] in (*HEAVY, "textual"))
        assert bad == [], f"{module} pulls in {bad}"


CORE = ("edgeagent.store.db", "edgeagent.registration", "edgeagent.daemon", "edgeagent.capture",
        "edgeagent.pointmap", "edgeagent.monitor", "edgeagent.survey.bundle", "edgeagent.store.reader",
        "edgeagent.store.records")


@pytest.mark.parametrize("module", CORE)
def test_core_never_imports_textual(module):
    mods = _modules_after_import(module)
    assert module in mods
    assert not any(m == "textual" or m.startswith("textual.") for m in mods), f"{module} imports textual"

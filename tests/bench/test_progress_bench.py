"""``edgeagent bench progress`` on the tiny simulated site (one stage) with its real SfM bundle, through the
GT-pose floor and the daemon's pnp path; its pure scoring; the plan written on the fly for a sim without
``gt/plan.ifc`` (the same elements as the one ``sim generate`` writes)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from edgeagent.bench.progress import element_truth, planned_stages, score_stage, sim_plan
from edgeagent.cli import main
from edgeagent.sim.scene import Box


def test_score_stage_counts_partly_built_as_built_and_leaves_unseen_out():
    st = ["built", "partly built", "built", "not built", "not built", "unseen", "unseen"]
    gt = [True, True, False, False, True, True, False]
    s = score_stage(st, gt)
    assert (s["elements"], s["seen"], s["unseen"]) == (7, 5, 2)
    assert s["built"] == {"precision": pytest.approx(2 / 3), "recall": pytest.approx(2 / 3)}
    assert s["not_built"] == {"precision": pytest.approx(1 / 2), "recall": pytest.approx(1 / 2)}
    none = score_stage(["unseen", "not built"], [True, False])
    assert none["built"] == {"precision": None, "recall": None}
    assert none["not_built"] == {"precision": 1.0, "recall": 1.0}
    with pytest.raises(ValueError):
        score_stage(["built"], [])


def test_truth_is_planned_stage_reached_and_still_present():
    box = Box((0, 0, 0), (1, 1, 1), "concrete", (1, 1, 1), "wall_2", first=0, last=0)
    planned = {"a": ("wall_2", 0), "b": ("column_1_1", 1), "c": ("no_box", 1)}
    boxes = {"wall_2": box, "column_1_1": Box((0, 0, 0), (1, 1, 1), "concrete", (1, 1, 1), "column_1_1", first=1)}
    assert element_truth(planned, boxes, 0) == {"a": True, "b": False, "c": False}
    assert element_truth(planned, boxes, 1) == {"a": False, "b": True, "c": True}


def test_a_sim_without_a_plan_gets_one_written_from_its_scene(sim_tiny, tmp_path):
    old = tmp_path / "old_sim"
    (old / "gt").mkdir(parents=True)
    shutil.copy(Path(sim_tiny) / "sim.json", old / "sim.json")
    path, how = sim_plan(old, tmp_path)
    assert path == tmp_path / "plan.ifc" and "on the fly" in how
    assert not (old / "gt" / "plan.ifc").exists()
    assert planned_stages(path) == planned_stages(Path(sim_tiny) / "gt" / "plan.ifc")
    path2, how2 = sim_plan(Path(sim_tiny), tmp_path / "unused")
    assert path2 == Path(sim_tiny) / "gt" / "plan.ifc" and how2 == "gt/plan.ifc"


def test_bench_progress_on_the_tiny_site(sim_tiny, reference_tiny, tmp_path, capsys):
    out = tmp_path / "progress.json"
    assert main(["bench", "progress", "--sim", str(sim_tiny), "--reference", str(reference_tiny),
                 "--sources", "pnp,gt-pose", "--frames", "4", "--json", str(out)]) == 0
    assert "bench progress: tiny preset" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert doc["headline"] == "pnp" and doc["uses_ground_truth"] is False
    all_ = doc["all"]
    assert all_["plan"]["how"] == "gt/plan.ifc" and all_["stages"] == [0] and all_["frames"] == 4
    n = all_["plan"]["elements"]
    assert n == 86
    assert all_["sources"]["gt-pose"]["uses_ground_truth"] is True
    assert all_["sources"]["pnp"]["uses_ground_truth"] is False
    for s, r in all_["sources"].items():
        g = r["stages"]["0"]
        assert g["elements"] == n and g["seen"] + g["unseen"] == n
        assert sum(g["counts"].values()) == n and g["counts"]["unseen"] == g["unseen"]
        assert g["truth_built_seen"] + g["truth_not_built_seen"] == g["seen"]
        assert g["update_s"] > 0 and set(g["built"]) == {"precision", "recall"}
        # The misses are exactly the seen elements judged against their truth.
        said_built = g["counts"]["built"] + g["counts"]["partly built"]
        wrong_built = sum(1 for m in g["misses"] if m["truth"] == "not built")
        if said_built:
            assert g["built"]["precision"] == pytest.approx(1 - wrong_built / said_built), s
    gt = all_["sources"]["gt-pose"]["stages"]["0"]
    # The GT-pose floor (measured with 4 frames: 35 built, 6 partly built, 32 not built, 13 unseen): every
    # stage-0 element it sees it calls built, and what it calls not built is not built; its misses are later
    # elements called (partly) built: the column formwork standing at stage 0 where column_5_* are planned,
    # and stage-1 walls at observed 0.28 to 0.44 (docs/progress.md, "bench progress").
    assert gt["seen"] >= 0.6 * n
    assert gt["built"]["recall"] == 1.0 and gt["not_built"]["precision"] == 1.0
    assert gt["built"]["precision"] >= 0.8
    assert all(m["truth"] == "not built" and m["planned_stage"] == 1 for m in gt["misses"])
    # The daemon's pnp path fuses all 4 frames, but its sparse tie points reach no element's
    # min_seen_fraction: it sees no more than the floor (measured: nothing seen).
    pnp = all_["sources"]["pnp"]
    assert pnp["frame_counts"].get("fed") == 4
    assert pnp["stages"]["0"]["seen"] <= gt["seen"]

"""Plan dates (edgeagent.progress.schedule): an IFC's 4D schedule read per element through both of
ifcopenshell.api.sequence's links (real files written with ifcopenshell.api, read back by read_ifc), a
GlobalId,planned_date CSV over it and its refusals by file, line and value, and the behind-plan rule."""

from __future__ import annotations

import datetime as dt

import pytest

from edgeagent.errors import BadInputError, ProgressError
from edgeagent.progress.ifc import read_ifc
from edgeagent.progress.schedule import behind_plan, parse_as_of, plan_dates, read_schedule_csv
from tests.progress.ifc_maker import make_ifc

D = dt.date


def _box(name: str, x: float) -> tuple:
    return ("IfcColumn", name, (x, 0.0, 0.0), (x + 0.5, 0.5, 3.0))


BOXES = [_box(n, 2.0 * i) for i, n in enumerate(["out", "in_start", "two", "both", "summary", "none"])]
TASKS = [
    # An output (assign_product) with its finish, and a start that is not read when a finish is there.
    {"name": "cast out", "start": "2026-03-02T09:00:00", "finish": "2026-03-30T17:00:00", "outputs": ["out"]},
    # An input (assign_process) with a start only: the start is the date.
    {"name": "prepare", "start": "2026-04-10T09:00:00", "inputs": ["in_start"]},
    # Two output tasks: the later one (the element is done when its last task is).
    {"name": "formwork", "finish": "2026-03-01T17:00:00", "outputs": ["two"]},
    {"name": "pour", "finish": "2026-03-15", "outputs": ["two"]},
    # An input task and an output task: the output's date wins though the input's is later.
    {"name": "inspect", "finish": "2026-05-01T17:00:00", "inputs": ["both"]},
    {"name": "build both", "finish": "2026-04-01T17:00:00", "outputs": ["both"]},
    # A summary task without times: the latest of its nested tasks.
    {"name": "level 0", "outputs": ["summary"]},
    {"name": "level 0 a", "parent": "level 0", "finish": "2026-06-01T17:00:00"},
    {"name": "level 0 b", "parent": "level 0", "finish": "2026-06-20T17:00:00"},
]


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    return read_ifc(make_ifc(tmp_path_factory.mktemp("sched") / "tasks.ifc", BOXES, tasks=TASKS))


def _by_name(plan) -> dict[str, str]:
    return {e.name: e.global_id for e in plan.elements}


def test_the_ifc_schedule_gives_each_linked_element_its_date(plan):
    ids = _by_name(plan)
    got = {n: plan.planned_dates.get(g) for n, g in ids.items()}
    assert got == {"out": D(2026, 3, 30), "in_start": D(2026, 4, 10), "two": D(2026, 3, 15),
                   "both": D(2026, 4, 1), "summary": D(2026, 6, 20), "none": None}


def test_a_file_without_tasks_has_no_dates(tmp_path):
    assert read_ifc(make_ifc(tmp_path / "plain.ifc", BOXES)).planned_dates == {}


def test_a_task_date_that_is_not_a_date_is_refused_by_file_and_task(tmp_path):
    path = make_ifc(tmp_path / "bad_task.ifc", BOXES[:1], tasks=[{"name": "cast", "finish": "next week",
                                                                  "outputs": ["out"]}])
    with pytest.raises(ProgressError, match=r"bad_task\.ifc: IfcTask #\d+ 'cast': ScheduleFinish 'next week'"):
        read_ifc(path)


def _write(path, text: str):
    path.write_text(text, encoding="utf-8")
    return path


def test_a_csv_wins_over_the_ifc_and_an_unknown_globalid_is_a_warning(plan, tmp_path):
    ids = _by_name(plan)
    # A BOM (a spreadsheet's export), extra columns, an empty date, a blank line, a GlobalId of another model.
    csv = _write(tmp_path / "plan.csv", "\ufeffGlobalId,planned_date,note\n"
                 f"{ids['out']},2026-05-05,late\n"
                 f"{ids['none']},2026-02-01T08:00:00,\n"
                 f"{ids['two']},,no date here\n"
                 "\n"
                 "3vB2YO$MX4xv5uCqZZG05x,2026-01-01,other model\n")
    dates = plan_dates(plan.planned_dates, csv, ids.values(), D(2026, 4, 1))
    assert dates.dates[ids["out"]] == D(2026, 5, 5) and dates.source[ids["out"]] == "csv"
    assert dates.dates[ids["none"]] == D(2026, 2, 1) and dates.source[ids["none"]] == "csv"
    assert dates.dates[ids["two"]] == D(2026, 3, 15) and dates.source[ids["two"]] == "ifc"  # empty cell: the IFC's
    assert len(dates.warnings) == 1
    assert "plan.csv:6: GlobalId 3vB2YO$MX4xv5uCqZZG05x is not an element of the plan" in dates.warnings[0]
    doc = dates.to_json()
    assert doc["as_of"] == "2026-04-01" and doc["csv"] == str(csv) and doc["dated"] == 6
    assert doc["from_csv"] == 2 and doc["from_ifc"] == 4 and doc["warnings"] == list(dates.warnings)
    # The header may name the column global_id, as `edgeagent progress --csv` writes it.
    again, _ = read_schedule_csv(_write(tmp_path / "own.csv", f"global_id,status,planned_date\n{ids['out']},built,2026-03-03\n"),
                                 ids.values())
    assert again == {ids["out"]: D(2026, 3, 3)}


@pytest.mark.parametrize("text, match", [
    ("GlobalId,planned_date\n{out},2026-03-30\n{two},soon\n", r"bad\.csv:3: planned_date 'soon' of \S+ is not a date"),
    ("GlobalId,planned_date\n{out},2026-13-01\n", r"bad\.csv:2: planned_date '2026-13-01'"),
    ("GlobalId,date\n{out},2026-03-30\n", r"bad\.csv:1: expected a header with the columns GlobalId and planned_date"),
    ("GlobalId,planned_date\n,2026-03-30\n", r"bad\.csv:2: empty GlobalId"),
    ("GlobalId,planned_date,note\n{out}\n", r"bad\.csv:2: expected 3 columns, got 1"),
    ("GlobalId,planned_date\n{out},2026-03-30\n{out},2026-04-30\n",
     r"bad\.csv:3: GlobalId \S+ planned for 2026-04-30 here and for 2026-03-30 on line 2"),
    ("", r"bad\.csv: empty schedule CSV"),
])
def test_a_bad_csv_is_refused_naming_file_line_and_value(plan, tmp_path, text, match):
    ids = _by_name(plan)
    with pytest.raises(ProgressError, match=match):
        read_schedule_csv(_write(tmp_path / "bad.csv", text.format(**ids)), ids.values())


def test_a_missing_csv_is_refused(tmp_path):
    with pytest.raises(ProgressError, match=r"nope\.csv: schedule CSV not found"):
        read_schedule_csv(tmp_path / "nope.csv", [])


def test_behind_plan_never_guesses():
    on = D(2026, 4, 1)
    due, later = D(2026, 3, 30), D(2026, 4, 2)
    assert behind_plan("not built", due, on) is True
    assert behind_plan("partly built", due, on) is True
    assert behind_plan("not built", on, on) is True  # due on the day itself
    assert behind_plan("built", due, on) is False
    assert behind_plan("not built", later, on) is False
    assert behind_plan("partly built", later, on) is False
    assert behind_plan("unseen", due, on) is None  # not looked at: no verdict
    assert behind_plan("not built", None, on) is None  # no date: no verdict


def test_as_of():
    assert parse_as_of("2026-04-01") == D(2026, 4, 1)
    before = dt.datetime.now(dt.UTC).date()
    assert before <= parse_as_of(None) <= dt.datetime.now(dt.UTC).date()  # today, UTC (midnight may pass)
    with pytest.raises(BadInputError, match=r"--as-of: expected a date YYYY-MM-DD, got '1 April'"):
        parse_as_of("1 April")

"""The daemon's live progress (edgeagent.progress.live) on the scene of test_status: a real IFC read with
ifcopenshell, real SiteModels fused from synthetic clouds (one where the planned column ``not_built`` is not
there, one where it stands), a real SQLite file and a real webhook receiver on 127.0.0.1. A confirmed status
change is delivered once; a flip judged once and then back is not."""

from __future__ import annotations

import json

import numpy as np
import pytest

from edgeagent.config import NotifyConfig
from edgeagent.notify import OutboxSender
from edgeagent.progress.ifc import read_ifc
from edgeagent.progress.live import LiveProgress
from edgeagent.sitemodel.model import SiteModel, SiteModelParams
from edgeagent.store import Store
from edgeagent.store.progress import PROGRESS_CHANGED, load_progress
from tests.agent.conftest import wait_for
from tests.notify.conftest import mosquitto, receiver  # noqa: F401 - the real broker and HTTP receiver fixtures
from tests.progress.ifc_maker import make_ifc
from tests.progress.scene import hidden, plane
from tests.progress.test_status import AOI, NOT_BUILT, PLAN, T0, TOP, _cloud


def _cloud_with_the_column() -> np.ndarray:
    """What TOP sees once ``not_built`` stands: its top and its two faces towards TOP (-x, -y), and the rest of
    the scene but what the column hides."""
    (x0, y0, z0), (x1, y1, z1) = NOT_BUILT[2], NOT_BUILT[3]
    rest = _cloud()
    rest = rest[~hidden(rest, TOP, NOT_BUILT[2], NOT_BUILT[3])]
    return np.vstack([rest, plane(2, z1, (x0, y0, 0), (x1, y1, 0)), plane(0, x0, (0, y0, z0), (0, y1, z1)),
                      plane(1, y0, (x0, 0, z0), (x1, 0, z1))])


def _model(cloud: np.ndarray) -> SiteModel:
    m = SiteModel.create(AOI, SiteModelParams(z_max=8.0))
    for i in range(3):
        m.fuse(cloud, TOP, T0 + 60.0 * i, "top")
    return m


@pytest.fixture(scope="module")
def models() -> dict[str, SiteModel]:
    return {"without": _model(_cloud()), "with": _model(_cloud_with_the_column())}


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    return read_ifc(make_ifc(tmp_path_factory.mktemp("ifc") / "plan.ifc", PLAN))


def _status(store: Store, name: str) -> str:
    return {r.name: r.status for r in load_progress(store)}[name]


def test_a_confirmed_change_is_delivered_once_and_a_flip_never(models, plan, receiver, tmp_path):  # noqa: F811
    receiver.fail_first = 0
    clock = [0.0]
    with Store.open(tmp_path / "s.db") as s:
        cfg = NotifyConfig(kind="webhook", url=receiver.url, min_severity="info", backoff_initial_s=0.1,
                           backoff_max_s=0.3, timeout_s=2.0)
        sender = OutboxSender.from_config(s, [cfg], "site", poll_s=0.1)
        sender.start()
        try:
            live = LiveProgress(s, plan, interval_s=60.0, confirm=2, clock=lambda: clock[0],
                                wall_clock=lambda: T0 + clock[0])

            def judge(which: str) -> list | None:
                clock[0] += 60.0
                return live.judge(models[which])

            assert judge("without") == []  # the first judgement: recorded, no event
            assert _status(s, "not_built") == "not built" and _status(s, "built") == "built"
            assert judge("with") == []  # judged built once: pending
            assert judge("without") == []  # and back: the flip is forgotten
            assert _status(s, "not_built") == "not built"
            assert judge("with") == []  # built, 1 of 2
            changes = judge("with")  # built, 2 of 2: confirmed
            assert [(c["name"], c["from"], c["to"]) for c in changes] == [("not_built", "not built", "built")]
            assert judge("with") == []  # nothing new
            assert live.judgements == 6
            assert wait_for(lambda: len(receiver.requests) >= 1, 10)
            assert not wait_for(lambda: len(receiver.requests) > 1, 1.0, 0.1)
        finally:
            sender.stop()
        assert _status(s, "not_built") == "built"
    (headers, body), = receiver.requests
    ev = json.loads(body)
    assert ev["kind"] == PROGRESS_CHANGED and ev["severity"] == "info" and ev["state"] == "raised"
    assert ev["camera"] is None and ev["message"] == "not_built (IfcColumn, Level 0): not built -> built"
    m = ev["metrics"]
    assert (m["ifc_class"], m["storey"], m["from"], m["to"]) == ("IfcColumn", "Level 0", "not built", "built")
    assert m["global_id"] == [e.global_id for e in plan.elements if e.name == "not_built"][0]
    assert m["observed_fraction"] >= 0.6
    assert headers["X-Edgeagent-Event"] == ev["id"]


def test_the_interval_holds_judgements_apart_and_zero_turns_them_off(models, plan, tmp_path):
    clock = [0.0]
    with Store.open(tmp_path / "s.db") as s:
        live = LiveProgress(s, plan, interval_s=300.0, clock=lambda: clock[0])
        assert live.judge(models["without"]) == []
        clock[0] += 299.0
        assert live.judge(models["without"]) is None  # too soon: not judged, nothing written
        clock[0] += 1.0
        assert live.judge(models["without"]) == []
        assert live.judgements == 2
        off = LiveProgress(s, plan, interval_s=0.0, clock=lambda: clock[0])
        assert not off.due() and off.judge(models["with"]) is None


def test_a_failed_write_is_reported_and_judged_again_at_the_next_save(models, plan, tmp_path):
    clock = [0.0]
    failures = []

    def failing(fn):  # the daemon's store guard when the disk is full: the write fails, None comes back
        failures.append(fn)
        return None

    with Store.open(tmp_path / "s.db") as s:
        live = LiveProgress(s, plan, interval_s=300.0, clock=lambda: clock[0])
        assert live.judge(models["without"], failing) is None and len(failures) == 1
        assert load_progress(s) == [] and live.judgements == 0
        clock[0] += 1.0  # the next save, before the interval: judged again, since nothing was stored
        assert live.judge(models["without"]) == [] and len(load_progress(s)) == len(plan.elements)


def test_the_live_keys_are_validated_with_their_names():
    from edgeagent.config import parse_config
    from edgeagent.errors import ConfigError

    cfg = parse_config("[progress]\n")
    assert (cfg.progress.interval_s, cfg.progress.confirm, cfg.progress.notify) == (300.0, 2, True)
    with pytest.raises(ConfigError, match=r"progress\.interval_s: expected a number in \[0, .*got -1\.0"):
        parse_config("[progress]\ninterval_s = -1.0\n")
    with pytest.raises(ConfigError, match=r"progress\.confirm: expected a number in \[1, .*got 0"):
        parse_config("[progress]\nconfirm = 0\n")
    with pytest.raises(ConfigError, match=r"progress\.confirm: expected an integer, got 1\.5"):
        parse_config("[progress]\nconfirm = 1.5\n")
    with pytest.raises(ConfigError, match=r"progress\.notify: expected true or false, got 'yes'"):
        parse_config('[progress]\nnotify = "yes"\n')


def test_every_sink_gets_it_through_the_outbox_and_min_severity_filters_it(mosquitto, receiver, tmp_path):  # noqa: F811 - fixtures
    """An MQTT sink with min_severity = "info" delivers the event on its events topic; a webhook at the default
    floor (warning) skips it (its cursor moves past, nothing is posted)."""
    from edgeagent.store.progress import save_progress
    from tests.notify.conftest import Recorder

    receiver.fail_first = 0
    rec = Recorder(mosquitto.port, "edgeagent/#")
    el = {"global_id": "C4", "ifc_class": "IfcColumn", "name": "column C4", "storey": "Level 1", "status": "not built",
          "observed_fraction": 0.05, "seen_fraction": 1.0, "cameras": ["a"], "first_seen": 1.0, "last_seen": None}
    with Store.open(tmp_path / "s.db") as s:
        sinks = [NotifyConfig(kind="mqtt", url=mosquitto.url, min_severity="info", backoff_initial_s=0.2,
                              backoff_max_s=0.5, timeout_s=2.0),
                 NotifyConfig(kind="webhook", url=receiver.url, backoff_initial_s=0.1, backoff_max_s=0.3, timeout_s=2.0)]
        sender = OutboxSender.from_config(s, sinks, "site", poll_s=0.1)
        sender.start()
        try:
            save_progress(s, [el], now=10.0, confirm=1)
            save_progress(s, [{**el, "status": "built", "observed_fraction": 0.9}], now=20.0, confirm=1)
            sender.wake()
            assert wait_for(lambda: any(e["kind"] == PROGRESS_CHANGED for e in rec.events()), 10)
            assert wait_for(lambda: all(v.pending == 0 for v in s.outbox_sinks().values()), 10)
        finally:
            sender.stop()
        assert receiver.requests == []  # below the webhook's floor
    (ev,) = [e for e in rec.events() if e["kind"] == PROGRESS_CHANGED]
    assert ev["message"] == "column C4 (IfcColumn, Level 1): not built -> built" and ev["metrics"]["to"] == "built"
    rec.close()

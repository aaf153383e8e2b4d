"""The tick scheduler: the pure due-tick decision, and an overloaded schedule on real threads."""

from __future__ import annotations

import os
import threading
import time
from collections import Counter

import pytest

from edgeagent.schedule import CameraSchedule, TickScheduler, default_workers, on_due, usable_cpus


def test_a_due_tick_is_queued_deferred_or_supersedes_the_pending_one():
    cam = CameraSchedule("a", 1.0, next_due=0.0)
    assert on_due(cam, 0.0) == "queue"
    cam.queued_due, cam.in_queue = 0.0, True
    assert on_due(cam, 1.0) == "stale"  # the tick waiting for a worker is superseded: the new one takes its place
    cam.queued_due, cam.in_queue, cam.running = None, False, True
    assert on_due(cam, 2.0) == "defer"  # never a second tick of a camera while one runs: it waits for it
    cam.queued_due = 2.0
    assert on_due(cam, 3.0) == "busy"  # the deferred one is superseded before the running one ended


def test_achieved_interval_is_the_median_start_to_start():
    cam = CameraSchedule("a", 8.0, next_due=0.0)
    assert cam.achieved_interval_s() is None
    cam.starts.extend([0.0, 8.0, 16.5, 24.0, 40.0])  # gaps 8, 8.5, 7.5, 16
    assert cam.achieved_interval_s() == pytest.approx(8.25)


@pytest.mark.parametrize("cpus", [1, 2, 8])
@pytest.mark.parametrize("cameras", [0, 1, 3, 16])
def test_default_workers_one_per_cpu_at_most_one_per_camera(cameras, cpus):
    assert default_workers(cameras, cpus) == max(1, min(cameras, cpus))


def test_default_workers_counts_the_cpus_this_process_may_use():
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert usable_cpus() == cpus
    assert default_workers(1000) == cpus and default_workers(1) == 1


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="workers"):
        TickScheduler(lambda n, d: None, workers=0)
    s = TickScheduler(lambda n, d: None, workers=1)
    with pytest.raises(ValueError, match="cam.*interval_s"):
        s.add("cam", 0.0)


def test_an_overloaded_schedule_skips_ticks_with_a_reason_and_never_runs_a_camera_twice_at_once():
    """Four cameras every 50 ms, each tick takes 120 ms, one worker: far more due than can run."""
    active: Counter[str] = Counter()
    most: Counter[str] = Counter()
    ran: Counter[str] = Counter()
    lock = threading.Lock()
    overlap = []

    def tick(name: str, due: float) -> None:
        with lock:
            active[name] += 1
            most[name] = max(most[name], active[name])
            if active[name] > 1:
                overlap.append(name)
        time.sleep(0.12)
        with lock:
            active[name] -= 1
            ran[name] += 1

    names = ["a", "b", "c", "d"]
    stop = threading.Event()
    sched = TickScheduler(tick, workers=1, stop=stop)
    t0 = time.monotonic()
    for i, n in enumerate(names):
        sched.add(n, 0.05, first_due=t0 + 0.01 * i)
    sched.start()
    deadline = time.monotonic() + 30.0
    # Run until every camera has run at least twice (fair: none starves behind the others).
    while min(ran[n] for n in names) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    sched.stop(timeout=2.0)
    stats = sched.stats()

    assert not overlap and all(most[n] == 1 for n in names)
    assert all(stats[n]["max_concurrent"] == 1 for n in names)
    assert min(ran[n] for n in names) >= 2, ran
    # Every tick that did not run is counted with its reason, and the counts add up.
    for n in names:
        s = stats[n]
        assert s["skipped_total"] == sum(s["skipped"].values())
        assert set(s["skipped"]) == {"busy", "stale", "late"}
        assert s["runs"] + s["skipped_total"] <= s["due"] <= s["runs"] + s["skipped_total"] + 1
    assert sum(stats[n]["skipped_total"] for n in names) > 0
    assert sum(stats[n]["skipped"]["stale"] + stats[n]["skipped"]["busy"] for n in names) > 0
    # Round robin: no camera ran more than a couple of turns more than another.
    assert max(ran.values()) - min(ran.values()) <= 2, ran
    assert all(stats[n]["achieved_interval_s"] is None or stats[n]["achieved_interval_s"] > 0.05 for n in names)


def test_a_tick_that_raises_does_not_stop_the_worker():
    calls: Counter[str] = Counter()

    def tick(name: str, due: float) -> None:
        calls[name] += 1
        raise RuntimeError("boom")

    sched = TickScheduler(tick, workers=1)
    sched.add("a", 0.02)
    sched.start()
    deadline = time.monotonic() + 10.0
    while calls["a"] < 3 and time.monotonic() < deadline:
        time.sleep(0.02)
    sched.stop(timeout=1.0)
    assert calls["a"] >= 3


def test_a_dispatcher_that_wakes_intervals_late_skips_the_ticks_it_slept_past_as_late():
    """A stalled machine, on a clock the test moves: camera due every 1 s, the dispatcher next looks at
    10.3 s: the ticks due at 1..9 s are lost (reason ``late``), the one due at 10 s runs."""
    now = [0.0]
    ran: list[float] = []
    went = threading.Condition()

    def tick(name: str, due: float) -> None:
        with went:
            ran.append(due)
            went.notify_all()

    sched = TickScheduler(tick, workers=1, clock=lambda: now[0])
    sched.add("a", 1.0, first_due=0.0)
    sched.start()
    try:
        with went:
            assert went.wait_for(lambda: len(ran) == 1, timeout=30.0)
            now[0] = 10.3  # the dispatcher reads it within a second (it never sleeps longer)
            assert went.wait_for(lambda: len(ran) == 2, timeout=30.0)
    finally:
        sched.stop(timeout=2.0)
    assert ran == [0.0, 10.0]
    s = sched.stats()["a"]
    assert s["skipped"] == {"busy": 0, "stale": 0, "late": 9}
    assert (s["due"], s["runs"]) == (11, 2)

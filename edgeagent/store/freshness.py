"""How far each stored camera value can be trusted now: ``fresh``, ``stale`` or ``unknown`` (pure).

The dashboard, ``edgeagent status`` (text and ``--json``) and ``/api/stats`` all judge a camera by these
rules, so that a script reading the JSON sees what an engineer sees on the screen: a camera whose agent
is down, or whose values are older than their period, is ``stale``, never the ``live``/``ok`` last
written.
"""

from __future__ import annotations

from dataclasses import dataclass

from edgeagent.store.reader import HEARTBEAT_INTERVAL_S
from edgeagent.store.records import CameraRow, Snapshot

__all__ = ["STALE_AFTER_PERIODS", "DEFAULT_INTERVAL_S", "CAMERA_STATES", "freshness", "CameraView", "camera_view",
           "camera_views", "camera_status", "snapshot_dict"]

#: A value is stale once it is older than this many of its expected periods (the heartbeat's rule:
#: the agent counts as running while its beat is younger than 3 beats).
STALE_AFTER_PERIODS = 3.0
#: The registration period of a camera the config does not name (``cameras.interval_s``'s default).
DEFAULT_INTERVAL_S = 10.0
#: The states the header counts cameras by, in its order. ``stale``: what is stored is older than its
#: expected period (or the agent is not running), so the stream state shown is only the last one known;
#: ``unknown``: nothing reported yet.
CAMERA_STATES = ("live", "reconnecting", "down", "disabled", "stale", "unknown")


def freshness(age_s: float | None, period_s: float, running: bool) -> str:
    """``fresh``, ``stale`` or ``unknown`` for a value ``age_s`` seconds old that is renewed every
    ``period_s`` seconds: unknown when never reported, stale when the agent is not running (nothing renews
    it) or it is older than :data:`STALE_AFTER_PERIODS` periods."""
    if age_s is None:
        return "unknown"
    if not running or age_s > STALE_AFTER_PERIODS * period_s:
        return "stale"
    return "fresh"


@dataclass(frozen=True)
class CameraView:
    """One camera as the dashboard shows it: its row, and how far each part of it can be trusted.

    ``stream`` is the freshness of the stream fields (state, fps, last frame: renewed each heartbeat),
    ``registration`` that of the last registration's fields (status, counts, RMSE, drift: renewed every
    ``interval_s``, or the camera's real cadence when slower: ``interval_s`` here is that period).
    ``state`` is what the header counts (:data:`CAMERA_STATES`); ``health`` the row
    colour: the row's health while its stream fields are fresh, else ``stale``/``unknown``.
    """

    row: CameraRow
    stream: str
    registration: str
    state: str
    health: str
    interval_s: float
    running: bool = True

    @property
    def name(self) -> str:
        return self.row.name


def camera_view(c: CameraRow, running: bool, interval_s: float = DEFAULT_INTERVAL_S,
                heartbeat_s: float = HEARTBEAT_INTERVAL_S) -> CameraView:
    """How fresh camera ``c`` is with the agent ``running`` (or not), registering every ``interval_s``."""
    # The registration's period is the configured interval, or the camera's real cadence when its ticks
    # take longer than that (a slow pipeline is not a stopped one).
    period = max(float(interval_s), c.reg_spacing_s or 0.0)
    stream = freshness(c.state_age_s, heartbeat_s, running) if c.state is not None else "unknown"
    reg = freshness(c.reg_age_s, period, running) if c.reg_status is not None else "unknown"
    if stream == "fresh":
        state, health = c.state or "unknown", c.health
    elif stream == "stale" or reg == "stale":
        state = health = "stale"
    else:
        state = health = "unknown"
    if state == "disabled" or not c.enabled:
        state, health = "disabled", "unknown"
    if stream == "fresh" and reg == "stale" and health == "ok":
        health = "warning"  # the stream is live but nothing registered for several periods
    return CameraView(c, stream, reg, state, health, period, running)


def camera_views(snap: Snapshot, intervals: dict[str, float] | None = None) -> tuple[CameraView, ...]:
    """:func:`camera_view` of every camera of ``snap``; ``intervals`` maps names to ``interval_s``."""
    iv = intervals or {}
    return tuple(camera_view(c, snap.agent.running, iv.get(c.name, DEFAULT_INTERVAL_S)) for c in snap.cameras)



def camera_status(view: CameraView) -> dict[str, object]:
    """The judged fields of one camera for JSON: ``state`` and ``health`` as the dashboard shows them
    (``stale``/``unknown`` when the stored ones may no longer hold), ``fresh`` (both the stream and the
    registration fields fresh), each part's freshness, and the stored ``stored_state``/``stored_health``."""
    return {"state": view.state, "health": view.health, "fresh": view.stream == "fresh" and view.registration == "fresh",
            "stream_freshness": view.stream, "registration_freshness": view.registration,
            "stored_state": view.row.state, "stored_health": view.row.health, "period_s": view.interval_s}


def snapshot_dict(snap: Snapshot, intervals: dict[str, float] | None = None) -> dict[str, object]:
    """:meth:`Snapshot.as_dict` with every camera judged (:func:`camera_status`): what ``status --json``
    prints and ``/api/stats`` serves. ``intervals``: camera -> ``interval_s`` (default
    :data:`DEFAULT_INTERVAL_S`)."""
    doc = snap.as_dict()
    views = {v.name: v for v in camera_views(snap, intervals)}
    doc["cameras"] = [{**c, **camera_status(views[c["name"]])} for c in doc["cameras"]]
    return doc

"""AlarmMonitor: per-camera rule state over a stream of observations -> raise/clear events.

The monitor does no I/O: the agent feeds it observations (a registration result, a stream report, the
outcome of a database write) and writes the events it returns through the store
(:func:`edgeagent.monitor.sink.write_events`). Its state is rebuilt at start from the store's active
alarms and baselines (:meth:`AlarmMonitor.from_store`), so a restart neither duplicates nor forgets an
alarm.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from edgeagent.config import AlarmsConfig, CameraConfig, RegistrationConfig
from edgeagent.monitor import rules
from edgeagent.monitor.hysteresis import RuleState, step
from edgeagent.monitor.rules import StreamObservation
from edgeagent.records import RegistrationResult
from edgeagent.redact import redact

__all__ = ["AlarmMonitor", "AlarmEvent", "BaselineEvent", "Event", "KINDS", "SEVERITY", "StreamObservation"]

#: Every alarm kind, and its severity.
SEVERITY: dict[str, str] = {
    "stream_down": "critical",
    "stream_frozen": "warning",
    "registration_failing": "warning",
    "quality_degraded": "warning",
    "scale_unstable": "warning",
    "pose_drift": "critical",
    "store_failing": "critical",
    "pointmap_unavailable": "warning",
}
KINDS = tuple(SEVERITY)
#: Agent-wide kinds (camera None): the database, the pointmap server.
_AGENT_KINDS = ("store_failing", "pointmap_unavailable")
_CAMERA_KINDS = tuple(k for k in KINDS if k not in _AGENT_KINDS)
_SCALE_HISTORY = 10


@dataclass(frozen=True)
class AlarmEvent:
    """Raise or clear alarm ``kind`` for ``camera`` (None = agent-wide) at ``time`` (UNIX s)."""

    action: Literal["raise", "clear"]
    kind: str
    camera: str | None
    severity: str
    message: str
    time: float


@dataclass(frozen=True)
class BaselineEvent:
    """A camera's baseline pose was set (centre (3,) site frame m, rotation camera -> site; crane
    baselines are at azimuth 0 around the mast, see :func:`edgeagent.monitor.rules.to_crane_reference`)."""

    camera: str
    centre: np.ndarray
    rotation: np.ndarray
    n_registrations: int
    time: float


Event = AlarmEvent | BaselineEvent


@dataclass
class _Camera:
    cfg: CameraConfig
    since: float
    rules: dict[str, RuleState] = field(default_factory=lambda: {k: RuleState() for k in _CAMERA_KINDS})
    messages: dict[str, str] = field(default_factory=dict)
    baseline: tuple[np.ndarray, np.ndarray] | None = None
    pending: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    scales: deque[float] = field(default_factory=lambda: deque(maxlen=_SCALE_HISTORY))


class AlarmMonitor:
    """Hysteresis over the rules of docs/alarms.md for every configured camera, plus ``store_failing``."""

    def __init__(
        self,
        config: AlarmsConfig,
        cameras: Sequence[CameraConfig],
        *,
        registration: RegistrationConfig | None = None,
        baselines: Mapping[str, Any] | None = None,
        active: Iterable[tuple[str | None, str]] = (),
        now: float = 0.0,
    ):
        """``baselines``: camera -> object with ``.centre`` and ``.rotation`` (e.g. the store's
        :class:`~edgeagent.store.records.Baseline`); ``active``: ``(camera, kind)`` alarms already raised;
        ``registration``: the acceptance thresholds the quality alarms warn ahead of (``alarms.quality_margin``)."""
        self.config = config
        reg = registration or RegistrationConfig()
        m = config.quality_margin
        #: The warning levels: fractions of the one set of thresholds in [registration].
        self.max_inlier_rmse_m = m * reg.max_inlier_rmse_m
        self.min_inlier_ratio = reg.min_inlier_ratio / m
        self.max_scale_spread = m * reg.max_scale_spread
        self._cams = {c.name: _Camera(c, now) for c in cameras}
        self._store = RuleState()
        self._store_message = "database writes fail"
        self._pointmap = RuleState()
        self._pointmap_message = "pointmap server away"
        for name, b in (baselines or {}).items():
            if name in self._cams:
                self._cams[name].baseline = (np.asarray(b.centre, dtype=np.float64), np.asarray(b.rotation, dtype=np.float64))
        for camera, kind in active:
            if camera is None and kind == "store_failing":
                self._store = RuleState(active=True, raised=now)
            elif camera is None and kind == "pointmap_unavailable":
                self._pointmap = RuleState(active=True, raised=now)
            elif camera in self._cams and kind in _CAMERA_KINDS:
                self._cams[camera].rules[kind] = RuleState(active=True, raised=now)

    @classmethod
    def from_store(cls, config: AlarmsConfig, cameras: Sequence[CameraConfig], store: Any, now: float, *,
                   registration: RegistrationConfig | None = None) -> AlarmMonitor:
        """A monitor that resumes from the store's active alarms and baselines."""
        active = [(a.camera, a.kind) for a in store.active_alarms()]
        return cls(config, cameras, registration=registration, baselines=store.baselines(), active=active, now=now)

    # ------------------------------------------------------------------ state

    @property
    def cameras(self) -> tuple[str, ...]:
        """Names of the cameras watched."""
        return tuple(self._cams)

    def active(self) -> set[tuple[str | None, str]]:
        """The ``(camera, kind)`` alarms the monitor holds active."""
        out: set[tuple[str | None, str]] = {(None, "store_failing")} if self._store.active else set()
        if self._pointmap.active:
            out.add((None, "pointmap_unavailable"))
        for name, cam in self._cams.items():
            out.update((name, kind) for kind, st in cam.rules.items() if st.active)
        return out

    def message(self, camera: str | None, kind: str) -> str:
        """The message of the newest bad observation of a rule (for re-raising after a store outage)."""
        if camera is None:
            return self._pointmap_message if kind == "pointmap_unavailable" else self._store_message
        return self._cam(camera).messages.get(kind, kind.replace("_", " "))

    def raised_time(self, camera: str | None, kind: str) -> float | None:
        """When the monitor raised ``kind`` for ``camera`` (UNIX s), or None if it is not active."""
        if camera is None:
            st = self._pointmap if kind == "pointmap_unavailable" else self._store
        else:
            st = self._cam(camera).rules[kind]
        return st.raised

    def baseline(self, camera: str) -> tuple[np.ndarray, np.ndarray] | None:
        """The camera's baseline ``(centre, rotation)`` or None while it is still being collected."""
        return self._cam(camera).baseline

    def reset_baseline(self, camera: str) -> None:
        """Forget the baseline (the camera was moved on purpose); the next ok registrations set it again.
        Clears a held ``pose_drift`` state without an event: the caller clears the stored alarm."""
        cam = self._cam(camera)
        cam.baseline = None
        cam.pending.clear()
        cam.rules["pose_drift"] = RuleState()

    # ------------------------------------------------------------------ observations

    def _cam(self, name: str) -> _Camera:
        try:
            return self._cams[name]
        except KeyError:
            raise KeyError(f"camera {name!r} is not configured (known: {', '.join(self._cams) or 'none'})") from None

    def _apply(self, cam: _Camera, kind: str, bad: bool | None, now: float, message: str) -> list[Event]:
        if bad:
            cam.messages[kind] = redact(message)
        state, transition = step(cam.rules[kind], bad, self.config.raise_after, self.config.clear_after, now)
        cam.rules[kind] = state
        if transition is None:
            return []
        name = cam.cfg.name
        text = cam.messages.get(kind, message) if transition == "raise" else f"{name}: {kind.replace('_', ' ')} cleared"
        return [AlarmEvent(transition, kind, name, SEVERITY[kind], text, now)]

    def observe_stream(self, camera: str, obs: StreamObservation, now: float) -> list[Event]:
        """Feed one stream report (``now`` UNIX s); returns stream_down / stream_frozen events."""
        cam = self._cam(camera)
        a = self.config
        age = now - (cam.since if obs.last_frame_time is None else obs.last_frame_time)
        why = f" ({redact(obs.last_error)})" if obs.last_error else ""
        down_msg = f"{camera}: stream {obs.state}, no frame for {age:.0f} s (alarms.stream_down_s {a.stream_down_s:g}){why}"
        frozen_msg = f"{camera}: {obs.identical_frames} identical frames in a row (alarms.frozen_frames {a.frozen_frames})"
        events = self._apply(cam, "stream_down", rules.stream_down_bad(obs, now, cam.since, a.stream_down_s), now, down_msg)
        events += self._apply(cam, "stream_frozen", rules.stream_frozen_bad(obs, a.frozen_frames), now, frozen_msg)
        return events

    def observe_registration(self, camera: str, result: RegistrationResult, now: float) -> list[Event]:
        """Feed one :class:`~edgeagent.records.RegistrationResult` (``now`` UNIX s)."""
        cam = self._cam(camera)
        a = self.config
        events: list[Event] = []
        reason = f": {redact(result.reason)}" if result.reason else ""
        events += self._apply(
            cam,
            "registration_failing",
            rules.registration_failing_bad(result.status),
            now,
            f"{camera}: registration {result.status} {a.raise_after} times in a row{reason}",
        )
        rmse, ratio = result.inlier_rmse_m, result.inlier_ratio
        rmse = None if rmse is None or not np.isfinite(rmse) else float(rmse)
        ratio = None if ratio is None or not np.isfinite(ratio) else float(ratio)
        shown = ", ".join(
            s
            for s in (
                f"inlier RMSE {rmse:.2f} m (warn above {self.max_inlier_rmse_m:.3g})" if rmse is not None else "",
                f"inlier ratio {ratio:.2f} (warn below {self.min_inlier_ratio:.3g})" if ratio is not None else "",
            )
            if s
        )
        events += self._apply(
            cam, "quality_degraded", rules.quality_bad(rmse, ratio, self.max_inlier_rmse_m, self.min_inlier_ratio), now, f"{camera}: registration quality degraded: {shown}"
        )
        scale = result.scale if result.ok and result.scale is not None and np.isfinite(result.scale) else None
        spread = result.scale_spread
        scale_bad = rules.scale_bad(scale, spread, list(cam.scales), self.max_scale_spread, a.max_scale_change)
        median = float(np.median(cam.scales)) if cam.scales else float("nan")
        events += self._apply(
            cam,
            "scale_unstable",
            scale_bad,
            now,
            f"{camera}: scale unstable: scale {scale if scale is not None else float('nan'):.3f} vs recent median {median:.3f}, "
            f"spread {spread if spread is not None else float('nan'):.2f} (warn above {self.max_scale_spread:.3g}, "
            f"max_scale_change {a.max_scale_change:g})",
        )
        if scale is not None:
            # Every ok scale joins the history, so a lasting change becomes the new normal and clears.
            cam.scales.append(float(scale))
        if result.ok:
            events += self._observe_pose(cam, result, now)
        return events

    def _observe_pose(self, cam: _Camera, result: RegistrationResult, now: float) -> list[Event]:
        pose = _pose(result)
        if pose is None:
            return []
        centre, rotation = pose
        cfg = cam.cfg
        # A crane without its mast position (rejected by config validation) is watched like a fixed mount.
        mount = "fixed" if cfg.mount == "crane" and len(cfg.mast_xy) != 2 else cfg.mount
        if cam.baseline is None:
            if mount == "crane":
                centre, rotation = rules.to_crane_reference(centre, rotation, cfg.mast_xy)
            cam.pending.append((centre, rotation))
            if len(cam.pending) < self.config.baseline_registrations:
                return []
            c, r = rules.mean_pose([p[0] for p in cam.pending], [p[1] for p in cam.pending])
            cam.baseline = (c, r)
            n = len(cam.pending)
            cam.pending.clear()
            return [BaselineEvent(cfg.name, c, r, n, now)]
        a = self.config
        dev = rules.pose_deviation(mount, centre, rotation, cam.baseline[0], cam.baseline[1], cfg.mast_xy, cfg.jib_radius_m)
        if mount == "crane":
            where = f"{dev.distance_m:.2f} m off the slewing circle (radial {dev.radial_m:+.2f} m, height {dev.height_m:+.2f} m)"
        else:
            where = f"centre moved {dev.distance_m:.2f} m from its baseline"
        if dev.angle_deg is not None:
            where += f", orientation changed {dev.angle_deg:.1f} deg"
        msg = f"{cfg.name}: {where} (alarms.drift_m {a.drift_m:g}, drift_deg {a.drift_deg:g})"
        return self._apply(cam, "pose_drift", rules.drift_bad(dev, a.drift_m, a.drift_deg), now, msg)

    def observe_store(self, ok: bool, now: float, error: str = "") -> list[Event]:
        """Feed the outcome of one database write; returns agent-wide ``store_failing`` events."""
        if not ok:
            self._store_message = redact(f"database writes fail: {error}" if error else "database writes fail")
        state, transition = step(self._store, not ok, self.config.raise_after, self.config.clear_after, now)
        self._store = state
        if transition is None:
            return []
        text = self._store_message if transition == "raise" else "database writes succeed again"
        return [AlarmEvent(transition, "store_failing", None, SEVERITY["store_failing"], text, now)]


    def observe_pointmap(self, down_since: float | None, now: float, after_s: float, error: str = "") -> list[Event]:
        """Feed the pointmap server's state: ``down_since`` (UNIX s) while it does not answer, None while it
        does. Agent-wide ``pointmap_unavailable`` is raised once it has been away ``after_s`` seconds
        (frames fall back meanwhile) and cleared when it answers again."""
        if down_since is not None:
            self._pointmap_message = redact(f"pointmap server away for {now - down_since:.0f} s"
                                            + (f": {error}" if error else ""))
            if self._pointmap.active or now - down_since < after_s:
                return []
            self._pointmap = RuleState(active=True, raised=now)
            return [AlarmEvent("raise", "pointmap_unavailable", None, SEVERITY["pointmap_unavailable"],
                               self._pointmap_message, now)]
        if not self._pointmap.active:
            return []
        self._pointmap = RuleState()
        return [AlarmEvent("clear", "pointmap_unavailable", None, SEVERITY["pointmap_unavailable"],
                           "pointmap server answers again", now)]


def _pose(result: RegistrationResult) -> tuple[np.ndarray, np.ndarray] | None:
    """Camera centre (m) and rotation (camera -> site) of a result (site frame), None without both."""
    centre, rotation = result.camera_pose()
    return None if centre is None or rotation is None else (centre, rotation)

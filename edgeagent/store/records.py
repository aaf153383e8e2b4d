"""The store's records: one frozen dataclass per kind of row, shared by the writer and the readers.

Times are UNIX seconds (UTC, float); coordinates in the site frame (metres, z up); rotations map
camera -> site. :class:`Camera`, :class:`CameraState`, :class:`RegistrationRow`, :class:`Cloud`,
:class:`Alarm` and :class:`Baseline` are rows of their tables; :class:`AgentInfo`, :class:`CameraRow`,
:class:`RegistrationPoint` and :class:`Snapshot` are what the dashboard and ``status`` show, read by
:class:`edgeagent.store.reader.StoreReader`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "Camera",
    "CameraState",
    "RegistrationRow",
    "Cloud",
    "Alarm",
    "Baseline",
    "OutboxEvent",
    "SinkState",
    "RetentionReport",
    "AgentInfo",
    "CameraRow",
    "RegistrationPoint",
    "Snapshot",
    "MetricSeries",
    "Thumbnail",
    "SiteChangeRow",
    "ProgressElementRow",
]


@dataclass(frozen=True)
class Camera:
    """A row of ``cameras``: the URL is stored with its password masked."""

    name: str
    url_masked: str
    mount: str
    enabled: bool


@dataclass(frozen=True)
class CameraState:
    """A row of ``camera_state`` (the capture heartbeat); times UNIX seconds."""

    camera: str
    state: str
    last_frame_time: float | None
    fps: float | None
    frames: int
    rejected_frames: int
    reconnects: int
    reconnects_1h: int
    stalls_1h: int
    quality: str | None
    last_error: str | None
    updated: float
    #: The scheduler's figures (agent heartbeat): configured and achieved interval (s), ticks run and
    #: skipped, skipped by reason (JSON text ``{"busy": n, "stale": n, "late": n}``).
    interval_s: float | None = None
    achieved_interval_s: float | None = None
    ticks: int = 0
    ticks_skipped: int = 0
    skip_reasons: str | None = None


@dataclass(frozen=True)
class RegistrationRow:
    """A row of ``registrations`` with its JSON columns decoded.

    ``world_from_camera`` is the 4x4 camera -> site transform (None unless ok); ``centre`` the camera
    centre in the site frame (m); ``yaw/pitch/roll_deg`` as :func:`edgeagent.geometry.yaw_pitch_roll_deg`.
    ``has_cloud`` says whether its cloud is still stored (retention keeps the newest N per camera).
    """

    id: int
    time: float
    camera: str
    survey_image: str | None
    method: str
    simulated: bool
    status: str
    reason: str | None
    n_matches: int | None
    n_pairs: int | None
    n_inliers: int | None
    inlier_ratio: float | None
    inlier_rmse_m: float | None
    scale: float | None
    scale_spread: float | None
    world_from_camera: np.ndarray | None
    centre: np.ndarray | None
    yaw_deg: float | None
    pitch_deg: float | None
    roll_deg: float | None
    timings_ms: dict[str, float]
    extras: dict[str, Any]
    has_cloud: bool
    #: The acceptance that decided the row (``pnp`` / ``sim3``) and the Sim3's own verdict (``ok`` or its
    #: rejection reason; None when no Sim3 was fitted): schema 8.
    gate: str | None = None
    sim3_verdict: str | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass(frozen=True)
class Cloud:
    """A stored cloud: site-frame xyz float32 (N,3) metres, rgb uint8 (N,3); ``weight`` (N,) float32 the points'
    confidences for the site model, None when every point weighs 1 (:mod:`edgeagent.store.blobs`); ``sight``
    (M,3) float32 the frame's points beyond the AOI, depth for the site model only, None when none was kept."""

    registration_id: int
    camera: str
    time: float
    xyz: np.ndarray
    rgb: np.ndarray
    weight: np.ndarray | None = None
    sight: np.ndarray | None = None

    @property
    def point_count(self) -> int:
        return len(self.xyz)


@dataclass(frozen=True)
class Alarm:
    """A row of ``alarms``; ``camera`` is None for agent-wide alarms (``store_failing``)."""

    id: int
    camera: str | None
    kind: str
    severity: str
    raised: float
    cleared: float | None
    message: str
    acknowledged: float | None

    @property
    def active(self) -> bool:
        return self.cleared is None


@dataclass(frozen=True)
class Baseline:
    """A camera's reference pose for ``pose_drift``: centre (3,) site frame (m), rotation camera -> site."""

    camera: str
    time: float
    centre: np.ndarray
    rotation: np.ndarray
    n_registrations: int


@dataclass(frozen=True)
class OutboxEvent:
    """A row of ``outbox``: one alarm transition waiting to be delivered to the notification sinks.

    ``seq`` orders delivery; ``event_id`` is stable across redeliveries (receivers dedup by it);
    ``state`` is ``raised``, ``cleared`` or ``acknowledged``; ``metrics`` the camera's key figures then
    (inlier RMSE m, inliers, inlier ratio, frame age s, stream state; absent keys unknown)."""

    seq: int
    event_id: str
    time: float
    alarm_id: int
    camera: str | None
    kind: str
    state: str
    severity: str
    message: str
    metrics: dict[str, Any]


@dataclass(frozen=True)
class SinkState:
    """A row of ``outbox_sinks`` with its backlog: events waiting (``pending``), sent, and lost to the
    outbox bound (``dropped``)."""

    sink: str
    last_id: int
    delivered: int
    dropped: int
    pending: int
    updated: float


@dataclass(frozen=True)
class RetentionReport:
    """What :meth:`edgeagent.store.db.Store.apply_retention` deleted (ids), and the cut-off time it used."""

    cutoff: float
    cloud_ids: tuple[int, ...]
    registration_ids: tuple[int, ...]
    alarm_ids: tuple[int, ...]

    def as_dict(self) -> dict[str, Any]:
        return {
            "cutoff": self.cutoff,
            "clouds": len(self.cloud_ids),
            "registrations": len(self.registration_ids),
            "alarms": len(self.alarm_ids),
        }


@dataclass(frozen=True)
class AgentInfo:
    """The daemon's heartbeat row and whether it is running.

    ``running`` is True when the last beat (the ``agent`` row's, or the fresher ``<database>.beat`` file's)
    is younger than ``stale_after_s`` and the instance lock does not say that no daemon is alive;
    ``summary`` says plainly why not otherwise ("no heartbeat recorded: the daemon has not run yet", "last
    heartbeat 2 min ago"). While a running daemon's database writes fail, ``store_failing_since`` (UNIX s)
    and ``store_error`` say since when and why, and ``summary`` starts "running, store failing since".
    """

    running: bool
    summary: str
    pid: int | None = None
    version: str | None = None
    started: float | None = None
    last_beat: float | None = None
    beat_age_s: float | None = None
    uptime_s: float | None = None
    site_name: str | None = None
    status: str | None = None
    config_hash: str | None = None
    store_failing_since: float | None = None
    store_error: str | None = None


@dataclass(frozen=True)
class CameraRow:
    """One camera as the dashboard shows it. ``None`` means "not known yet".

    Drift is the distance (m) and rotation angle (degrees) of the last ok registration's camera pose
    from the camera's baseline (the monitor's ``baselines`` row; without one, the camera's first ok
    registration still in the database), site frame, by the mount's rules (:func:`pose_drift`).
    """

    name: str
    mount: str
    enabled: bool
    state: str | None = None
    #: Seconds since the daemon last wrote the camera's state row (stream state, fps; every heartbeat).
    state_age_s: float | None = None
    fps: float | None = None
    last_frame_age_s: float | None = None
    frames: int = 0
    reconnects: int = 0
    quality: str | None = None
    last_error: str | None = None
    reg_id: int | None = None
    reg_age_s: float | None = None
    #: Median seconds between the camera's last registrations (its real cadence: a tick that takes
    #: longer than ``interval_s`` spaces them out), or None with fewer than two.
    reg_spacing_s: float | None = None
    reg_status: str | None = None
    reg_method: str | None = None
    reg_reason: str | None = None
    survey_image: str | None = None
    simulated: bool = False
    n_matches: int | None = None
    n_pairs: int | None = None
    n_inliers: int | None = None
    inlier_ratio: float | None = None
    inlier_rmse_m: float | None = None
    scale: float | None = None
    scale_spread: float | None = None
    centre: tuple[float, float, float] | None = None
    yaw_pitch_roll_deg: tuple[float, float, float] | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    #: Points of the camera's newest stored cloud (dense after multi-view stereo, sparse from pnp alone).
    cloud_points: int | None = None
    drift_m: float | None = None
    drift_deg: float | None = None
    active_alarms: int = 0
    health: str = "unknown"
    #: Self-calibration (docs/registration.md): ``collecting`` (``calibration_frames`` gathered toward a fit),
    #: ``calibrated`` or ``failed`` (``calibration_reason``); None before the camera's first pnp frame. The
    #: fit's focal (px), k1, k2 and reprojection RMSE (px), and that of the last frame registered on it.
    calibration: str | None = None
    calibration_frames: int | None = None
    calibration_reason: str | None = None
    focal_px: float | None = None
    k1: float | None = None
    k2: float | None = None
    #: The fit's principal point (px, 0 = the top-left pixel's centre) where it was fitted, else None (the
    #: image centre).
    principal_point: tuple[float, float] | None = None
    calibration_rmse_px: float | None = None
    recent_rmse_px: float | None = None
    #: The scheduler: configured and achieved tick interval (s, median start to start), ticks run and
    #: ticks skipped (by reason: busy = the previous tick still ran, stale = superseded while waiting
    #: for a worker, late = the scheduler itself woke late).
    interval_s: float | None = None
    achieved_interval_s: float | None = None
    ticks: int = 0
    ticks_skipped: int = 0
    skip_reasons: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class RegistrationPoint:
    """One registration, for sparklines (oldest first in :attr:`Snapshot.recent`)."""

    id: int
    time: float
    status: str
    method: str
    n_inliers: int | None
    inlier_rmse_m: float | None
    scale: float | None


@dataclass(frozen=True)
class Snapshot:
    """Everything the dashboard and ``status`` show, read in one transaction at ``now``."""

    path: str
    now: float
    agent: AgentInfo
    cameras: tuple[CameraRow, ...]
    alarms: tuple[Alarm, ...]
    #: camera name -> its last registrations, oldest first.
    recent: dict[str, tuple[RegistrationPoint, ...]]
    registrations_total: int = 0
    clouds_total: int = 0
    #: Elements of the as-planned IFC per status as the daemon last judged them (None: no judged element).
    progress: dict[str, int] | None = None
    #: Of those, the elements stored with each reason (temporary work in their place: ``hollow``, ``enclosed``, ``low
    #: top``; every reason named); None with ``progress``.
    progress_reasons: dict[str, int] | None = None

    @property
    def active_alarms(self) -> tuple[Alarm, ...]:
        return tuple(a for a in self.alarms if a.active)

    def camera(self, name: str) -> CameraRow | None:
        return next((c for c in self.cameras if c.name == name), None)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready, as ``edgeagent status --json`` prints it and ``/api/stats`` serves it: ``running``,
        ``agent``, ``cameras`` (one object per camera), ``active_alarms``, totals and ``progress`` (the plan's elements
        per status, null without a judged plan) with ``progress_reasons`` (of those, how many are not built with
        each reason: temporary work in their place; null with ``progress``). Times are UNIX
        seconds, ages seconds, distances metres."""
        return {
            "database": self.path,
            "now": self.now,
            "running": self.agent.running,
            "store_failing_since": self.agent.store_failing_since,
            "agent": asdict(self.agent),
            "cameras": [asdict(c) for c in self.cameras],
            "active_alarms": [asdict(a) for a in self.active_alarms],
            "registrations_total": self.registrations_total,
            "clouds_total": self.clouds_total,
            "progress": None if self.progress is None else dict(self.progress),
            "progress_reasons": None if self.progress_reasons is None else dict(self.progress_reasons),
        }


@dataclass(frozen=True)
class MetricSeries:
    """One camera's registration metrics over a time window, for the dashboard's plots.

    The window ``[since, until]`` (UNIX s) is cut into buckets of ``bucket_s`` seconds; each non-empty
    bucket gives one point at the time of its newest registration (``time``). Per point: ``rmse_m`` the
    largest inlier RMSE (m) and ``inliers`` the smallest inlier count of the bucket's registrations (the
    worst, so that a threshold crossing is never averaged away); ``drift_m`` / ``drift_deg`` the pose
    drift of the bucket's newest ok registration from the camera's baseline (site frame, by the mount's
    rule, as the camera table shows it; None without an ok registration or, for ``drift_deg``, for
    mounts whose rotation does not count); ``n`` registrations and ``n_ok`` of them ok.
    """

    camera: str
    mount: str
    since: float
    until: float
    bucket_s: float
    time: tuple[float, ...]
    n: tuple[int, ...]
    n_ok: tuple[int, ...]
    rmse_m: tuple[float | None, ...]
    inliers: tuple[int | None, ...]
    drift_m: tuple[float | None, ...]
    drift_deg: tuple[float | None, ...]


@dataclass(frozen=True)
class Thumbnail:
    """A camera's last processed frame as a small JPEG (the ``thumbnails`` table, one row per camera).

    ``points`` are pixel positions (x right, y down, in the thumbnail's ``width`` x ``height``) of the
    registration's points projected into the frame by its pose (for pnp: the tie points it matched),
    or None when the registration had none or no known focal length.
    """

    camera: str
    registration_id: int | None
    time: float
    status: str
    width: int
    height: int
    jpeg: bytes
    points: tuple[tuple[float, float], ...] | None


@dataclass(frozen=True)
class SiteChangeRow:
    """A row of ``site_changes``: one change region of the live site model (``kind`` added or removed), its
    volume (m^3), bounding box (site frame, m), the cameras that saw it, its first/last seen times, when the
    daemon first found it (``detected``) and when its ``site_changed`` event was queued (``notified``)."""

    id: int
    kind: str
    voxels: int
    volume_m3: float
    bbox_min: tuple[float, float, float]
    bbox_max: tuple[float, float, float]
    cameras: tuple[str, ...]
    first_seen: float | None
    last_seen: float | None
    detected: float
    updated: float
    active: bool
    notified: float | None


@dataclass(frozen=True)
class ProgressElementRow:
    """A row of ``progress_elements``: one element of the as-planned IFC as the daemon last judged it against
    the site model: its confirmed ``status``, the evidence of the last judgement (fractions, cameras, times),
    when its status last changed (``changed_at``, None: as first judged) and from what (``previous_status``),
    and a differing status not yet confirmed (``pending_status``, said ``pending_count`` judgements in a row), and
    the ``reason`` of a not-built status whose surface something else occupies."""

    global_id: str
    ifc_class: str
    name: str
    storey: str
    status: str
    observed_fraction: float | None
    seen_fraction: float
    cameras: tuple[str, ...]
    first_seen: float | None
    last_seen: float | None
    first_judged: float
    judged_at: float
    changed_at: float | None
    previous_status: str | None
    pending_status: str | None
    pending_count: int
    #: Why the stored status is ``not built`` though the element's surface is occupied (temporary work in its place:
    #: ``hollow``, ``enclosed``, ``low top``; docs/progress.md), from the last judgement that agreed with it; None.
    reason: str | None = None

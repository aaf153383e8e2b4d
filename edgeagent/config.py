"""Typed, frozen configuration loaded from TOML.

Every section is a frozen dataclass; :func:`load_config` walks the TOML tree against those dataclasses,
rejects unknown keys and collects *every* problem with its key path (``cameras[1].mount``), the value
found and what was expected. Camera URLs keep their password, but ``repr``/``str`` and every message show
it masked.

Units: metres and seconds unless a key's name says otherwise; coordinates are in the site frame
(metres, z up) of the reference bundle.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import logging
import math
import os
import stat
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from edgeagent.errors import ConfigError
from edgeagent.redact import has_secret, mask_url, redact

__all__ = [
    "Config",
    "SiteConfig",
    "LoggingConfig",
    "PointmapConfig",
    "RetrievalConfig",
    "RegistrationConfig",
    "CaptureConfig",
    "StorageConfig",
    "AlarmsConfig",
    "CameraConfig",
    "NotifyConfig",
    "HttpConfig",
    "ExportConfig",
    "SiteModelConfig",
    "ProgressConfig",
    "NOTIFY_SCHEMES",
    "load_config",
    "parse_config",
    "config_problems",
    "RANGES",
    "URL_SCHEMES",
]

log = logging.getLogger(__name__)

Mount = Literal["fixed", "ptz", "crane"]


@dataclass(frozen=True)
class SiteConfig:
    """[site]: where the site's reference and state live."""

    name: str = "site"
    #: Folder for the database, caches and exports (systemd's StateDirectory).
    state_dir: str = "/var/lib/edgeagent"
    #: Path of the reference bundle made by ``edgeagent survey build`` (empty: none yet).
    reference: str = ""
    #: Area of interest in the site frame, ``[xmin, ymin, xmax, ymax]`` in metres; empty = no crop.
    aoi: tuple[float, ...] = ()


@dataclass(frozen=True)
class LoggingConfig:
    """[logging]"""

    level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"


@dataclass(frozen=True)
class PointmapConfig:
    """[pointmap]: the pointmap network used by 2dfm-ransac."""

    #: Path of a ``pointmap/1`` ONNX file, ``simulated`` (synthetic site only), ``none``, or a model on a
    #: Triton / KServe v2 server: ``grpc://HOST:8001/MODEL`` or ``http://HOST:8000/MODEL`` (``grpcs://``,
    #: ``https://`` for TLS; optionally ``/versions/N``; HTTP basic auth as ``user:password@`` in the URL,
    #: masked everywhere). See docs/pointmap.md "A pointmap server".
    model: str = "none"
    #: Simulator output folder; required when ``model = "simulated"``.
    sim_dir: str = ""
    #: ONNX Runtime execution providers in order of preference; unavailable ones are skipped.
    providers: tuple[str, ...] = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")
    #: ONNX Runtime intra-op threads (0 = ONNX Runtime's default).
    intra_op_threads: int = 0
    #: Run both orders (frame, survey) and (survey, frame) and keep the more confident, as upstream does.
    symmetric: bool = False
    #: A server model: each request's deadline (s, connecting and waiting for a free slot included), the
    #: requests in flight at once over all cameras (a camera finding every slot taken waits at most its
    #: own deadline), and how long the server may be away before the ``pointmap_unavailable`` alarm.
    timeout_s: float = 5.0
    max_in_flight: int = 4
    unavailable_alarm_s: float = 60.0
    #: A server model: TLS on (also implied by ``grpcs://`` / ``https://``), a CA bundle to verify the
    #: server with (empty: the system's), and a bearer token sent as ``Authorization: Bearer ...``.
    tls: bool = False
    ca_file: str = ""
    token: str = field(default="", repr=False)

    @property
    def masked_model(self) -> str:
        """``model`` with a URL's password masked (for logs, messages and the database)."""
        return mask_url(self.model) if "://" in self.model else self.model

    def __repr__(self) -> str:
        return (f"PointmapConfig(model={self.masked_model!r}, sim_dir={self.sim_dir!r}, providers={self.providers!r}, "
                f"timeout_s={self.timeout_s!r}, max_in_flight={self.max_in_flight!r}, tls={self.tls!r}, "
                f"token={'***' if self.token else ''!r})")


@dataclass(frozen=True)
class RetrievalConfig:
    """[retrieval]: choosing the survey image for a frame."""

    #: Global descriptor: ``vlad`` (weights-free, trained on the survey) or an ONNX descriptor path.
    method: str = "vlad"
    #: Candidates kept by cosine similarity before geometric re-ranking.
    top_k: int = 3
    #: Re-rank the top-k by the number of matches with each survey image's tie points.
    rerank: bool = True
    #: Re-retrieve when the frame's similarity to the cached survey image falls below this fraction of
    #: the similarity it had when chosen.
    reretrieve_below: float = 0.85
    #: Also re-retrieve, and flag a view change (PTZ move, crane slew), when the frame's similarity to the
    #: frame the choice was made on falls below this value (0 disables).
    view_change_below: float = 0.85


#: pnp's RANSAC reprojection threshold (frame pixels at full resolution): its inliers lie within it, so
#: ``registration.max_reproj_rmse_px`` must stay below it (edgeagent.registration.pnp uses this value).
PNP_MAX_ERROR_PX = 6.0


@dataclass(frozen=True)
class RegistrationConfig:
    """[registration]: frame -> site frame."""

    method: Literal["2dfm-ransac", "pnp"] = "pnp"
    #: 2dfm-ransac when its pointmap server is away (refused, timeout, 5xx, model unloaded): ``pnp``
    #: registers the frame with pnp instead (stored as pnp, the reason in its extras); ``skip`` stores it
    #: as failed with the reason.
    fallback: Literal["pnp", "skip"] = "pnp"
    #: Pointmap confidence threshold (paper §2.4.1 uses 10 for DUSt3R's 1 + exp(x) confidence).
    conf_threshold: float = 3.0
    #: Survey pixel -> tie-point keypoint lookup radius, in original survey-image pixels.
    tie_radius_px: float = 4.0
    #: RANSAC inlier distance in the site frame, metres.
    ransac_threshold_m: float = 0.3
    #: 2dfm-ransac: the inlier distance grows with the pair's distance from the camera (a pointmap's error
    #: does): max(ransac_threshold_m, ransac_threshold_rel x range). 0 = the metre threshold alone.
    ransac_threshold_rel: float = 0.02
    ransac_max_iters: int = 2000
    ransac_confidence: float = 0.999
    seed: int = 0
    #: Acceptance thresholds: a result outside them is stored as ``rejected`` with the reason.
    min_inliers: int = 30
    min_inlier_ratio: float = 0.15
    max_inlier_rmse_m: float = 0.5
    #: 2dfm-ransac: its residual RMSE (over the pairs within 3x their RANSAC distance) may reach
    #: max(max_inlier_rmse_m, max_inlier_rmse_rel x the median range). Each must stay below 3x its
    #: RANSAC counterpart, or the check could never fail (refused at load).
    max_inlier_rmse_rel: float = 0.03
    max_scale_spread: float = 0.5
    #: pnp: the inliers' reprojection RMSE (frame px) may reach this; below the 6 px RANSAC threshold (the
    #: inliers lie within it: at or above it the check could never fail; refused at load).
    max_reproj_rmse_px: float = 3.0
    #: pnp against the camera's own recent accepted frames (``history_frames`` of them, at least 3): the
    #: focal may differ from their median by this fraction (not for ``ptz`` mounts, which zoom); a
    #: ``fixed`` mount's centre may move this far (m) and turn this much (deg) from its recent poses
    #: (docs/registration.md "pnp's checks").
    max_focal_change_rel: float = 0.1
    max_pose_jump_m: float = 0.5
    max_pose_jump_deg: float = 2.0
    history_frames: int = 10
    #: Output cloud: voxel size (m) and a bound on its point count.
    voxel_m: float = 0.05
    max_points: int = 200_000
    #: A frame's points beyond site.aoi kept with its cloud (at most this many, downsampled as the cloud) as
    #: depth for the site model's free-space test only: a thing near the AOI's edge is seen gone against the
    #: background behind it (docs/sitemodel.md "Seen through"); never geometry, never exported. 0: none kept.
    sight_max_points: int = 50_000
    #: 2dfm-ransac's cloud: ``depth`` keeps a confident pixel only where its range agrees with its 5x5
    #: neighbourhood within ``cloud_filter_sigmas`` robust deviations of the map's own noise (drops flying
    #: pixels and isolated gross outliers that the confidence passed); ``none`` trusts the confidence alone.
    cloud_filter: Literal["none", "depth"] = "depth"
    cloud_filter_sigmas: float = 4.0
    #: 2dfm-ransac's pose: ``pnp`` also runs pnp (SIFT against the survey images' keypoints) and, when its
    #: pose agrees with the Sim3's (camera within ``refine_max_shift_rel`` of the median range, 5 deg),
    #: places the pointmap's depths along pnp's rays (the pairs carry the survey view's network error,
    #: pnp's features do not: docs/registration.md); ``none`` keeps the Sim3 (the paper's method).
    pose_refine: Literal["none", "pnp"] = "pnp"
    refine_max_shift_rel: float = 0.1
    #: Also run pnp and record how far the two poses disagree (2dfm-ransac only).
    cross_check: bool = False
    #: Dense cloud for pnp registrations: ``mvs`` (plane-sweep stereo of the frame against other
    #: cameras' recent frames, the camera's own frames at other poses and the survey images) or ``none``
    #: (pnp's sparse cloud). 2dfm-ransac clouds are dense already. See docs/densify.md.
    densify: Literal["none", "mvs"] = "mvs"
    #: Stereo resolution (long side of the frame, px), depth planes parallel to the image and
    #: horizontal in the site (0 = none), source views per frame. Time grows with all four
    #: (docs/densify.md has the measured trade-off).
    densify_long_side: int = 640
    densify_planes: int = 64
    densify_horizontal_planes: int = 48
    densify_sources: int = 4
    #: NCC window (px, odd) and the NCC a source must reach to count as agreeing.
    densify_window: int = 7
    densify_min_ncc: float = 0.6
    #: Edge fattening (docs/densify.md "Edges"): depths within this many pixels of an occluding edge or of a
    #: region without a depth are judged by ``densify_edge_rule``: ``colour`` drops those whose colour is the
    #: far side's (the background that took the foreground's depth), ``drop`` all of them; 0: none judged.
    densify_edge_band_px: int = 3
    densify_edge_rule: Literal["colour", "drop"] = "colour"
    #: What a depth the rule keeps in that band counts for in the site model (0-1 of an interior point's
    #: evidence; docs/sitemodel.md "Evidence of a rim"): the band holds the rims, and the fattening colour missed;
    #: a voxel only such depths reach counts once a second camera reaches it too. 1: as any depth.
    densify_edge_weight: float = 0.25
    #: Frames kept per camera as sources for later frames, and how long they stay valid (s).
    densify_keep_per_camera: int = 3
    densify_max_age_s: float = 600.0
    #: Least seconds between two dense clouds of one camera (0: as often as the dense queue gets to it).
    #: The daemon densifies on its own lower-priority thread, one frame per camera pending at most.
    densify_min_interval_s: float = 0.0
    #: An unchanged view (same thumbnail, camera in the same place) gets no new dense cloud until its last
    #: one is this old (s), so slow changes too small for the thumbnail still reach the site model.
    densify_refresh_s: float = 30.0
    #: pnp's self-calibration of each camera (docs/registration.md "Self-calibration"): its focal length and
    #: radial distortion (k1, k2) fitted over this many of its accepted frames, fitted again over as many
    #: more registered on the first fit, and used from then on (re-estimated when frames stop fitting);
    #: 0 = off (a focal length per frame, no distortion). At least 2.
    self_calibration_frames: int = 8
    #: The self-calibration's principal point: ``centre`` (held at the image centre), ``fit`` (estimated
    #: with the focal and distortion) or ``auto`` (estimated, and kept only where its offset from the centre
    #: stands out of the fit's uncertainty: a camera that sees one view cannot tell it from a turn of its
    #: pose; docs/registration.md "Self-calibration").
    self_calibration_principal_point: Literal["centre", "fit", "auto"] = "auto"
    #: pnp: the frame's grey image before SIFT: ``none``; ``clahe`` (contrast-limited adaptive histogram
    #: equalisation, OpenCV's defaults) on every frame; ``auto`` equalises only a frame too flat for SIFT as
    #: it is (fog, haze: docs/registration.md "Frame-quality gate"), and the gate judges what SIFT sees.
    contrast: Literal["none", "clahe", "auto"] = "auto"
    #: pnp on a self-calibrated camera: pool the 2D-3D pairs of this many of the camera's keyframes (its own
    #: accepted frames, docs/registration.md "Keyframes") nearest its last pose; 0 = off.
    keyframes: int = 2
    #: Threads that run camera ticks (retrieval, registration, store); 0 = one per CPU, at most one per
    #: camera. Fewer workers than cameras serve the cameras in turn (docs/daemon.md "Scheduling").
    workers: int = 0


@dataclass(frozen=True)
class CaptureConfig:
    """[capture]: RTSP readers."""

    transport: Literal["tcp", "udp"] = "tcp"
    open_timeout_s: float = 10.0
    read_timeout_s: float = 10.0
    #: Reconnect backoff: first wait, cap, both seconds (jitter is added).
    backoff_initial_s: float = 1.0
    backoff_max_s: float = 60.0


@dataclass(frozen=True)
class StorageConfig:
    """[storage]: the SQLite database."""

    #: Database path; empty = ``<state_dir>/edgeagent.db``.
    database: str = ""
    #: Newest clouds kept per camera.
    keep_clouds: int = 20
    #: Days of registration metrics kept.
    keep_days: float = 30.0
    #: Retention job period, seconds.
    retention_interval_s: float = 300.0
    #: Notification events kept for sinks that are down (oldest dropped first, and counted).
    outbox_max_events: int = 10_000


@dataclass(frozen=True)
class AlarmsConfig:
    """[alarms]: drift and health alarms, with hysteresis."""

    #: Raise after this many consecutive bad observations, clear after as many good ones.
    raise_after: int = 3
    clear_after: int = 3
    #: Seconds without a frame before ``stream_down``.
    stream_down_s: float = 30.0
    #: Consecutive identical frames before ``stream_frozen``.
    frozen_frames: int = 5
    #: ``quality_degraded`` / ``scale_unstable`` warn before registration rejects: a frame is degraded when
    #: its inlier RMSE or scale spread passes this fraction of ``registration.max_inlier_rmse_m`` /
    #: ``max_scale_spread``, or its inlier ratio falls below ``registration.min_inlier_ratio`` divided by
    #: it. One threshold per quantity, in [registration]; this says how early to warn. In (0, 1].
    quality_margin: float = 0.6
    #: scale_unstable also when a frame's scale differs from the median of the camera's recent ok scales
    #: by more than this fraction (2dfm-ransac only; pnp has no scale).
    max_scale_change: float = 0.2
    #: Camera-centre and orientation change from the camera's baseline that counts as drift.
    drift_m: float = 0.5
    drift_deg: float = 2.0
    #: The baseline pose is the mean of a camera's first this many ok registrations (kept in the database).
    baseline_registrations: int = 3


@dataclass(frozen=True)
class CameraConfig:
    """[[cameras]]: one camera."""

    name: str
    #: Stream URL (``rtsp://user:password@host/path``), or a video file for tests and replays.
    url: str = field(repr=False)
    mount: Mount = "fixed"
    interval_s: float = 10.0
    enabled: bool = True
    #: Crane mounts: the mast axis position ``[x, y]`` in the site frame (m) and the camera's radius
    #: from it (m); only deviation from that slewing circle counts as drift.
    mast_xy: tuple[float, ...] = ()
    jib_radius_m: float = 0.0

    @property
    def masked_url(self) -> str:
        """The URL with its password replaced by ``***``."""
        return mask_url(self.url)

    def __repr__(self) -> str:
        return (
            f"CameraConfig(name={self.name!r}, url={self.masked_url!r}, mount={self.mount!r}, "
            f"interval_s={self.interval_s!r}, enabled={self.enabled!r})"
        )

    __str__ = __repr__


@dataclass(frozen=True)
class NotifyConfig:
    """[[notify]]: one notification sink (docs/alarms.md "Notifications")."""

    kind: Literal["mqtt", "webhook", "apprise"]
    #: ``mqtt://user:password@host:1883``, ``mqtts://...`` (TLS) or ``https://...`` (webhook).
    url: str = field(repr=False)
    #: What logs, metrics, the database and ``doctor`` call this sink (letters, digits, ``-_.``, at most
    #: :data:`MAX_NAME_LEN`); empty: ``kind:<the URL with every secret masked>``.
    name: str = ""
    #: MQTT topics: ``<topic_prefix>/<site>/availability``, ``.../<camera>/state``, ``.../events``. MQTT's rules:
    #: no ``$`` first (broker-internal topics), no ``+``/``#`` wildcards, no NUL, at most
    #: :data:`MAX_TOPIC_PREFIX_LEN` characters.
    topic_prefix: str = "edgeagent"
    #: Webhook: HMAC-SHA256 key (its UTF-8 bytes as written) of the ``X-Edgeagent-Signature`` header over
    #: ``"<X-Edgeagent-Timestamp>." + body`` (empty: unsigned).
    secret: str = field(default="", repr=False)
    #: Events of alarms below this severity are not sent to this sink.
    min_severity: Literal["info", "warning", "critical"] = "warning"
    #: Seconds one delivery may take (connect, publish acknowledged, HTTP reply).
    timeout_s: float = 10.0
    #: Retry backoff after a failed delivery: first wait, cap (s); it doubles in between.
    backoff_initial_s: float = 1.0
    backoff_max_s: float = 300.0
    #: TLS (mqtts, https): CA bundle file (empty: the system's).
    ca_file: str = ""
    #: MQTT: seconds between the retained per-camera stats (``<topic_prefix>/<site>/<camera>/stats``: drift,
    #: RMSE, fps, last registration, points); 0 = none.
    stats_interval_s: float = 60.0
    #: MQTT: publish Home Assistant MQTT discovery configs (retained, under ``discovery_prefix``): a problem
    #: binary sensor and drift sensors per camera, tied to the availability topic.
    homeassistant: bool = False
    discovery_prefix: str = "homeassistant"

    @property
    def masked_url(self) -> str:
        """The URL with its password replaced by ``***``."""
        return mask_url(self.url)

    def __repr__(self) -> str:
        return (f"NotifyConfig(kind={self.kind!r}, name={self.name!r}, url={self.masked_url!r}, "
                f"min_severity={self.min_severity!r})")

    __str__ = __repr__


@dataclass(frozen=True)
class HttpConfig:
    """[http]: the read-only metrics endpoint (``/metrics``, ``/api/stats``)."""

    #: ``host:port`` to listen on (IPv6 as ``[::1]:9108``); ``""`` turns it off.
    listen: str = "127.0.0.1:9108"
    #: A ``listen`` address other than loopback (``0.0.0.0``, a LAN address) is refused unless this is true
    #: (then the daemon logs a WARNING at start): anyone who reaches it reads the site's metrics.
    allow_remote: bool = False


@dataclass(frozen=True)
class ExportConfig:
    """[export]: ``edgeagent export`` and the dashboard's ``e``."""

    #: A camera whose newest cloud is older than this (seconds) is stale; 0 = no limit (``--max-age``).
    max_age_s: float = 3600.0
    #: What a stale camera's cloud does: ``skip`` it or ``include`` it (a warning names it either way).
    stale: Literal["skip", "include"] = "skip"
    #: The dashboard's ``e`` writes this format.
    format: Literal["ply", "las", "laz"] = "ply"


@dataclass(frozen=True)
class SiteModelConfig:
    """[sitemodel]: the live site model (docs/sitemodel.md), fused by the daemon from accepted clouds."""

    #: Fuse every accepted cloud into the site model and save it in the database (needs site.aoi).
    enabled: bool = False
    #: Voxel edge (m) and the heights (m, site frame) the model covers over site.aoi.
    voxel_m: float = 0.25
    z_min: float = -1.0
    z_max: float = 20.0
    #: Seconds between saves of the model to the database (and one at stop); each save also refreshes its change
    #: regions against the survey (the dashboard's Changes pane).
    save_every_s: float = 300.0
    #: A change region of at least this volume (m^3) queues one ``site_changed`` event for the [[notify]] sinks
    #: (once per region); 0: no such events.
    notify_min_m3: float = 0.0
    #: The time constant of "permanent" (s): an added voxel's hits must span this long, a removed one must
    #: have stood this long (a parked vehicle, a load set down for an hour, a passing worker are not site
    #: changes); 0: off. docs/sitemodel.md "Moving and parked things".
    min_persist_s: float = 3600.0
    #: An added voxel occupied in less than this share of the frames that saw it (hits over hits plus frames
    #: that saw through it, since it first held something) is transient, not built: a walking line, a lane;
    #: 0: off. docs/sitemodel.md "Moving and parked things".
    min_occupied_share: float = 0.5


@dataclass(frozen=True)
class ProgressConfig:
    """[progress]: ``edgeagent progress``, the as-planned IFC against the site model (docs/progress.md)."""

    #: The as-planned IFC file (``--ifc`` overrides it; empty: none).
    ifc: str = ""
    #: A ``GlobalId,planned_date`` CSV of plan dates, over the IFC's own 4D schedule per element
    #: (``--schedule`` overrides it; empty: the IFC's only). docs/progress.md "Plan dates".
    schedule: str = ""
    #: IFC project coordinates (m) -> site frame (m): a 4x4 matrix, 16 numbers row-major; empty: the file's
    #: IfcMapConversion, which must then map to the site frame itself ("EDGEAGENT:SITE").
    ifc_to_site: tuple[float, ...] = ()
    #: The daemon judges the plan after a site-model save at most every this many seconds (needs ``ifc`` and
    #: ``[sitemodel] enabled``); 0: no live judging (docs/progress.md "Live judging").
    interval_s: float = 300.0
    #: A status judged differently replaces the stored one only after this many judgements in a row agree.
    confirm: int = 2
    #: A confirmed status change queues a ``progress_changed`` event (info) for the [[notify]] sinks.
    notify: bool = True


@dataclass(frozen=True)
class Config:
    """The whole configuration file."""

    site: SiteConfig = field(default_factory=SiteConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
    pointmap: PointmapConfig = field(default_factory=PointmapConfig)
    retrieval: RetrievalConfig = field(default_factory=RetrievalConfig)
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)
    capture: CaptureConfig = field(default_factory=CaptureConfig)
    storage: StorageConfig = field(default_factory=StorageConfig)
    alarms: AlarmsConfig = field(default_factory=AlarmsConfig)
    cameras: tuple[CameraConfig, ...] = ()
    notify: tuple[NotifyConfig, ...] = ()
    http: HttpConfig = field(default_factory=HttpConfig)
    export: ExportConfig = field(default_factory=ExportConfig)
    sitemodel: SiteModelConfig = field(default_factory=SiteModelConfig)
    progress: ProgressConfig = field(default_factory=ProgressConfig)
    #: The file this was read from (not a TOML key).
    source: str = field(default="", compare=False)

    @property
    def state_path(self) -> Path:
        return Path(self.site.state_dir)

    @property
    def database_path(self) -> Path:
        return Path(self.storage.database) if self.storage.database else self.state_path / "edgeagent.db"


# --------------------------------------------------------------------------------------------- parsing


def _describe(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin is tuple:
        return f"a list of {_describe(typing.get_args(tp)[0])}"
    if tp is bool:
        return "true or false"
    if tp is int:
        return "an integer"
    if tp is float:
        return "a number"
    if tp is str:
        return "a string"
    if dataclasses.is_dataclass(tp):
        return "a table"
    return str(tp)


def _show(value: Any) -> str:
    return redact(repr(value))


def _convert(tp: Any, value: Any, path: str, problems: list[str]) -> Any:
    origin = typing.get_origin(tp)
    if origin is Literal:
        if value in typing.get_args(tp):
            return value
    elif origin is tuple:
        item_tp = typing.get_args(tp)[0]
        if isinstance(value, list):
            items = (_convert(item_tp, v, f"{path}[{i}]", problems) for i, v in enumerate(value))
            return tuple(item for item in items if item is not None)  # bad items are already reported
    elif origin in (typing.Union, types.UnionType):
        raise TypeError(f"unsupported config type {tp}")
    elif dataclasses.is_dataclass(tp):
        if isinstance(value, dict):
            return _build(tp, value, path, problems)
    elif tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
    elif tp is str:
        if isinstance(value, str):
            return value
    problems.append(f"{path}: expected {_describe(tp)}, got {_show(value)}")
    return None


def _build(cls: type, table: dict[str, Any], prefix: str, problems: list[str]) -> Any:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name != "source"}
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        path = f"{prefix}.{key}" if prefix else key
        if key not in fields:
            known = ", ".join(sorted(fields))
            problems.append(f"{path}: unknown key (known keys here: {known})")
            continue
        converted = _convert(hints[key], value, path, problems)
        if converted is not None:
            kwargs[key] = converted
    for name, f in fields.items():
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING and name not in kwargs:
            if name not in table:
                path = f"{prefix}.{name}" if prefix else name
                problems.append(f"{path}: required key is missing")
            if hints[name] is str:
                kwargs[name] = _UNSET  # reported above; the table's other keys are still checked
    try:
        return cls(**kwargs)
    except TypeError:
        return None  # a required key was missing: already reported


#: Every numeric key's allowed range: ``(low, high, low_inclusive)``, high always inclusive; a key
#: missing here fails ``tests/foundation/test_config.py``. Ranges are what the code can run with (and a
#: sane site would use), so a value that validates never fails later (``inf`` overflowing a timer, a
#: negative count disabling an alarm). Units as in the key's name.
RANGES: dict[str, tuple[float, float, bool]] = {
    "pointmap.intra_op_threads": (0, 256, True),
    "pointmap.timeout_s": (0.0, 3600.0, False),
    "pointmap.max_in_flight": (1, 1024, True),
    "pointmap.unavailable_alarm_s": (0.0, 86400.0, True),
    "retrieval.top_k": (1, 100, True),
    "retrieval.reretrieve_below": (0.0, 1.0, False),
    "retrieval.view_change_below": (0.0, 1.0, True),
    "registration.conf_threshold": (1.0, 1e6, True),
    "registration.tie_radius_px": (0.0, 100.0, False),
    "registration.ransac_threshold_m": (0.0, 100.0, False),
    "registration.ransac_threshold_rel": (0.0, 1.0, True),
    "registration.ransac_max_iters": (1, 10_000_000, True),
    "registration.ransac_confidence": (0.0, 0.999999, False),
    "registration.seed": (0, 2**32 - 1, True),
    "registration.min_inliers": (3, 10_000_000, True),
    "registration.min_inlier_ratio": (0.0, 1.0, True),
    "registration.max_inlier_rmse_m": (0.0, 100.0, False),
    "registration.max_inlier_rmse_rel": (0.0, 1.0, True),
    "registration.max_scale_spread": (0.0, 10.0, False),
    "registration.max_reproj_rmse_px": (0.0, 100.0, False),
    "registration.max_focal_change_rel": (0.0, 10.0, False),
    "registration.max_pose_jump_m": (0.0, 1000.0, False),
    "registration.max_pose_jump_deg": (0.0, 180.0, False),
    "registration.history_frames": (3, 10_000, True),
    "registration.voxel_m": (0.0, 10.0, False),
    "registration.max_points": (1, 100_000_000, True),
    "registration.sight_max_points": (0, 100_000_000, True),
    "registration.cloud_filter_sigmas": (0.5, 100.0, True),
    "registration.refine_max_shift_rel": (0.0, 10.0, False),
    "registration.densify_long_side": (64, 8192, True),
    "registration.densify_planes": (8, 1024, True),
    "registration.densify_horizontal_planes": (0, 1024, True),
    "registration.densify_sources": (2, 16, True),
    "registration.densify_window": (3, 31, True),
    "registration.densify_min_ncc": (-1.0, 1.0, False),
    "registration.densify_edge_band_px": (0, 15, True),
    "registration.densify_edge_weight": (0.0, 1.0, True),
    "registration.densify_keep_per_camera": (1, 100, True),
    "registration.densify_max_age_s": (1.0, 86400.0 * 30, True),
    "registration.densify_min_interval_s": (0.0, 86400.0, True),
    "registration.densify_refresh_s": (0.0, 86400.0, True),
    "registration.workers": (0, 256, True),
    "registration.self_calibration_frames": (0, 10_000, True),
    "registration.keyframes": (0, 64, True),
    "capture.open_timeout_s": (0.0, 3600.0, False),
    "capture.read_timeout_s": (0.0, 3600.0, False),
    "capture.backoff_initial_s": (0.0, 3600.0, False),
    "capture.backoff_max_s": (0.0, 86400.0, False),
    "storage.keep_clouds": (1, 1_000_000, True),
    "storage.keep_days": (0.0, 36500.0, False),
    "storage.retention_interval_s": (1.0, 86400.0, True),
    "storage.outbox_max_events": (1, 10_000_000, True),
    "alarms.raise_after": (1, 1000, True),
    "alarms.clear_after": (1, 1000, True),
    "alarms.stream_down_s": (0.0, 86400.0, False),
    "alarms.frozen_frames": (1, 1_000_000, True),
    "alarms.quality_margin": (0.0, 1.0, False),
    "alarms.max_scale_change": (0.0, 10.0, False),
    "alarms.drift_m": (0.0, 1000.0, False),
    "alarms.drift_deg": (0.0, 180.0, False),
    "alarms.baseline_registrations": (1, 1000, True),
    "cameras.interval_s": (0.1, 86400.0, True),
    "cameras.jib_radius_m": (0.0, 1000.0, True),
    "notify.timeout_s": (0.0, 600.0, False),
    "notify.backoff_initial_s": (0.0, 3600.0, False),
    "notify.backoff_max_s": (0.0, 86400.0, False),
    "notify.stats_interval_s": (0.0, 86400.0, True),
    "export.max_age_s": (0.0, 86400.0 * 365, True),
    "sitemodel.voxel_m": (0.01, 10.0, True),
    "sitemodel.z_min": (-1000.0, 1000.0, True),
    "sitemodel.z_max": (-1000.0, 1000.0, True),
    "sitemodel.save_every_s": (1.0, 86400.0, True),
    "sitemodel.notify_min_m3": (0.0, 1e6, True),
    "sitemodel.min_persist_s": (0.0, 86400.0 * 30, True),
    "sitemodel.min_occupied_share": (0.0, 1.0, True),
    "progress.interval_s": (0.0, 86400.0 * 7, True),
    "progress.confirm": (1, 1000, True),
}
#: Coordinates: any finite number.
_FINITE_LISTS = ("site.aoi", "cameras.mast_xy")

#: Stream URL schemes a camera may use; a value without a scheme is a video file (tests, replays).
URL_SCHEMES = ("rtsp", "rtsps", "rtmp", "http", "https", "file")
#: URL schemes of each notification sink kind.
NOTIFY_SCHEMES = {"mqtt": ("mqtt", "mqtts"), "webhook": ("http", "https")}

#: Stands in for a required key that is missing or of the wrong type, so that the rest of its table
#: is still checked (every problem of a table is reported together); never part of a usable config.
_UNSET = "\x00unset\x00"


def _in_range(path: str, key: str, value: float, problems: list[str]) -> None:
    low, high, low_inclusive = RANGES[key]
    if isinstance(value, float) and not math.isfinite(value):
        problems.append(f"{path}: expected a finite number, got {value!r}")
        return
    ok = (low <= value if low_inclusive else low < value) and value <= high
    if not ok:
        lo = "[" if low_inclusive else "("
        problems.append(f"{path}: expected a number in {lo}{low:g}, {high:g}], got {value!r}")


#: ``pointmap.model`` URL schemes of a server model -> (protocol, TLS).
POINTMAP_SCHEMES: dict[str, tuple[str, bool]] = {
    "grpc": ("grpc", False), "grpcs": ("grpc", True), "http": ("http", False), "https": ("http", True),
}


def server_url_problem(url: str) -> str | None:
    """Why ``url`` is not a pointmap server model URL (``pointmap.model``), or None (pure: the config check
    and :func:`edgeagent.pointmap.remote.parse_server_url` use it)."""
    from urllib.parse import urlsplit

    try:
        parts = urlsplit(url.strip())
        port = parts.port
    except ValueError as exc:
        return f"not a valid URL ({redact(str(exc))})"
    if parts.scheme.lower() not in POINTMAP_SCHEMES:
        return f"unsupported scheme {parts.scheme!r} (expected one of {', '.join(s + '://' for s in POINTMAP_SCHEMES)})"
    if not parts.hostname:
        return "no host"
    if port == 0:
        return "port 0"
    segs = [s for s in parts.path.split("/") if s]
    if not segs:
        return "no model name (expected SCHEME://HOST:PORT/MODEL)"
    if len(segs) == 2 or len(segs) > 3 or (len(segs) == 3 and (segs[1] != "versions" or not segs[2].isdigit())):
        return "expected SCHEME://HOST:PORT/MODEL or SCHEME://HOST:PORT/MODEL/versions/N"
    if parts.query or parts.fragment:
        return "no query or fragment expected"
    return None


def _url_problem(url: str) -> str | None:
    """Why a camera URL cannot be streamed (scheme, host, port), or None. Passwords never shown."""
    from urllib.parse import urlsplit

    if "://" not in url:
        return None  # a video file
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as exc:
        return f"not a valid URL ({redact(str(exc))})"
    scheme = parts.scheme.lower()
    if scheme not in URL_SCHEMES:
        return f"unsupported scheme {scheme!r} (expected one of {', '.join(URL_SCHEMES)})"
    if scheme != "file" and not parts.hostname:
        return "no host"
    if port == 0:
        return "port 0"
    return None


def parse_listen(listen: str) -> tuple[str, int]:
    """``"127.0.0.1:9108"`` -> ``("127.0.0.1", 9108)``; ``"[::1]:9108"`` -> ``("::1", 9108)``."""
    host, sep, port = listen.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) < 65536:
        raise ConfigError(f"http.listen: expected 'host:port' (IPv6 as '[::1]:port'), got {listen!r}")
    if host.startswith("["):
        if not host.endswith("]"):
            raise ConfigError(f"http.listen: expected '[IPv6]:port', got {listen!r}")
        host = host[1:-1]
    elif ":" in host:
        raise ConfigError(f"http.listen: an IPv6 address needs brackets ('[{host}]:{port}'), got {listen!r}")
    return host, int(port)


def is_loopback_host(host: str) -> bool:
    """True for ``localhost`` and loopback addresses (``127.0.0.0/8``, ``::1``); False for ``0.0.0.0``,
    ``::`` (every interface) and any other name or address."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


#: Camera, sink and site names: at most this many characters (they become MQTT topic levels, metric labels
#: and database keys).
MAX_NAME_LEN = 64
#: ``[[notify]] topic_prefix``: at most this many characters (MQTT allows 65535 bytes per topic; a prefix
#: this long leaves room for the site and camera levels).
MAX_TOPIC_PREFIX_LEN = 128


def name_problem(name: str) -> str | None:
    """Why ``name`` cannot name a camera or sink (letters, digits, ``-_.``, 1 to :data:`MAX_NAME_LEN`), or None."""
    if not name or not all(ch.isalnum() or ch in "-_." for ch in name):
        return "expected letters, digits, '-', '_' or '.'"
    if len(name) > MAX_NAME_LEN:
        return f"expected at most {MAX_NAME_LEN} characters (it has {len(name)})"
    return None


def topic_prefix_problem(prefix: str) -> str | None:
    """Why ``prefix`` cannot start the MQTT topics (MQTT 3.1.1 4.7), or None."""
    if not prefix:
        return "expected a topic such as 'edgeagent'"
    if prefix.startswith("$"):
        return "expected a topic not starting with '$' (brokers keep $-topics such as $SYS for themselves and drop publishes to them)"
    if "+" in prefix or "#" in prefix:
        return "expected a topic without the wildcards '+' and '#'"
    if any(ord(ch) < 0x20 or ord(ch) == 0x7F for ch in prefix):
        return "expected a topic without NUL or other control characters"
    if len(prefix) > MAX_TOPIC_PREFIX_LEN:
        return f"expected at most {MAX_TOPIC_PREFIX_LEN} characters (it has {len(prefix)})"
    return None


#: The site model keeps two dense arrays over the voxels of its box over site.aoi (docs/sitemodel.md): its row
#: index (int32) and each voxel's first-crossed time (uint32, "known free"); a [sitemodel] whose box needs more
#: than this is refused at validation (the same largest box as when the index alone was limited to 512 MiB).
MAX_SITEMODEL_INDEX_BYTES = 1024 * 2**20
#: Bytes per voxel of those arrays.
SITEMODEL_INDEX_BYTES_PER_VOXEL = 8


def voxel_grid_shape(aoi: tuple[float, ...], z_min: float, z_max: float, voxel_m: float) -> tuple[float, tuple[int, int, int]]:
    """``(z0, (nx, ny, nz))`` of the site model's box over ``aoi`` = ``[xmin, ymin, xmax, ymax]`` and heights
    ``[z_min, z_max]`` (site frame, m) in voxels of ``voxel_m``: its lowest layer moved down by up to half a
    voxel so that z = 0 is the middle of a layer. Pure arithmetic: the config checks the box's memory with it
    before anything is allocated, and :class:`edgeagent.sitemodel.grid.Grid` is built from it."""
    x0, y0, x1, y1 = (float(v) for v in aoi)
    z0 = (math.floor(z_min / voxel_m + 0.5) - 0.5) * voxel_m
    nx, ny, nz = (max(1, math.ceil(round(span / voxel_m, 6))) for span in (x1 - x0, y1 - y0, z_max - z0))
    return float(z0), (nx, ny, nz)


def sitemodel_index_bytes(aoi: tuple[float, ...], z_min: float, z_max: float, voxel_m: float) -> int:
    """Bytes of the site model's dense voxel index over ``aoi`` (see :func:`voxel_grid_shape`)."""
    _, (nx, ny, nz) = voxel_grid_shape(aoi, z_min, z_max, voxel_m)
    return nx * ny * nz * SITEMODEL_INDEX_BYTES_PER_VOXEL


def _check_notify(cfg: Config, problems: list[str]) -> None:
    from urllib.parse import urlsplit

    labels: set[str] = set()
    for i, n in enumerate(cfg.notify):
        path = f"notify[{i}]"
        label = n.name or f"{n.kind}:{n.masked_url}"
        if label in labels:
            problems.append(f"{path}.name: two sinks are called {label!r}; give each a distinct [[notify]] name")
        labels.add(label)
        for name in ("timeout_s", "backoff_initial_s", "backoff_max_s", "stats_interval_s"):
            _in_range(f"{path}.{name}", f"notify.{name}", getattr(n, name), problems)
        if n.kind != "mqtt" and n.homeassistant:
            problems.append(f"{path}.homeassistant: Home Assistant discovery is MQTT's (kind is {n.kind!r})")
        if n.kind == "mqtt" and n.homeassistant and (why := topic_prefix_problem(n.discovery_prefix)) is not None:
            problems.append(f"{path}.discovery_prefix: {why}, got {n.discovery_prefix!r}")
        if n.kind == "apprise":
            problems.append(f"{path}.kind: 'apprise' is not supported by this edgeagent yet (use 'mqtt' or 'webhook')")
            continue
        if n.url == _UNSET or n.kind is None:
            continue
        try:
            parts = urlsplit(n.url)
            port = parts.port
        except ValueError as exc:
            problems.append(f"{path}.url: not a valid URL ({redact(str(exc))}): {n.masked_url}")
            continue
        schemes = NOTIFY_SCHEMES[n.kind]
        if parts.scheme.lower() not in schemes:
            problems.append(f"{path}.url: a {n.kind} sink needs a {' or '.join(s + '://' for s in schemes)} URL, got {n.masked_url!r}")
        elif not parts.hostname:
            problems.append(f"{path}.url: no host: {n.masked_url}")
        elif port == 0:
            problems.append(f"{path}.url: port 0: {n.masked_url}")
        if n.kind == "mqtt" and (why := topic_prefix_problem(n.topic_prefix)) is not None:
            problems.append(f"{path}.topic_prefix: {why}, got {n.topic_prefix!r}")
        if n.name and (why := name_problem(n.name)) is not None:
            problems.append(f"{path}.name: {why}, got {n.name!r}")
        if n.secret and n.kind != "webhook":
            problems.append(f"{path}.secret: only webhook sinks sign their requests (kind is {n.kind!r})")
        if n.backoff_max_s < n.backoff_initial_s:
            problems.append(f"{path}.backoff_max_s: expected at least backoff_initial_s ({n.backoff_initial_s:g}), got {n.backoff_max_s!r}")
    listen = cfg.http.listen
    if listen:
        try:
            host, port_num = parse_listen(listen)
        except ConfigError:
            host, port_num = "", 0
        if not host or not 0 < port_num < 65536:
            problems.append(f"http.listen: expected 'host:port' (e.g. '127.0.0.1:9108', '[::1]:9108') or '' (off), "
                            f"got {listen!r}")
        elif not is_loopback_host(host) and not cfg.http.allow_remote:
            problems.append(f"http.listen: {listen!r} is not a loopback address; set [http] allow_remote = true "
                            "to serve the metrics beyond this machine (behind a firewall)")


def _check_progress(pr: ProgressConfig, problems: list[str]) -> None:
    """[progress] ifc_to_site: empty, or an affine 4x4 (16 finite numbers, last row 0 0 0 1, invertible)."""
    m = pr.ifc_to_site
    if not m:
        return
    if len(m) != 16:
        problems.append(f"progress.ifc_to_site: expected 16 numbers (a 4x4 matrix, row-major) or [], got {len(m)}")
    elif not all(math.isfinite(v) for v in m):
        problems.append(f"progress.ifc_to_site: expected finite numbers, got {list(m)!r}")
    elif list(m[12:]) != [0.0, 0.0, 0.0, 1.0]:
        problems.append(f"progress.ifc_to_site: the last row must be 0, 0, 0, 1 (an affine map), got {list(m[12:])!r}")
    else:
        a = [m[0:3], m[4:7], m[8:11]]
        det = (a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
               + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]))
        if abs(det) < 1e-12:
            problems.append("progress.ifc_to_site: its upper 3x3 is singular (it maps the model onto a plane or a line)")


def _check_values(cfg: Config, problems: list[str]) -> None:
    _check_notify(cfg, problems)
    for section in ("pointmap", "retrieval", "registration", "capture", "storage", "alarms", "export", "sitemodel",
                    "progress"):
        table = getattr(cfg, section)
        for f in dataclasses.fields(table):
            key = f"{section}.{f.name}"
            if key in RANGES:
                _in_range(key, key, getattr(table, f.name), problems)
    for i, cam in enumerate(cfg.cameras):
        for name in ("interval_s", "jib_radius_m"):
            _in_range(f"cameras[{i}].{name}", f"cameras.{name}", getattr(cam, name), problems)
        for j, v in enumerate(cam.mast_xy):
            if not math.isfinite(v):
                problems.append(f"cameras[{i}].mast_xy[{j}]: expected a finite number, got {v!r}")
    for j, v in enumerate(cfg.site.aoi):
        if not math.isfinite(v):
            problems.append(f"site.aoi[{j}]: expected a finite number, got {v!r}")
    reg = cfg.registration
    # The residual RMSE is taken over the pairs within 3x their RANSAC distance, so it never exceeds 3x that
    # distance: a limit at or above it is a check that can never fail.
    if not reg.max_inlier_rmse_m < 3.0 * reg.ransac_threshold_m:
        problems.append(f"registration.max_inlier_rmse_m: expected less than 3 x registration.ransac_threshold_m "
                        f"({3.0 * reg.ransac_threshold_m:g}; the RMSE is over pairs within 3x that distance, so the "
                        f"check could never fail), got {reg.max_inlier_rmse_m!r}")
    if reg.max_inlier_rmse_rel > 0 and not reg.max_inlier_rmse_rel < 3.0 * reg.ransac_threshold_rel:
        problems.append(f"registration.max_inlier_rmse_rel: expected 0 or less than 3 x registration.ransac_threshold_rel "
                        f"({3.0 * reg.ransac_threshold_rel:g}; the check could never fail), got {reg.max_inlier_rmse_rel!r}")
    if cfg.registration.self_calibration_frames == 1:
        problems.append("registration.self_calibration_frames: expected 0 (off) or at least 2 frames (a fit shares "
                        "one set of intrinsics between frames), got 1")
    if not reg.max_reproj_rmse_px < PNP_MAX_ERROR_PX:
        problems.append(f"registration.max_reproj_rmse_px: expected less than pnp's RANSAC threshold ({PNP_MAX_ERROR_PX:g} px; "
                        f"the inliers lie within it, so the check could never fail), got {reg.max_reproj_rmse_px!r}")
    if cfg.registration.densify_window % 2 == 0:
        problems.append(f"registration.densify_window: expected an odd number of pixels, got {cfg.registration.densify_window!r}")
    if cfg.capture.backoff_max_s < cfg.capture.backoff_initial_s:
        problems.append(f"capture.backoff_max_s: expected at least capture.backoff_initial_s ({cfg.capture.backoff_initial_s:g}), got {cfg.capture.backoff_max_s!r}")

    _check_progress(cfg.progress, problems)
    if not cfg.sitemodel.z_max > cfg.sitemodel.z_min:
        problems.append(f"sitemodel.z_max: expected more than sitemodel.z_min ({cfg.sitemodel.z_min:g}), got {cfg.sitemodel.z_max!r}")
    if cfg.sitemodel.enabled and len(cfg.site.aoi) != 4:
        problems.append("sitemodel.enabled: the site model needs site.aoi = [xmin, ymin, xmax, ymax]")
    sm, aoi = cfg.sitemodel, cfg.site.aoi
    if (len(aoi) == 4 and all(map(math.isfinite, aoi)) and aoi[0] < aoi[2] and aoi[1] < aoi[3]
            and 0.01 <= sm.voxel_m <= 10.0 and math.isfinite(sm.z_min) and math.isfinite(sm.z_max) and sm.z_max > sm.z_min):
        need = sitemodel_index_bytes(aoi, sm.z_min, sm.z_max, sm.voxel_m)
        if need > MAX_SITEMODEL_INDEX_BYTES:
            # Checked whether or not the model is enabled: `edgeagent changes` builds one from the same keys.
            _, (nx, ny, nz) = voxel_grid_shape(aoi, sm.z_min, sm.z_max, sm.voxel_m)
            problems.append(f"sitemodel.voxel_m: {sm.voxel_m:g} m over site.aoi {list(aoi)!r} and z [{sm.z_min:g}, "
                            f"{sm.z_max:g}] is {nx} x {ny} x {nz} voxels, whose dense arrays need {need / 2**20:,.0f} MiB "
                            f"(limit {MAX_SITEMODEL_INDEX_BYTES / 2**20:.0f} MiB); use a larger voxel_m, a smaller "
                            "site.aoi or a lower sitemodel.z_max")
    if cfg.sitemodel.notify_min_m3 > 0 and not (cfg.sitemodel.enabled and any(n.min_severity == "info" for n in cfg.notify)):
        problems.append(f"sitemodel.notify_min_m3: {cfg.sitemodel.notify_min_m3:g} m3 needs sitemodel.enabled = true "
                        "and a [[notify]] sink with min_severity = \"info\" to deliver site_changed events (info); "
                        "or set it to 0")
    if cfg.site.aoi and (
        len(cfg.site.aoi) != 4 or cfg.site.aoi[0] >= cfg.site.aoi[2] or cfg.site.aoi[1] >= cfg.site.aoi[3]
    ):
        problems.append(f"site.aoi: expected [xmin, ymin, xmax, ymax] with xmin < xmax and ymin < ymax, got {list(cfg.site.aoi)!r}")
    if len(cfg.site.name) > MAX_TOPIC_PREFIX_LEN or any(ord(ch) < 0x20 for ch in cfg.site.name):
        problems.append(f"site.name: expected at most {MAX_TOPIC_PREFIX_LEN} characters and no control characters, "
                        f"got {cfg.site.name[:80]!r}{'...' if len(cfg.site.name) > 80 else ''}")
    if not cfg.site.state_dir:
        problems.append("site.state_dir: expected a folder path, got ''")
    pm = cfg.pointmap.model
    if pm == "simulated" and not cfg.pointmap.sim_dir:
        problems.append("pointmap.sim_dir: required when pointmap.model = 'simulated'")
    if "://" in pm:
        if (why := server_url_problem(pm)) is not None:
            problems.append(f"pointmap.model: {why}, got {cfg.pointmap.masked_model!r}")
    elif pm not in ("none", "simulated") and not pm.endswith(".onnx"):
        problems.append(f"pointmap.model: expected 'none', 'simulated', a path to a .onnx file or a server model "
                        f"(grpc://HOST:8001/MODEL, http://HOST:8000/MODEL), got {pm!r}")
    if cfg.pointmap.token and "://" not in pm:
        problems.append("pointmap.token: only a server model (grpc://, http://) sends a token")
    if cfg.registration.method == "2dfm-ransac" and pm == "none":
        problems.append("registration.method: '2dfm-ransac' needs a pointmap model (pointmap.model is 'none'); use 'pnp' or set pointmap.model")
    names: set[str] = set()
    for i, cam in enumerate(cfg.cameras):
        path = f"cameras[{i}]"
        if cam.name != _UNSET:
            if (why := name_problem(cam.name)) is not None:
                problems.append(f"{path}.name: {why}, got {cam.name!r}")
            if cam.name in names:
                problems.append(f"{path}.name: duplicate camera name {cam.name!r}")
            names.add(cam.name)
        if cam.url != _UNSET:
            if not cam.url:
                problems.append(f"{path}.url: expected a stream URL, got ''")
            elif (why := _url_problem(cam.url)) is not None:
                problems.append(f"{path}.url: {why}: {cam.masked_url}")
        if cam.mount == "crane":
            if len(cam.mast_xy) != 2:
                problems.append(f"{path}.mast_xy: crane mounts need the mast position [x, y], got {list(cam.mast_xy)!r}")
            if not cam.jib_radius_m > 0:
                problems.append(f"{path}.jib_radius_m: crane mounts need the camera's radius from the mast (> 0), got {cam.jib_radius_m!r}")


def config_problems(table: dict[str, Any], source: str = "") -> tuple[Config | None, list[str]]:
    """Validate a parsed TOML table; return the config (None if unusable) and every problem found."""
    problems: list[str] = []
    cams = table.get("cameras", [])
    if "cameras" in table and not (isinstance(cams, list) and all(isinstance(c, dict) for c in cams)):
        problems.append("cameras: expected an array of tables ([[cameras]]), got " + _show(cams))
        table = {k: v for k, v in table.items() if k != "cameras"}
    cfg = _build(Config, table, "", problems)
    if cfg is not None:
        cfg = dataclasses.replace(cfg, source=source)
        _check_values(cfg, problems)
    if problems:
        return None, problems
    return cfg, problems


def parse_config(text: str, source: str = "<string>") -> Config:
    """Parse TOML text into a :class:`Config`; raise :class:`ConfigError` listing every problem."""
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}", [f"{source}: {exc}"]) from None
    cfg, problems = config_problems(table, source)
    if problems or cfg is None:
        lines = "\n".join(f"  {p}" for p in problems)
        raise ConfigError(f"{source}: {len(problems)} problem(s):\n{lines}", problems)
    return cfg


def load_config(path: str | os.PathLike[str]) -> Config:
    """Read and validate a TOML config file.

    Raises :class:`ConfigError` naming the file and every problem (key path, value, expectation).
    Warns when the file holds a camera password and is readable by other users.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{p}: config file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read config file: {exc}") from None
    cfg = parse_config(text, str(p))
    if (any(has_secret(c.url) for c in cfg.cameras) or any(has_secret(n.url) or n.secret for n in cfg.notify)
            or cfg.pointmap.token or has_secret(cfg.pointmap.model)):
        try:
            mode = p.stat().st_mode
        except OSError:
            mode = 0
        if mode & (stat.S_IROTH | stat.S_IWOTH):
            log.warning("%s holds secrets (passwords, tokens) and is readable by other users; run: chmod 600 %s", p, p)
    return cfg

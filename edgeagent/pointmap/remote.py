"""A ``pointmap/1`` model on an inference server speaking KServe v2 (NVIDIA Triton, KServe, OpenVINO Model
Server): the ``remote`` entry of the source registry, picked by a ``grpc://`` / ``http://`` model URL.

One :class:`RemotePointmap` serves every camera of a daemon: requests carry the ``pointmap.timeout_s``
deadline, at most ``pointmap.max_in_flight`` are in flight (a camera finding every slot taken waits for
one at most its own deadline), so no camera waits behind another's timeout. The model is checked
against ``pointmap/1`` from the server's model metadata and config when it is first reached (at start-up,
or later when the server was away then) with the same checks and messages as a local file.

A server that does not answer (refused, past the deadline, 5xx, model unloaded) raises
:class:`~edgeagent.errors.PointmapUnavailable`; the frame path then falls back (``registration.fallback``)
and :meth:`RemotePointmap.health` says since when the server is away, what failed and how often.

The URL's password and ``pointmap.token`` never leave this module unmasked: names, messages and
health use :func:`~edgeagent.redact.mask_url` / :func:`~edgeagent.redact.redact`.
"""

from __future__ import annotations

import base64
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any
from urllib.parse import unquote, urlsplit

import numpy as np

from edgeagent.config import POINTMAP_SCHEMES as SCHEMES
from edgeagent.config import server_url_problem
from edgeagent.errors import ModelError, PointmapUnavailable
from edgeagent.pointmap.base import PairPointmaps
from edgeagent.pointmap.contract import INPUTS, ModelInfo, TensorSpec, validate_signature
from edgeagent.pointmap.preprocess import preprocess_pair_images
from edgeagent.redact import redact

if TYPE_CHECKING:
    from edgeagent.config import PointmapConfig

__all__ = [
    "ServerModel",
    "RemotePointmap",
    "parse_server_url",
    "source_from_config",
    "FAILURE_KINDS",
]

log = logging.getLogger("edgeagent.pointmap")

#: Why a request found no server, as counted in :meth:`RemotePointmap.health`.
FAILURE_KINDS = ("refused", "timeout", "server_error", "unloaded", "busy")
#: KServe v2 datatypes accepted for pointmap/1 tensors (fp16 is sent and received as such, used as float32).
_FLOAT_TYPES = {"FP32": np.float32, "FP16": np.float16}
LATENCY_SAMPLES = 2000
#: The gRPC channel's longest wait between reconnection attempts to a server that went away (ms).
RECONNECT_MAX_MS = 2000


@dataclass(frozen=True)
class ServerModel:
    """Where a server model lives, parsed from ``pointmap.model``."""

    protocol: str  # grpc | http
    host: str
    port: int
    model: str
    version: str = ""
    tls: bool = False
    username: str = ""
    password: str = field(default="", repr=False)

    @property
    def address(self) -> str:
        """``host:port`` as the clients take it (IPv6 in brackets)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{host}:{self.port}"

    @property
    def label(self) -> str:
        """The URL without its credentials: ``grpc://host:8001/pointmap[/versions/2]``."""
        scheme = self.protocol + ("s" if self.tls else "")
        tail = f"/versions/{self.version}" if self.version else ""
        return f"{scheme}://{self.address}/{self.model}{tail}"


def parse_server_url(url: str) -> ServerModel:
    """``grpc://HOST:8001/MODEL[/versions/N]`` (or ``grpcs``, ``http``, ``https``; the default port is
    8001 for gRPC, 8000 for HTTP) -> :class:`ServerModel`. Raises :class:`ModelError` saying what is wrong
    (the password masked)."""
    why = server_url_problem(url)
    if why is not None:
        raise ModelError(f"pointmap.model {redact(url)!r}: {why}")
    parts = urlsplit(url.strip())
    protocol, tls = SCHEMES[parts.scheme.lower()]
    segs = [s for s in parts.path.split("/") if s]
    return ServerModel(protocol=protocol, host=parts.hostname or "", port=parts.port or (8001 if protocol == "grpc" else 8000),
                       model=segs[0], version=segs[2] if len(segs) == 3 else "", tls=tls,
                       username=unquote(parts.username or ""), password=unquote(parts.password or ""))


def classify(exc: BaseException) -> str:
    """Which of :data:`FAILURE_KINDS` a client exception means (pure: from its type, status and text)."""
    status = ""
    status_fn = getattr(exc, "status", None)
    if callable(status_fn):
        status = str(status_fn() or "")
    text = f"{status} {exc}".lower()
    if isinstance(exc, TimeoutError) or "deadline" in text or "timed out" in text or "timeout" in text:
        return "timeout"
    if "unknown model" in text or "not found" in text or "not ready" in text or "is not loaded" in text:
        return "unloaded"
    if isinstance(exc, ConnectionError) or "unavailable" in text or "connection refused" in text or "failed to connect" in text:
        return "refused"
    return "server_error"


class _Health:
    """Counters, latency samples and up/down state of one server (thread-safe)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.state = "unknown"  # unknown | up | down
        self.down_since: float | None = None
        self.last_error = ""
        self.last_ok: float | None = None
        self.requests = 0
        self.ok = 0
        self.errors = dict.fromkeys(FAILURE_KINDS, 0)
        self.latency_ms: deque[float] = deque(maxlen=LATENCY_SAMPLES)
        self.in_flight = 0

    def success(self, ms: float, now: float) -> None:
        with self.lock:
            self.requests += 1
            self.ok += 1
            self.latency_ms.append(ms)
            if self.state != "up":
                log.info("pointmap server answers again" if self.state == "down" else "pointmap server answers")
            self.state, self.down_since, self.last_ok = "up", None, now

    def failure(self, kind: str, message: str, now: float) -> None:
        with self.lock:
            self.requests += 1
            self.errors[kind] += 1
            self.last_error = message
            if kind == "busy":
                return  # our own bound, not the server's state
            if self.state != "down":
                log.warning("pointmap server away (%s): %s", kind, message)
                self.down_since = now
            self.state = "down"


class RemotePointmap:
    """A ``pointmap/1`` model on a KServe v2 server behind the :class:`~edgeagent.pointmap.base.PointmapSource`
    protocol, shared by every camera (thread-safe)."""

    def __init__(self, server: ServerModel, *, timeout_s: float = 5.0, max_in_flight: int = 4, token: str = "",
                 tls: bool = False, ca_file: str = "", symmetric: bool = False, require: bool = True):
        """``require``: the server must answer now (``model check``); else a server away at start-up is
        checked against the contract when it first answers (the daemon starts and falls back meanwhile).
        Raises :class:`ModelError` when the model is off-contract, and (with ``require``)
        :class:`PointmapUnavailable` when the server does not answer."""
        self.server = server if not tls or server.tls else _with_tls(server)
        self.timeout_s = float(timeout_s)
        self.max_in_flight = int(max_in_flight)
        self.symmetric = bool(symmetric)
        self.ca_file = ca_file
        self.name = f"triton:{self.server.label}"
        self._headers = _auth_headers(self.server, token)
        self._slots = threading.BoundedSemaphore(self.max_in_flight)
        self._local = threading.local()  # HTTP clients are not thread-safe: one per thread
        self._grpc: Any = None
        self._grpc_lock = threading.Lock()
        self._info_lock = threading.Lock()
        self.info: ModelInfo | None = None
        self._dtypes: dict[str, Any] = {}
        self.max_batch_size = 0
        self.health_state = _Health()
        try:
            self._ensure_info()
        except PointmapUnavailable:
            if require:
                raise
            log.warning("pointmap server %s does not answer at start-up; frames fall back until it does (%s)",
                        self.server.label, self.health_state.last_error)

    # ------------------------------------------------------------------ clients

    def _client(self) -> Any:
        if self.server.protocol == "grpc":
            with self._grpc_lock:
                if self._grpc is None:
                    import tritonclient.grpc as grpcclient

                    root = None
                    if self.ca_file:
                        try:
                            root = open(self.ca_file, "rb").read()  # noqa: SIM115 - read once
                        except OSError as exc:
                            raise ModelError(f"pointmap.ca_file {self.ca_file}: cannot read: {exc.strerror}") from None
                    # One channel for every camera: gRPC multiplexes concurrent calls over it. Its reconnect
                    # back-off is capped (gRPC's own grows to 120 s): a server back from a restart is
                    # used again within seconds, not minutes.
                    big = 2**31 - 1
                    args = [("grpc.max_send_message_length", big), ("grpc.max_receive_message_length", big),
                            ("grpc.initial_reconnect_backoff_ms", 250), ("grpc.min_reconnect_backoff_ms", 250),
                            ("grpc.max_reconnect_backoff_ms", RECONNECT_MAX_MS)]
                    self._grpc = grpcclient.InferenceServerClient(self.server.address, ssl=self.server.tls,
                                                                  root_certificates=root, channel_args=args)
                return self._grpc
        client = getattr(self._local, "client", None)
        if client is None:
            import tritonclient.http as httpclient

            opts: dict[str, Any] = {}
            if self.server.tls and self.ca_file:
                opts["ssl_options"] = {"ca_certs": self.ca_file}
            client = httpclient.InferenceServerClient(self.server.address, ssl=self.server.tls,
                                                      connection_timeout=self.timeout_s, network_timeout=self.timeout_s,
                                                      **opts)
            self._local.client = client
        return client

    def _call(self, what: str, fn: Any) -> Any:
        """Run one client call; a failure to reach the server becomes :class:`PointmapUnavailable`."""
        try:
            return fn(self._client())
        except ModelError:
            raise
        except Exception as exc:  # noqa: BLE001 - tritonclient, grpc, gevent and socket errors; classified, re-raised
            kind = classify(exc)
            msg = redact(f"{self.server.label}: {what}: {kind}: {str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__}")
            self.health_state.failure(kind, msg, time.time())
            raise PointmapUnavailable(msg, kind=kind) from None

    # ------------------------------------------------------------------ contract

    def _ensure_info(self) -> ModelInfo:
        if self.info is not None:
            return self.info
        with self._info_lock:
            if self.info is None:
                meta, cfg = self._call("model metadata", self._metadata)
                self.info = self._validate(meta, cfg)
                log.info("pointmap model %s: %s %dx%d, outputs %s, max batch %d", self.name, self.info.family,
                         self.info.width, self.info.height, ",".join(self.info.outputs), self.max_batch_size)
        return self.info

    def _metadata(self, client: Any) -> tuple[dict[str, Any], dict[str, Any]]:
        s = self.server
        if s.protocol == "grpc":
            meta = client.get_model_metadata(s.model, s.version, headers=self._headers, as_json=True, client_timeout=self.timeout_s)
            cfg = client.get_model_config(s.model, s.version, headers=self._headers, as_json=True, client_timeout=self.timeout_s)
            return meta, cfg.get("config", cfg)
        return client.get_model_metadata(s.model, s.version, headers=self._headers), \
            client.get_model_config(s.model, s.version, headers=self._headers)

    def _validate(self, meta: dict[str, Any], cfg: dict[str, Any]) -> ModelInfo:
        label = self.name
        self.max_batch_size = int(cfg.get("max_batch_size", 0) or 0)

        def specs(kind: str, items: list[dict[str, Any]]) -> list[TensorSpec]:
            out = []
            for t in items:
                dtype = str(t.get("datatype", ""))
                dims: list[int | str] = []
                for axis, d in enumerate(t.get("shape", [])):
                    d = int(d)
                    # A batching model's first dim is -1: batch 1 is what we send.
                    dims.append(("batch" if axis == 0 and self.max_batch_size > 0 else "dynamic") if d < 0 else d)
                if dtype in _FLOAT_TYPES:
                    self._dtypes[t["name"]] = _FLOAT_TYPES[dtype]
                    onnx_type = "tensor(float)"
                else:
                    onnx_type = f"{dtype or 'no datatype'} (KServe v2)"
                out.append(TensorSpec(str(t["name"]), onnx_type, tuple(dims)))
            return out

        inputs, outputs = specs("input", meta.get("inputs", [])), specs("output", meta.get("outputs", []))
        params = {k: str(v.get("string_value", "")) for k, v in (cfg.get("parameters") or {}).items()
                  if k in ("edgeagent.contract", "family", "checkpoint", "patch_size", "height", "width",
                           "normalization", "conf_mode", "license")}
        if "edgeagent.contract" in params:
            return validate_signature(label, params, inputs, outputs)
        # No pointmap/1 parameters in the server's config (a PyTriton model, a hand-written config.pbtxt):
        # H, W from img1's static dims; everything else as the contract's defaults.
        img1 = next((t for t in inputs if t.name == INPUTS[0]), None)
        if img1 is None:
            return validate_signature(label, params, inputs, outputs, hw=(1, 1))  # raises: input missing
        hw = img1.shape[-2:] if len(img1.shape) == 4 else ()
        if len(hw) != 2 or not all(isinstance(d, int) for d in hw):
            raise ModelError(f"{label}: input 'img1' has shape {list(img1.shape)}: without pointmap/1 parameters in "
                             "the model's config its height and width must be static")
        return validate_signature(label, params, inputs, outputs, hw=(int(hw[0]), int(hw[1])))

    # ------------------------------------------------------------------ inference

    @property
    def resize_size(self) -> int:
        h, w = self.info.height, self.info.width
        return 224 if h == w == 224 else max(h, w)

    def run_tensors(self, x1: np.ndarray, x2: np.ndarray) -> dict[str, np.ndarray]:
        """One request on two ``(1, 3, H, W)`` float32 tensors in [-1, 1]: output name -> float32 array.

        Raises :class:`PointmapUnavailable` when the server does not answer within ``timeout_s`` (waiting
        for a free slot included) and :class:`ModelError` when its answer is off-contract.
        """
        info = self._ensure_info()
        t0 = time.perf_counter()
        if not self._slots.acquire(timeout=self.timeout_s):
            msg = f"{self.server.label}: {self.max_in_flight} requests in flight for {self.timeout_s:g} s (pointmap.max_in_flight)"
            self.health_state.failure("busy", msg, time.time())
            raise PointmapUnavailable(msg, kind="busy")
        try:
            with self.health_state.lock:
                self.health_state.in_flight += 1
            left = max(0.001, self.timeout_s - (time.perf_counter() - t0))
            t1 = time.perf_counter()
            result = self._call("infer", lambda c: self._infer(c, {"img1": x1, "img2": x2}, list(info.outputs), left))
            self.health_state.success(1e3 * (time.perf_counter() - t1), time.time())
        finally:
            with self.health_state.lock:
                self.health_state.in_flight -= 1
            self._slots.release()
        out = {}
        for name in info.outputs:
            arr = result.as_numpy(name)
            if arr is None:
                raise ModelError(f"{self.name}: the server's answer lacks output {name!r}")
            out[name] = np.asarray(arr, dtype=np.float32)
        if out["pts3d_1"].shape != (1, info.height, info.width, 3):
            raise ModelError(f"{self.name}: output 'pts3d_1' came back with shape {list(out['pts3d_1'].shape)}, "
                             f"pointmap/1 needs {[1, info.height, info.width, 3]}")
        return out

    def _infer(self, client: Any, feeds: dict[str, np.ndarray], outputs: list[str], timeout_s: float) -> Any:
        s = self.server
        if s.protocol == "grpc":
            import tritonclient.grpc as tc

            kwargs: dict[str, Any] = {"client_timeout": timeout_s}
        else:
            import tritonclient.http as tc

            kwargs = {}
        inputs = []
        for name, x in feeds.items():
            x = x.astype(self._dtypes.get(name, np.float32), copy=False)
            inp = tc.InferInput(name, list(x.shape), "FP16" if x.dtype == np.float16 else "FP32")
            if s.protocol == "http":
                inp.set_data_from_numpy(x, binary_data=True)
            else:
                inp.set_data_from_numpy(x)
            inputs.append(inp)
        wanted = [tc.InferRequestedOutput(n, binary_data=True) if s.protocol == "http" else tc.InferRequestedOutput(n)
                  for n in outputs]
        return client.infer(s.model, inputs, model_version=s.version, outputs=wanted, headers=self._headers, **kwargs)

    def infer(self, frame_rgb: np.ndarray, survey_rgb: np.ndarray, *, survey_name: str | None = None) -> PairPointmaps:
        """Pointmaps of (frame, survey image), both in the frame camera's coordinates (arbitrary scale), from
        the server. ``(h, w, 3)`` uint8 RGB images at their original sizes; ``survey_name`` is ignored."""
        info = self._ensure_info()
        x1, x2, m1, m2, net1 = preprocess_pair_images(frame_rgb, survey_rgb, self.resize_size,
                                                      net_hw=(info.height, info.width))
        out = self.run_tensors(x1, x2)
        if self.symmetric:
            from edgeagent.pointmap.onnx_model import _keep_more_confident

            out = _keep_more_confident(out, self.run_tensors(x2, x1))

        def first(name: str) -> np.ndarray | None:
            return out[name][0] if name in out else None

        return PairPointmaps(pts_frame=out["pts3d_1"][0], pts_survey=out["pts3d_2"][0], conf_frame=out["conf_1"][0],
                             conf_survey=out["conf_2"][0], frame_map=m1, survey_map=m2, source=self.name,
                             desc_frame=first("desc_1"), desc_survey=first("desc_2"), enc_frame=first("enc_feat_1"),
                             enc_survey=first("enc_feat_2"), frame_net_rgb=net1)

    # ------------------------------------------------------------------ state

    @property
    def down_since(self) -> float | None:
        """Since when (UNIX s) the server has not answered, or None while it answers."""
        return self.health_state.down_since

    def health(self) -> dict[str, Any]:
        """The server's state for status, the dashboard and /metrics: ``state`` (unknown, up, down),
        ``down_since`` (UNIX s), request and error counts by kind, latency p50/p95 (ms), in flight."""
        h = self.health_state
        with h.lock:
            lat = np.asarray(h.latency_ms, dtype=np.float64)
            return {
                "server": self.server.label,
                "model": self.name,
                "state": h.state,
                "down_since": h.down_since,
                "last_ok": h.last_ok,
                "last_error": h.last_error,
                "requests": h.requests,
                "ok": h.ok,
                "errors": dict(h.errors),
                "in_flight": h.in_flight,
                "max_in_flight": self.max_in_flight,
                "latency_p50_ms": round(float(np.percentile(lat, 50)), 2) if lat.size else None,
                "latency_p95_ms": round(float(np.percentile(lat, 95)), 2) if lat.size else None,
            }

    def batch_stats(self) -> dict[int, int]:
        """The server's own count of executions per batch size for this model (KServe v2 statistics;
        empty when the server restricts that API)."""
        s = self.server

        def get(client: Any) -> Any:
            if s.protocol == "grpc":
                return client.get_inference_statistics(s.model, s.version, headers=self._headers, as_json=True)
            return client.get_inference_statistics(s.model, s.version, headers=self._headers)

        try:
            stats = self._call("statistics", get)
        except PointmapUnavailable:
            return {}
        out: dict[int, int] = {}
        for m in stats.get("model_stats", []):
            for b in m.get("batch_stats", []):
                out[int(b["batch_size"])] = out.get(int(b["batch_size"]), 0) + int(b["compute_infer"]["count"])
        return out


def _with_tls(server: ServerModel) -> ServerModel:
    from dataclasses import replace

    return replace(server, tls=True)


def _auth_headers(server: ServerModel, token: str) -> dict[str, str]:
    """HTTP basic auth from the URL's user:password, else ``Authorization: Bearer`` from the token (gRPC
    sends headers as metadata, which must be lower case)."""
    if server.username or server.password:
        pair = base64.b64encode(f"{server.username}:{server.password}".encode()).decode()
        return {"authorization": f"Basic {pair}"}
    if token:
        return {"authorization": f"Bearer {token}"}
    return {}


def source_from_config(cfg: PointmapConfig) -> RemotePointmap:
    """The ``remote`` entry of :data:`~edgeagent.pointmap.base.SOURCES`: the server model ``[pointmap] model``
    names, with its deadline, in-flight bound, TLS and credentials; a server away at start-up is not an
    error (the daemon falls back until it answers), an off-contract model is."""
    return RemotePointmap(parse_server_url(cfg.model), timeout_s=cfg.timeout_s, max_in_flight=cfg.max_in_flight,
                          token=cfg.token, tls=cfg.tls, ca_file=cfg.ca_file, symmetric=cfg.symmetric, require=False)

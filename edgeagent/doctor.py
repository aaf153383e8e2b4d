"""Environment checks for ``edgeagent doctor``: packages, system libraries, providers, config paths."""

from __future__ import annotations

import ctypes.util
import importlib
import importlib.metadata as md
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from edgeagent.config import Config

__all__ = ["Check", "run_checks", "format_table"]

#: (distribution, import name, required?, what it is for)
PACKAGES = (
    ("numpy", "numpy", True, "arrays"),
    ("scipy", "scipy", True, "KD-trees, rotations"),
    ("opencv-python-headless", "cv2", True, "RTSP capture, SIFT"),
    ("onnxruntime", "onnxruntime", True, "pointmap and descriptor models"),
    ("open3d", "open3d", True, "point clouds, simulator, baselines"),
    ("pycolmap", "pycolmap", True, "survey SfM, absolute pose"),
    ("apscheduler", "apscheduler", True, "daemon jobs"),
    ("textual", "textual", True, "dashboard"),
    ("paho-mqtt", "paho.mqtt.client", True, "MQTT notifications"),
    ("prometheus-client", "prometheus_client", True, "/metrics endpoint"),
    ("pyproj", "pyproj", True, "CRSs: survey --crs, GPS to UTM/ENU, the LAS WKT"),
    ("laspy", "laspy", False, "LAS export (pip install 'edgeagent[las]')"),
    ("lazrs", "lazrs", False, "LAZ export (pip install 'edgeagent[las]')"),
    ("onnx", "onnx", False, "building ONNX graphs (pip install 'edgeagent[onnx]')"),
)

#: (library soname stem, Debian package, required?)
LIBRARIES = (
    ("usb-1.0", "libusb-1.0-0", True),
    ("gomp", "libgomp1", True),
)

#: (program, Debian package, required?, what for)
PROGRAMS = (("ffmpeg", "ffmpeg", False, "demo and RTSP tests"),)


@dataclass(frozen=True)
class Check:
    """One line of the doctor's table."""

    what: str
    ok: bool
    detail: str
    required: bool = True


def _package_checks() -> list[Check]:
    checks = []
    for dist, module, required, purpose in PACKAGES:
        try:
            version = md.version(dist)
        except md.PackageNotFoundError:
            checks.append(Check(f"python: {dist}", False, f"missing ({purpose}); pip install {dist}", required))
            continue
        try:
            importlib.import_module(module)
        except Exception as exc:  # noqa: BLE001 - any import failure is the finding (open3d without libusb, ...)
            checks.append(Check(f"python: {dist}", False, f"{version} installed but import fails: {exc}", required))
            continue
        checks.append(Check(f"python: {dist}", True, version, required))
    return checks


def _system_checks() -> list[Check]:
    checks = []
    for stem, deb, required in LIBRARIES:
        found = ctypes.util.find_library(stem)
        checks.append(Check(f"library: lib{stem}", bool(found), found or f"missing; apt-get install {deb}", required))
    for prog, deb, required, purpose in PROGRAMS:
        path = shutil.which(prog)
        checks.append(Check(f"program: {prog}", bool(path), path or f"missing ({purpose}); apt-get install {deb}", required))
    return checks


def _provider_checks() -> list[Check]:
    try:
        import onnxruntime as ort

        providers = ort.get_available_providers()
    except (ImportError, OSError) as exc:  # not installed, or its shared libraries are not
        return [Check("onnxruntime providers", False, str(exc))]
    return [Check("onnxruntime providers", "CPUExecutionProvider" in providers, ", ".join(providers))]


def _config_checks(cfg: Config) -> list[Check]:
    checks = []
    ref = cfg.site.reference
    if not ref:
        checks.append(Check("reference bundle", False, "site.reference is empty; run edgeagent survey build", True))
    else:
        manifest = Path(ref) / "reference.json"
        checks.append(Check("reference bundle", manifest.is_file(), str(manifest) if manifest.is_file() else f"{manifest} not found"))
        if manifest.is_file():
            checks.append(_retrieval_method_check(Path(ref), cfg.retrieval.method))
    model = cfg.pointmap.model
    if "://" in model:
        checks.append(_server_model_check(cfg))
    elif model not in ("none", "simulated"):
        checks.append(Check("pointmap model", Path(model).is_file(), model if Path(model).is_file() else f"{model} not found"))
    elif model == "simulated":
        sim = Path(cfg.pointmap.sim_dir) / "sim.json"
        checks.append(Check("pointmap model", sim.is_file(), f"simulated ({sim})" if sim.is_file() else f"{sim} not found"))
    checks.append(_state_dir_check(cfg.state_path))
    return checks


def _state_dir_check(state: Path) -> Check:
    """Whether the daemon will be able to write ``state``. The doctor looks and never creates: run as
    root it would leave a root-owned folder the service user cannot write (the service's
    ``StateDirectory=`` creates /var/lib/edgeagent with the right owner at its first start)."""
    if state.is_dir():
        try:
            with tempfile.NamedTemporaryFile(dir=state):
                pass
        except OSError as exc:
            return Check("state dir writable", False, f"{state}: {exc.strerror or exc}")
        return Check("state dir writable", True, str(state))
    if state.exists():
        return Check("state dir writable", False, f"{state}: exists and is not a folder")
    parent = state.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        return Check("state dir writable", False, f"{state}: cannot be created: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        return Check("state dir writable", False,
                     f"{state}: does not exist and {parent} is not writable by this user (the service's "
                     "StateDirectory= creates /var/lib/edgeagent at its first start)", required=False)
    return Check("state dir writable", True, f"{state}: does not exist yet; the daemon creates it at its first start",
                 required=False)


def _retrieval_method_check(ref: Path, method: str) -> Check:
    """``retrieval.method`` names the method the bundle's descriptors were made with
    (:func:`edgeagent.retrieval.methods.check_method`)."""
    from edgeagent.errors import RetrievalError
    from edgeagent.retrieval.methods import check_method, recorded_method

    try:
        recorded = recorded_method(ref)
        check_method(ref, method, recorded)
    except RetrievalError as exc:
        return Check("retrieval method", False, str(exc))
    return Check("retrieval method", True, recorded)


def _notify_checks(cfg: Config) -> list[Check]:
    """Each ``[[notify]]`` sink answers: the MQTT broker accepts a connection (credentials included), the
    webhook receiver takes a TCP (and TLS) connection. No event is sent."""
    from edgeagent.errors import NotifyError
    from edgeagent.notify import make_sink

    checks = []
    for i, n in enumerate(cfg.notify):
        what = f"notify[{i}] {n.kind}"
        try:
            checks.append(Check(what, True, make_sink(n, cfg.site.name).check()))
        except NotifyError as exc:
            checks.append(Check(what, False, str(exc)))
    return checks


def run_checks(cfg: Config | None = None) -> list[Check]:
    """Run every check; config checks (paths, notification sinks) only when a config is given."""
    checks = _package_checks() + _system_checks() + _provider_checks()
    if cfg is not None:
        checks += _config_checks(cfg) + _notify_checks(cfg)
    return checks


def format_table(checks: list[Check]) -> str:
    width = max(len(c.what) for c in checks)
    lines = []
    for c in checks:
        mark = "ok  " if c.ok else ("FAIL" if c.required else "warn")
        lines.append(f"{mark}  {c.what.ljust(width)}  {c.detail}")
    return os.linesep.join(lines)


def _server_model_check(cfg: Config) -> Check:
    """The pointmap server's port answers (a TCP connect; the model and its contract: ``edgeagent model
    check URL``). The URL's password is masked."""
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(cfg.pointmap.model)
    port = parts.port or (8001 if parts.scheme.startswith("grpc") else 8000)
    where = cfg.pointmap.masked_model
    try:
        with socket.create_connection((parts.hostname, port), timeout=min(5.0, cfg.pointmap.timeout_s)):
            pass
    except OSError as exc:
        return Check("pointmap server", False, f"{where}: {parts.hostname}:{port} does not answer ({exc.strerror or exc})")
    return Check("pointmap server", True, f"{where} answers (its model: edgeagent model check {where})")

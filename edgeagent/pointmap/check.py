"""``edgeagent model check``: validate a ``pointmap/1`` file and time one inference on a synthetic pair."""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from edgeagent.errors import ModelError
from edgeagent.pointmap.contract import OPTIONAL_OUTPUTS
from edgeagent.pointmap.onnx_model import DEFAULT_PROVIDERS, SplitOnnxPointmap, open_pointmap_model

__all__ = ["synthetic_pair", "check_model", "check_server_model"]


def _timed_synthetic_pairs(model, runs: int):
    """``model``'s pointmaps of a synthetic pair at its input size, and the seconds of each of ``runs`` (>= 1)
    inferences."""
    frame, survey = synthetic_pair(model.info.height, model.info.width)
    times = []
    for _ in range(max(1, runs)):
        t0 = time.perf_counter()
        pm = model.infer(frame, survey)
        times.append(time.perf_counter() - t0)
    return pm, times


def _checked_outputs(pm, where: str) -> list[float]:
    """The [min, max] confidence of a synthetic pair's pointmaps; ModelError naming ``where`` when they are
    not finite or a confidence is below 1 (pointmap/1's ``1 + exp(x)``)."""
    if not pm.finite():
        raise ModelError(f"{where}: outputs on a synthetic pair are not finite (NaN or inf in pts3d/conf)")
    conf_min = float(min(pm.conf_frame.min(), pm.conf_survey.min()))
    if conf_min < 1.0 - 1e-4:
        raise ModelError(f"{where}: confidence {conf_min:.4g} < 1 on a synthetic pair (pointmap/1 needs 1 + exp(x))")
    return [conf_min, float(max(pm.conf_frame.max(), pm.conf_survey.max()))]


def synthetic_pair(height: int, width: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Two textured ``(2H, 2W, 3)`` uint8 RGB images, the second a shifted view of the first."""
    rng = np.random.default_rng(seed)
    big = rng.integers(0, 256, (height + 8, width + 8, 3), dtype=np.uint8)
    big = np.repeat(np.repeat(big, 2, axis=0), 2, axis=1)
    return big[: 2 * height, : 2 * width].copy(), big[16 : 16 + 2 * height, 16 : 16 + 2 * width].copy()


def _file_bytes(path: Path) -> int:
    """The model's size on disk, external data files beside it included."""
    total = path.stat().st_size
    for extra in path.parent.glob(path.name + ".data"):
        total += extra.stat().st_size
    return total


def check_model(
    path: str | Path, providers: Sequence[str] = DEFAULT_PROVIDERS, intra_op_threads: int = 0, runs: int = 1
) -> dict[str, Any]:
    """Validate ``path`` against ``pointmap/1``, run ``runs`` inferences on a synthetic pair, report.

    Raises :class:`ModelError` naming the file and the first mismatch when the file is missing,
    truncated, not ONNX or off-contract, or when its outputs on the synthetic pair are not finite or its
    confidences are below 1. Times are seconds per pair (preprocessing included).
    """
    if "://" in str(path):
        return check_server_model(str(path), runs=runs)
    path = Path(path)
    t0 = time.perf_counter()
    model = open_pointmap_model(path, providers=providers, intra_op_threads=intra_op_threads)
    load_s = time.perf_counter() - t0
    info = model.info
    pm, times = _timed_synthetic_pairs(model, runs)
    cached = None
    if isinstance(model, SplitOnnxPointmap):
        # Second and later frames paired with the same survey image reuse its encoding.
        frame, survey = synthetic_pair(info.height, info.width)
        model.infer(frame, survey, survey_name="synthetic")
        t0 = time.perf_counter()
        model.infer(frame, survey, survey_name="synthetic")
        cached = round(time.perf_counter() - t0, 4)
    conf_range = _checked_outputs(pm, str(path))
    return {
        "file": str(path),
        "bytes": _file_bytes(path),
        "contract": info.metadata.get("edgeagent.contract"),
        "family": info.family,
        "checkpoint": info.metadata.get("checkpoint"),
        "license": info.metadata.get("license"),
        "height": info.height,
        "width": info.width,
        "patch_size": info.patch_size,
        "providers": model.providers,
        "outputs": list(info.outputs),
        "optional_outputs": [n for n in OPTIONAL_OUTPUTS if n in info.outputs],
        "desc_dim": info.desc_dim,
        "enc_dim": info.enc_dim,
        "metadata": info.metadata,
        "load_s": round(load_s, 4),
        "time_per_pair_s": round(min(times), 4),
        "split": isinstance(model, SplitOnnxPointmap),
        "time_per_pair_cached_survey_s": cached,
        "runs": len(times),
        "conf_range": conf_range,
    }


def check_server_model(url: str, runs: int = 1, timeout_s: float = 30.0, token: str = "") -> dict[str, Any]:
    """:func:`check_model` for a model on a KServe v2 server (``grpc://HOST:8001/MODEL``, ``http://...``):
    the contract checked from the server's metadata and config, ``runs`` requests on a synthetic pair
    timed (seconds per pair, preprocessing and the round trip included). Raises
    :class:`~edgeagent.errors.PointmapUnavailable` when the server does not answer, :class:`ModelError`
    when the model is off-contract; the URL's password is masked in both."""
    from edgeagent.pointmap.remote import RemotePointmap, parse_server_url

    t0 = time.perf_counter()
    model = RemotePointmap(parse_server_url(url), timeout_s=timeout_s, token=token)
    load_s = time.perf_counter() - t0
    info = model.info
    pm, times = _timed_synthetic_pairs(model, runs)
    conf_range = _checked_outputs(pm, model.name)
    return {
        "file": model.server.label,
        "server": model.server.label,
        "bytes": 0,
        "contract": info.metadata.get("edgeagent.contract", "pointmap/1"),
        "contract_source": "server parameters" if "edgeagent.contract" in info.metadata else "server shapes",
        "family": info.family,
        "checkpoint": info.metadata.get("checkpoint"),
        "license": info.metadata.get("license"),
        "height": info.height,
        "width": info.width,
        "patch_size": info.patch_size,
        "providers": [f"server ({model.server.protocol})"],
        "max_batch_size": model.max_batch_size,
        "outputs": list(info.outputs),
        "optional_outputs": [n for n in OPTIONAL_OUTPUTS if n in info.outputs],
        "desc_dim": info.desc_dim,
        "enc_dim": info.enc_dim,
        "metadata": info.metadata,
        "load_s": round(load_s, 4),
        "time_per_pair_s": round(min(times), 4),
        "split": False,
        "time_per_pair_cached_survey_s": None,
        "runs": len(times),
        "conf_range": conf_range,
        "health": model.health(),
    }

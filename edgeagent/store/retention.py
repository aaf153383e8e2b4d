"""Retention decisions as pure functions: which ids to delete (no database, no clock).

:meth:`edgeagent.store.db.Store.apply_retention` reads the candidate rows, asks :func:`plan_retention`
and deletes the answer in one transaction.

Rules:
- clouds: the newest ``keep_clouds`` per camera stay (by time, then id); older ones go;
- registrations (metrics): rows older than ``keep_days`` go, except a row whose cloud stays — a cloud
  never outlives its row, and the last view of a camera that has been down for weeks stays visible;
- alarms: cleared alarms whose clearing is older than ``keep_days`` go; active ones always stay.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass

__all__ = ["RetentionPlan", "cutoff_time", "clouds_to_delete", "plan_retention"]

_DAY_S = 86_400.0


@dataclass(frozen=True)
class RetentionPlan:
    """Ids to delete, each sorted ascending."""

    cloud_ids: tuple[int, ...]
    registration_ids: tuple[int, ...]
    alarm_ids: tuple[int, ...]


def cutoff_time(now: float, keep_days: float) -> float:
    """UNIX time (s) before which metrics and cleared alarms are deleted."""
    if not keep_days > 0:
        raise ValueError(f"keep_days must be positive, got {keep_days!r}")
    return float(now) - float(keep_days) * _DAY_S


def clouds_to_delete(clouds: Iterable[tuple[int, str, float]], keep_clouds: int) -> list[int]:
    """Registration ids of the clouds beyond the newest ``keep_clouds`` of each camera.

    ``clouds``: ``(registration_id, camera, time)``. Ties in time are broken by id (newer id = newer).
    """
    if keep_clouds < 0:
        raise ValueError(f"keep_clouds must be >= 0, got {keep_clouds!r}")
    per_camera: dict[str, list[tuple[float, int]]] = defaultdict(list)
    for rid, camera, t in clouds:
        per_camera[camera].append((float(t), int(rid)))
    doomed: list[int] = []
    for rows in per_camera.values():
        rows.sort(reverse=True)
        doomed.extend(rid for _, rid in rows[keep_clouds:])
    return sorted(doomed)


def plan_retention(
    clouds: Iterable[tuple[int, str, float]],
    registrations: Iterable[tuple[int, float]],
    cleared_alarms: Iterable[tuple[int, float]] = (),
    *,
    keep_clouds: int,
    keep_days: float,
    now: float,
) -> RetentionPlan:
    """Decide what retention deletes.

    ``clouds``: every stored cloud as ``(registration_id, camera, time)``; ``registrations``: candidate
    rows ``(id, time)`` (passing only the old ones is enough); ``cleared_alarms``: ``(id, cleared_time)``.
    Times are UNIX seconds.
    """
    cloud_rows = list(clouds)
    doomed_clouds = clouds_to_delete(cloud_rows, keep_clouds)
    kept_clouds = {int(rid) for rid, _, _ in cloud_rows} - set(doomed_clouds)
    cutoff = cutoff_time(now, keep_days)
    doomed_regs = sorted(int(rid) for rid, t in registrations if float(t) < cutoff and int(rid) not in kept_clouds)
    doomed_alarms = sorted(int(aid) for aid, cleared in cleared_alarms if cleared is not None and float(cleared) < cutoff)
    return RetentionPlan(tuple(doomed_clouds), tuple(doomed_regs), tuple(doomed_alarms))

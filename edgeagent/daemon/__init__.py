"""The daemon (``edgeagent run``): the stages assembled, scheduled and supervised.

Its parts, each with its own state and lock (docs/architecture.md, "Threads and shared state"):

- :mod:`~edgeagent.daemon.agent` — :class:`Agent`, the assembler: ``init_*`` in order, ``start``, ``stop``
  (which joins the tick workers before it closes what they use), ``run`` (until SIGTERM/SIGINT);
- :mod:`~edgeagent.daemon.frame_path` — :class:`FramePath`, one frame through retrieval, registration and
  densify: the path the daemon and ``edgeagent register`` share;
- :mod:`~edgeagent.daemon.camera` — :class:`CameraPipeline`, the camera tick (frame -> frame path -> store ->
  alarms -> site model -> thumbnail) and each camera's :class:`CameraRun` state;
- :mod:`~edgeagent.daemon.store_guard` — :class:`StoreGuard`, the owner of the database's outage state and
  of every alarm and event write, in the order the monitor decided them;
- :mod:`~edgeagent.daemon.supervisor` — :class:`Supervisor`, the readers (start, restart within a limit),
  the heartbeat and systemd's watchdog;
- :mod:`~edgeagent.daemon.metrics` — :class:`AgentMetrics` (locked counters and latency samples) and
  :class:`RestartLimit`.
"""

from edgeagent.daemon.agent import STOP_TIMEOUT_S, Agent
from edgeagent.daemon.camera import CameraPipeline, CameraRun, FrameReader
from edgeagent.daemon.frame_path import FramePath, LockedSource
from edgeagent.daemon.metrics import AgentMetrics, RestartLimit
from edgeagent.daemon.store_guard import StoreGuard
from edgeagent.daemon.supervisor import HEARTBEAT_S, Supervisor

__all__ = ["Agent", "AgentMetrics", "CameraPipeline", "CameraRun", "FramePath", "FrameReader", "HEARTBEAT_S",
           "LockedSource", "RestartLimit", "STOP_TIMEOUT_S", "StoreGuard", "Supervisor"]

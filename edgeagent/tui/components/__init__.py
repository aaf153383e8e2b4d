"""Widgets of the dashboard; :mod:`edgeagent.tui.app` composes them."""

from edgeagent.tui.components.alarms import AlarmTable
from edgeagent.tui.components.cameras import CameraTable
from edgeagent.tui.components.changes import ChangesTable
from edgeagent.tui.components.detail import CameraDetail
from edgeagent.tui.components.header import StatusHeader

__all__ = ["AlarmTable", "CameraTable", "CameraDetail", "ChangesTable", "StatusHeader"]

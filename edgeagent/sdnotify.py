"""A tiny sd_notify client: tells systemd (Type=notify) that the daemon is ready, alive or stopping.

Messages are ``KEY=value`` lines sent as one AF_UNIX datagram to ``$NOTIFY_SOCKET`` (a path, or an
abstract socket when it starts with ``@``). Without ``$NOTIFY_SOCKET`` (not under systemd, tests) every
call is a no-op that returns False. A failed send is logged and never raises: notification must not be
able to take the daemon down.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
from collections.abc import Mapping

from edgeagent.redact import redact

__all__ = ["Notifier", "watchdog_interval_s"]

log = logging.getLogger(__name__)


def watchdog_interval_s(env: Mapping[str, str] | None = None, pid: int | None = None) -> float | None:
    """How often to send ``WATCHDOG=1`` (seconds): half of ``$WATCHDOG_USEC``, as sd_watchdog_enabled
    advises; None when the watchdog is off or meant for another process (``$WATCHDOG_PID``)."""
    env = os.environ if env is None else env
    pid = os.getpid() if pid is None else pid
    try:
        usec = int(env.get("WATCHDOG_USEC", ""))
    except ValueError:
        return None
    if usec <= 0:
        return None
    owner = env.get("WATCHDOG_PID", "")
    if owner:
        try:
            if int(owner) != pid:
                return None
        except ValueError:
            return None
    return usec / 1e6 / 2.0


class Notifier:
    """Sends sd_notify messages; ``Notifier()`` reads ``$NOTIFY_SOCKET``."""

    def __init__(self, address: str | None = None):
        addr = os.environ.get("NOTIFY_SOCKET", "") if address is None else address
        self.address = addr
        self._target = "\0" + addr[1:] if addr.startswith("@") else addr
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()

    @property
    def enabled(self) -> bool:
        """True when there is a socket to notify (running under systemd with Type=notify)."""
        return bool(self._target)

    def notify(self, **fields: object) -> bool:
        """Send ``KEY=value`` fields in one datagram (``notify(READY=1, STATUS="…")``); True if sent."""
        if not self.enabled or not fields:
            return False
        text = "\n".join(f"{k}={_one_line(str(v))}" for k, v in fields.items())
        with self._lock:
            try:
                if self._sock is None:
                    self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                    self._sock.setblocking(False)
                self._sock.sendto(text.encode("utf-8"), self._target)
                return True
            except OSError as exc:
                log.debug("sd_notify to %s failed: %s", self.address, exc)
                self._close_locked()
                return False

    def ready(self, status: str | None = None) -> bool:
        """``READY=1``: start-up is complete (send it once bundle, models and database are loaded)."""
        return self.notify(READY=1, **({"STATUS": status} if status is not None else {}))

    def watchdog(self) -> bool:
        """``WATCHDOG=1``: the daemon is making progress (systemd restarts it when these stop)."""
        return self.notify(WATCHDOG=1)

    def status(self, text: str) -> bool:
        """``STATUS=…``: a one-line summary shown by ``systemctl status`` (passwords masked)."""
        return self.notify(STATUS=text)

    def stopping(self, status: str | None = None) -> bool:
        """``STOPPING=1``: shutdown has begun."""
        return self.notify(STOPPING=1, **({"STATUS": status} if status is not None else {}))

    def close(self) -> None:
        with self._lock:
            self._close_locked()

    def _close_locked(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _one_line(value: str) -> str:
    # A newline would start a new KEY=value assignment in the datagram.
    return redact(" ".join(value.splitlines()))

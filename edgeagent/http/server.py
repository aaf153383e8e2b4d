"""A small HTTP server for the metrics: GET only, everything else answered 405.

Hard to starve by construction (the daemon's cameras share its file descriptors):

- one selector thread accepts and reads request heads without blocking; a connection that has not sent a
  whole request head (at most :data:`MAX_HEAD_BYTES`) within ``request_timeout_s`` of connecting is closed,
  however slowly it trickles bytes in (slowloris);
- at most ``max_connections`` connections are open at once; a new one beyond that closes the oldest one still
  sending its head, so idle clients cannot lock out a scrape;
- complete requests are answered by a fixed pool of ``workers`` threads, one request per connection
  (``Connection: close``), each reply written within ``request_timeout_s``.
"""

from __future__ import annotations

import collections
import contextlib
import http
import logging
import queue
import selectors
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, generate_latest

from edgeagent.config import is_loopback_host, parse_listen
from edgeagent.errors import ConfigError
from edgeagent.jsonio import dumps
from edgeagent.redact import redact

__all__ = ["MetricsServer", "parse_listen", "is_loopback_host", "MAX_HEAD_BYTES"]

log = logging.getLogger(__name__)

#: A request head (request line and headers) longer than this is answered 431 and closed.
MAX_HEAD_BYTES = 8192
#: The listen backlog (the kernel caps it at net.core.somaxconn).
BACKLOG = 128


class _Conn:
    __slots__ = ("sock", "buf", "deadline", "peer")

    def __init__(self, sock: socket.socket, deadline: float, peer: Any):
        self.sock = sock
        self.buf = bytearray()
        self.deadline = deadline
        self.peer = peer


class MetricsServer:
    """``/metrics`` (Prometheus text format) and ``/api/stats`` (``stats()``'s JSON) on ``listen``.

    Read-only by construction: only GET (and HEAD) are served; the collectors read the database through
    read-only connections. :meth:`start` binds (an error names the address), :meth:`stop` shuts it down.
    ``request_timeout_s``: seconds a client has from connecting to sending its whole request head, and again
    to take the reply; ``max_connections``: open connections at most; ``workers``: threads answering;
    ``allow_remote``: ``[http] allow_remote`` (without it :meth:`start` refuses a non-loopback ``listen``, as
    the config does)."""

    def __init__(self, listen: str, registry: CollectorRegistry, stats: Callable[[], dict[str, Any]], *,
                 request_timeout_s: float = 10.0, max_connections: int = 64, workers: int = 4,
                 allow_remote: bool = False):
        self.host, self.port = parse_listen(listen)
        self.allow_remote = bool(allow_remote)
        self.registry = registry
        self.stats = stats
        self.request_timeout_s = float(request_timeout_s)
        self.max_connections = int(max_connections)
        self.workers = int(workers)
        #: Connections closed because their head did not arrive in time, or to make room (for tests, metrics).
        self.timed_out = 0
        self.evicted = 0
        self._sock: socket.socket | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._jobs: queue.Queue[tuple[socket.socket, bytes] | None] = queue.Queue()
        self._busy = 0  # connections handed to the workers and not yet closed
        self._lock = threading.Lock()
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None

    @property
    def address(self) -> tuple[str, int]:
        """The bound ``(host, port)`` (the real port when ``listen`` asked for port 0)."""
        assert self._sock is not None
        return self._sock.getsockname()[:2]  # type: ignore[return-value]

    # ------------------------------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        if not self.allow_remote and not is_loopback_host(self.host):
            raise ConfigError(f"http.listen: {self.host!r} is not a loopback address; set [http] allow_remote = true "
                              "to serve the metrics beyond this machine")
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((self.host, self.port))
            sock.listen(BACKLOG)
        except OSError as exc:
            sock.close()
            where = f"[{self.host}]:{self.port}" if family == socket.AF_INET6 else f"{self.host}:{self.port}"
            raise ConfigError(f"http.listen: cannot listen on {where}: {exc.strerror or exc}") from None
        sock.setblocking(False)
        self._sock = sock
        self._stop.clear()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._threads = [threading.Thread(target=self._serve, name="http-metrics", daemon=True)]
        self._threads += [threading.Thread(target=self._work, name=f"http-metrics-{i}", daemon=True)
                          for i in range(self.workers)]
        for t in self._threads:
            t.start()
        host, port = self.address
        self.announce(f"http://[{host}]:{port}" if family == socket.AF_INET6 else f"http://{host}:{port}")

    def announce(self, url: str) -> None:
        """The start-up line: INFO on loopback, a WARNING for any other ``listen`` (``allow_remote``)."""
        if is_loopback_host(self.host):
            log.info("metrics on %s/metrics", url)
        else:
            log.warning("metrics on %s/metrics: NOT loopback ([http] allow_remote = true); anyone who can "
                        "reach this address reads the site's metrics", url)

    def stop(self) -> None:
        if self._sock is None:
            return
        self._stop.set()
        if self._wake_w is not None:
            with contextlib.suppress(OSError):
                self._wake_w.send(b"x")
        for _ in range(self.workers):
            self._jobs.put(None)
        for t in self._threads:
            t.join(timeout=self.request_timeout_s + 5.0)
        self._threads = []
        for s in (self._sock, self._wake_r, self._wake_w):
            if s is not None:
                s.close()
        self._sock = self._wake_r = self._wake_w = None

    # ------------------------------------------------------------------------------------------ selector

    def _serve(self) -> None:
        assert self._sock is not None and self._wake_r is not None
        sel = selectors.DefaultSelector()
        sel.register(self._sock, selectors.EVENT_READ, None)
        sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        # Connections still sending their head, oldest first (insertion order = connect order).
        pending: collections.OrderedDict[int, _Conn] = collections.OrderedDict()

        def drop(conn: _Conn) -> None:
            pending.pop(conn.sock.fileno(), None)
            sel.unregister(conn.sock)
            conn.sock.close()

        try:
            while not self._stop.is_set():
                now = time.monotonic()
                wait = min((c.deadline for c in pending.values()), default=now + 0.5) - now
                for key, _ in sel.select(timeout=max(0.0, min(wait, 0.5))):
                    if key.data == "wake":
                        with contextlib.suppress(OSError):
                            self._wake_r.recv(64)
                    elif key.data is None:
                        self._accept(sel, pending, drop)
                    else:
                        self._read(key.data, sel, pending, drop)
                now = time.monotonic()
                for conn in [c for c in pending.values() if c.deadline <= now]:
                    self.timed_out += 1
                    drop(conn)
        finally:
            for conn in list(pending.values()):
                drop(conn)
            sel.close()

    def _accept(self, sel: selectors.BaseSelector, pending: collections.OrderedDict[int, _Conn],
                drop: Callable[[_Conn], None]) -> None:
        assert self._sock is not None
        for _ in range(BACKLOG):  # bounded: the rest waits for the next round
            try:
                sock, peer = self._sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # EMFILE and kin: leave them queued in the kernel, try again later
                log.warning("http: accept failed: %s", exc.strerror or exc)
                return
            with self._lock:
                busy = self._busy
            while pending and len(pending) + busy >= self.max_connections:
                self.evicted += 1
                drop(next(iter(pending.values())))
            if len(pending) + busy >= self.max_connections:  # every slot is answering: refuse this one
                self.evicted += 1
                sock.close()
                continue
            sock.setblocking(False)
            conn = _Conn(sock, time.monotonic() + self.request_timeout_s, peer)
            pending[sock.fileno()] = conn
            sel.register(sock, selectors.EVENT_READ, conn)

    def _read(self, conn: _Conn, sel: selectors.BaseSelector, pending: collections.OrderedDict[int, _Conn],
              drop: Callable[[_Conn], None]) -> None:
        try:
            chunk = conn.sock.recv(4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            chunk = b""
        if not chunk:
            drop(conn)
            return
        conn.buf += chunk
        end = conn.buf.find(b"\r\n\r\n")
        if end < 0 and len(conn.buf) <= MAX_HEAD_BYTES:
            return
        pending.pop(conn.sock.fileno(), None)
        sel.unregister(conn.sock)
        head = bytes(conn.buf[:end]) if 0 <= end <= MAX_HEAD_BYTES else b""
        with self._lock:
            self._busy += 1
        self._jobs.put((conn.sock, head))

    # ------------------------------------------------------------------------------------------ workers

    def _work(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            sock, head = job
            try:
                sock.settimeout(self.request_timeout_s)
                code, headers, body, method = self._respond(head)
                reason = http.HTTPStatus(code).phrase
                lines = [f"HTTP/1.1 {code} {reason}", "Server: edgeagent", "Connection: close",
                         f"Content-Length: {len(body)}", *headers]
                sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode("latin-1"))
                if method != "HEAD" and body:
                    sock.sendall(body)
            except OSError:
                pass  # the client went away or would not read: nothing to answer
            finally:
                sock.close()
                with self._lock:
                    self._busy -= 1

    def _respond(self, head: bytes) -> tuple[int, list[str], bytes, str]:
        """``(status, extra header lines, body, method)`` for one request head."""
        if not head:
            return 431, [], b"request head too large\n", "GET"
        request_line = head.split(b"\r\n", 1)[0].decode("latin-1")
        parts = request_line.split()
        if len(parts) != 3 or not parts[2].startswith("HTTP/"):
            return 400, [], b"bad request\n", "GET"
        method, target = parts[0], parts[1]
        if method not in ("GET", "HEAD"):
            return 405, ["Allow: GET, HEAD"], b"", method
        path = target.split("?", 1)[0]
        text = "Content-Type: text/plain; charset=utf-8"
        try:
            if path == "/metrics":
                return 200, [f"Content-Type: {CONTENT_TYPE_LATEST}"], generate_latest(self.registry), method
            if path == "/api/stats":
                return 200, ["Content-Type: application/json"], dumps(self.stats()).encode(), method
            if path == "/":
                return 200, [text], b"edgeagent: /metrics (Prometheus), /api/stats (JSON)\n", method
            return 404, [text], b"not found: /metrics or /api/stats\n", method
        except Exception as exc:  # noqa: BLE001 - a failing read is a 503, never a dead server
            log.warning("http %s: %s", path, redact(f"{type(exc).__name__}: {exc}"))
            return 503, [text], redact(f"{type(exc).__name__}: {exc}\n").encode(), method

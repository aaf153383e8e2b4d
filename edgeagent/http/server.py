"""A small threaded HTTP server for the metrics: GET only, everything else answered 405."""

from __future__ import annotations

import http.server
import logging
import threading
from collections.abc import Callable
from typing import Any

from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, generate_latest

from edgeagent.errors import ConfigError
from edgeagent.jsonio import dumps
from edgeagent.redact import redact

__all__ = ["MetricsServer", "parse_listen"]

log = logging.getLogger(__name__)


def parse_listen(listen: str) -> tuple[str, int]:
    """``"127.0.0.1:9108"`` -> ``("127.0.0.1", 9108)`` (``[::1]:9108`` for IPv6)."""
    host, sep, port = listen.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ConfigError(f"http.listen: expected 'host:port', got {listen!r}")
    return host.strip("[]"), int(port)


class MetricsServer:
    """``/metrics`` (Prometheus text format) and ``/api/stats`` (``stats()``'s JSON) on ``listen``.

    Read-only by construction: only GET (and HEAD) are served; the collectors read the database through
    read-only connections. :meth:`start` binds (an error names the address), :meth:`stop` shuts it down."""

    def __init__(self, listen: str, registry: CollectorRegistry, stats: Callable[[], dict[str, Any]]):
        self.host, self.port = parse_listen(listen)
        self.registry = registry
        self.stats = stats
        self._server: http.server.ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    @property
    def address(self) -> tuple[str, int]:
        """The bound ``(host, port)`` (the real port when ``listen`` asked for port 0)."""
        assert self._server is not None
        return self._server.server_address[:2]  # type: ignore[return-value]

    def _handler(self) -> type[http.server.BaseHTTPRequestHandler]:
        outer = self

        class Handler(http.server.BaseHTTPRequestHandler):
            server_version = "edgeagent"

            def _send(self, code: int, body: bytes, ctype: str = "text/plain; charset=utf-8") -> None:
                self.send_response(code)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                if self.command != "HEAD":
                    self.wfile.write(body)

            def do_GET(self) -> None:  # noqa: N802 - http.server's name
                path = self.path.split("?", 1)[0]
                try:
                    if path == "/metrics":
                        self._send(200, generate_latest(outer.registry), CONTENT_TYPE_LATEST)
                    elif path == "/api/stats":
                        body = dumps(outer.stats()).encode()
                        self._send(200, body, "application/json")
                    elif path == "/":
                        self._send(200, b"edgeagent: /metrics (Prometheus), /api/stats (JSON)\n")
                    else:
                        self._send(404, b"not found: /metrics or /api/stats\n")
                except Exception as exc:  # noqa: BLE001 - a failing read is a 503, never a dead server
                    log.warning("http %s: %s", path, redact(f"{type(exc).__name__}: {exc}"))
                    self._send(503, redact(f"{type(exc).__name__}: {exc}\n").encode())

            do_HEAD = do_GET  # noqa: N815

            def _refuse(self) -> None:
                self.send_response(405)
                self.send_header("Allow", "GET, HEAD")
                self.send_header("Content-Length", "0")
                self.end_headers()

            do_POST = do_PUT = do_DELETE = do_PATCH = _refuse  # noqa: N815

            def log_message(self, *_args: Any) -> None:
                pass  # scrapes every 15 s would flood the journal

        return Handler

    def start(self) -> None:
        try:
            self._server = http.server.ThreadingHTTPServer((self.host, self.port), self._handler())
        except OSError as exc:
            raise ConfigError(f"http.listen: cannot listen on {self.host}:{self.port}: {exc.strerror or exc}") from None
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.5},
                                        name="http-metrics", daemon=True)
        self._thread.start()
        log.info("metrics on http://%s:%d/metrics", *self.address)

    def stop(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None

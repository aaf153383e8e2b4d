"""A webhook is delivered only by a 2xx answer to the POST itself: 301/302/303 are delivery errors that name
the new location (never a bodiless GET counted delivered); 307/308 are followed with the body. A real
``http.server`` receiver on loopback answers from a script of (path -> status, Location)."""

from __future__ import annotations

import http.server
import threading
from collections.abc import Iterator

import pytest

from edgeagent.config import NotifyConfig
from edgeagent.errors import NotifyError
from edgeagent.notify import OutboxSender
from edgeagent.notify.sinks import MAX_REDIRECTS, PermanentError, WebhookSink
from edgeagent.store.db import Store

TOKEN = "Xk9aQ2mZp4Lr8sTv1wYb3nFh"


class Scripted(http.server.ThreadingHTTPServer):
    """Answers each path from ``routes`` (``path -> (status, Location or "")``; unknown paths 200) and
    keeps every request as ``(method, path, body)``."""

    def __init__(self) -> None:
        self.routes: dict[str, tuple[int, str]] = {}
        self.requests: list[tuple[str, str, bytes]] = []
        outer = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def _answer(self) -> None:
                body = self.rfile.read(int(self.headers.get("Content-Length", 0) or 0))
                outer.requests.append((self.command, self.path, body))
                code, location = outer.routes.get(self.path, (200, ""))
                self.send_response(code)
                if location:
                    self.send_header("Location", location)
                self.send_header("Content-Length", "0")
                self.end_headers()

            do_POST = do_GET = _answer  # noqa: N815

            def log_message(self, *_a):
                pass

        super().__init__(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.serve_forever, daemon=True)
        self.thread.start()

    def url(self, path: str) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}{path}"


@pytest.fixture
def scripted() -> Iterator[Scripted]:
    s = Scripted()
    yield s
    s.shutdown()
    s.server_close()


def _sink(url: str) -> WebhookSink:
    return WebhookSink(NotifyConfig(kind="webhook", url=url, timeout_s=2.0), "site", "hook")


@pytest.mark.parametrize("code", [301, 302, 303])
def test_a_body_dropping_redirect_is_a_delivery_error_naming_the_location(scripted, code):
    scripted.routes["/old"] = (code, f"/new/{TOKEN}")
    with pytest.raises(NotifyError) as info:
        _sink(scripted.url("/old")).send({"id": "e1"})
    assert not isinstance(info.value, PermanentError)  # retried, never skipped
    msg = str(info.value)
    assert f"HTTP {code}" in msg and scripted.url("/new/***") in msg and TOKEN not in msg
    assert [(m, p) for m, p, _b in scripted.requests] == [("POST", "/old")]  # no GET to the new location


@pytest.mark.parametrize("code", [307, 308])
def test_a_body_keeping_redirect_is_followed_with_the_body(scripted, code):
    scripted.routes["/old"] = (code, "/new")
    _sink(scripted.url("/old")).send({"id": "e1"})
    assert [(m, p) for m, p, _b in scripted.requests] == [("POST", "/old"), ("POST", "/new")]
    assert scripted.requests[0][2] == scripted.requests[1][2] and b'"id":"e1"' in scripted.requests[1][2]


def test_a_redirect_loop_is_retried_not_skipped(scripted):
    scripted.routes["/a"] = (307, "/b")
    scripted.routes["/b"] = (308, "/a")
    with pytest.raises(NotifyError) as info:
        _sink(scripted.url("/a")).send({"id": "e1"})
    assert not isinstance(info.value, PermanentError) and "redirects" in str(info.value)
    assert len(scripted.requests) == MAX_REDIRECTS + 1


def test_a_302_never_moves_the_cursor(scripted, tmp_path):
    scripted.routes["/hook"] = (302, "/elsewhere")
    with Store.open(tmp_path / "e.db") as store:
        cfg = NotifyConfig(kind="webhook", url=scripted.url("/hook"), name="ops", timeout_s=2.0,
                           backoff_initial_s=0.01, backoff_max_s=0.01)
        sender = OutboxSender.from_config(store, [cfg], "site")
        store.set_sinks([s.name for s in sender.sinks])
        store.raise_alarm("store_failing", "disk full", severity="critical")
        assert sender.drain_once() == 0
        assert store.outbox_sinks()["ops"].pending == 1  # still queued
        assert "302" in sender.progress["ops"].last_error
        scripted.routes["/hook"] = (200, "")
        sender.progress["ops"].next_try = 0.0
        assert sender.drain_once() == 1
        assert store.outbox_sinks()["ops"].pending == 0

"""The sinks: an MQTT broker (paho-mqtt) and an HTTP webhook. Thin I/O edges: every error is a
:class:`~edgeagent.errors.NotifyError` naming the URL with its password masked."""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import socket
import ssl
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
import uuid
from typing import Any, Protocol
from urllib.parse import unquote, urlsplit

from edgeagent import __version__
from edgeagent.config import NotifyConfig
from edgeagent.errors import NotifyError
from edgeagent.notify.events import AGENT_SEGMENT, topic_safe
from edgeagent.redact import mask_url, redact

__all__ = ["Sink", "MqttSink", "WebhookSink", "signature", "verify_signature", "PermanentError", "SIGNATURE_HEADER",
           "TIMESTAMP_HEADER", "REPLAY_WINDOW_S"]

log = logging.getLogger(__name__)

#: The webhook's HMAC header: ``sha256=<hex of HMAC-SHA256(secret, "<timestamp>." + body)>``.
SIGNATURE_HEADER = "X-Edgeagent-Signature"
#: The UNIX time (s, decimal) the request was signed at; part of the signed bytes.
TIMESTAMP_HEADER = "X-Edgeagent-Timestamp"
#: Seconds either side of a receiver's clock a signed timestamp is accepted within (docs/alarms.md).
REPLAY_WINDOW_S = 300.0
#: Redirects with the body (307, 308) followed per delivery at most.
MAX_REDIRECTS = 3


class PermanentError(NotifyError):
    """The sink refused this event for good (an HTTP 4xx): retrying it would block the ones behind it."""


class Sink(Protocol):
    """What the sender needs of a sink."""

    name: str
    cfg: NotifyConfig

    def start(self) -> None: ...

    def send(self, event: dict[str, Any]) -> None: ...

    def wants_state(self) -> bool: ...

    def publish_state(self, camera: str | None, state: dict[str, Any]) -> None: ...

    def close(self) -> None: ...


def _body(obj: dict[str, Any]) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str).encode()


def signature(secret: str, body: bytes, timestamp: int | str) -> str:
    """The value of :data:`SIGNATURE_HEADER`: ``sha256=`` + hex HMAC-SHA256, keyed with ``secret``'s UTF-8 bytes
    (as written in the config, never hex- or base64-decoded), over ``b"<timestamp>." + body`` where
    ``timestamp`` is :data:`TIMESTAMP_HEADER`'s value (UNIX seconds, decimal)."""
    message = str(timestamp).encode("ascii") + b"." + body
    return "sha256=" + hmac.new(secret.encode("utf-8"), message, hashlib.sha256).hexdigest()


def verify_signature(secret: str, body: bytes, timestamp: str, header: str, *, now: float,
                     window_s: float = REPLAY_WINDOW_S) -> bool:
    """What a receiver checks (docs/alarms.md): the signature matches ``timestamp`` and ``body``, and
    ``timestamp`` (UNIX s) is within ``window_s`` seconds of ``now`` (a replayed request is older)."""
    if not timestamp.isdigit() or abs(now - int(timestamp)) > window_s:
        return False
    return hmac.compare_digest(signature(secret, body, timestamp), header)


def _tls_context(cfg: NotifyConfig) -> ssl.SSLContext:
    return ssl.create_default_context(cafile=cfg.ca_file or None)


# --------------------------------------------------------------------------------------------- MQTT


class MqttSink:
    """Events on ``<prefix>/<site>/events`` (QoS 1), retained state on ``<prefix>/<site>/<camera>/state``,
    retained ``online``/``offline`` on ``<prefix>/<site>/availability`` (``offline`` also the last will,
    so the broker says it when the daemon dies). paho reconnects in its own thread."""

    def __init__(self, cfg: NotifyConfig, site: str, name: str):
        self.cfg = cfg
        self.name = name
        self.base = f"{cfg.topic_prefix.rstrip('/')}/{topic_safe(site)}"
        self.availability_topic = f"{self.base}/availability"
        self.events_topic = f"{self.base}/events"
        self._client: Any = None
        self._connected = threading.Event()
        self._state_due = threading.Event()
        self._last_error = ""
        #: Called (from paho's thread) on every successful (re)connection: the sender retries at once
        #: instead of waiting out its backoff.
        self.on_connected: Any = None

    def state_topic(self, camera: str | None) -> str:
        return f"{self.base}/{AGENT_SEGMENT if camera is None else topic_safe(camera)}/state"

    def _make_client(self) -> Any:
        import paho.mqtt.client as mqtt

        parts = urlsplit(self.cfg.url)
        client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"edgeagent-{uuid.uuid4().hex[:12]}",
                             clean_session=True)
        if parts.username is not None:
            client.username_pw_set(unquote(parts.username), unquote(parts.password) if parts.password is not None else None)
        if parts.scheme.lower() == "mqtts":
            client.tls_set_context(_tls_context(self.cfg))
        client.will_set(self.availability_topic, "offline", qos=1, retain=True)
        # paho's own reconnect attempts are cheap (one TCP connect): start at 1 s and cap at 30 s, so a
        # broker that is back is found quickly whatever the sender's (per-event) backoff is.
        client.reconnect_delay_set(min_delay=1, max_delay=max(1, int(min(self.cfg.backoff_max_s, 30))))
        client.on_connect = self._on_connect
        client.on_disconnect = self._on_disconnect
        return client

    def _address(self) -> tuple[str, int]:
        parts = urlsplit(self.cfg.url)
        default = 8883 if parts.scheme.lower() == "mqtts" else 1883
        return parts.hostname or "", parts.port or default

    def _on_connect(self, client: Any, _userdata: Any, _flags: Any, reason_code: Any, _props: Any = None) -> None:
        if getattr(reason_code, "is_failure", False):
            self._last_error = f"broker refused the connection: {reason_code}"
            log.warning("notify %s: %s", self.name, self._last_error)
            return
        client.publish(self.availability_topic, "online", qos=1, retain=True)
        self._connected.set()
        self._state_due.set()  # the broker may have lost the retained states (no persistence): send them again
        log.info("notify %s: connected", self.name)
        if self.on_connected is not None:
            self.on_connected()

    def _on_disconnect(self, _client: Any, _userdata: Any, _flags: Any, reason_code: Any, _props: Any = None) -> None:
        if self._connected.is_set():
            log.warning("notify %s: disconnected (%s); reconnecting", self.name, reason_code)
        self._connected.clear()

    def start(self) -> None:
        """Connect in the background (paho's loop thread keeps reconnecting with backoff)."""
        self._client = self._make_client()
        host, port = self._address()
        self._client.connect_async(host, port, keepalive=30)
        self._client.loop_start()

    def _publish(self, topic: str, payload: bytes | str, *, retain: bool) -> None:
        if self._client is None or not self._connected.is_set():
            raise NotifyError(redact(f"{self.cfg.masked_url}: not connected to the broker{': ' + self._last_error if self._last_error else ''}"))
        info = self._client.publish(topic, payload, qos=1, retain=retain)
        try:
            info.wait_for_publish(timeout=self.cfg.timeout_s)
        except (RuntimeError, ValueError) as exc:
            raise NotifyError(redact(f"{self.cfg.masked_url}: publishing to {topic} failed: {exc}")) from None
        if not info.is_published():
            raise NotifyError(redact(f"{self.cfg.masked_url}: the broker did not acknowledge {topic} within {self.cfg.timeout_s:g} s"))

    def send(self, event: dict[str, Any]) -> None:
        """Publish one event (QoS 1) and wait for the broker's PUBACK; NotifyError otherwise."""
        self._publish(self.events_topic, _body(event), retain=False)

    def wants_state(self) -> bool:
        """True once after each (re)connection: the sender then publishes every camera's state."""
        if self._connected.is_set() and self._state_due.is_set():
            self._state_due.clear()
            return True
        return False

    def publish_state(self, camera: str | None, state: dict[str, Any]) -> None:
        self._publish(self.state_topic(camera), _body(state), retain=True)

    def stats_topic(self, camera: str) -> str:
        return f"{self.base}/{topic_safe(camera)}/stats"

    def publish_stats(self, camera: str, stats: dict[str, Any]) -> None:
        """The camera's retained stats (``stats_interval_s``)."""
        self._publish(self.stats_topic(camera), _body(stats), retain=True)

    def publish_discovery(self, camera: str, site: str) -> None:
        """Home Assistant discovery configs of ``camera`` (retained), with ``homeassistant = true``."""
        from edgeagent import __version__
        from edgeagent.notify.events import discovery_configs

        for topic, config in discovery_configs(camera, site, discovery_prefix=self.cfg.discovery_prefix.rstrip("/"),
                                               state_topic=self.state_topic(camera), stats_topic=self.stats_topic(camera),
                                               availability_topic=self.availability_topic, version=__version__):
            self._publish(topic, _body(config), retain=True)

    def close(self) -> None:
        """Say ``offline`` (retained) and disconnect cleanly (a clean disconnect does not fire the will)."""
        client, self._client = self._client, None
        if client is None:
            return
        try:
            if self._connected.is_set():
                client.publish(self.availability_topic, "offline", qos=1, retain=True).wait_for_publish(timeout=2.0)
        except (RuntimeError, ValueError):
            pass
        finally:
            client.disconnect()
            client.loop_stop()
            self._connected.clear()

    def check(self) -> str:
        """Connect once and wait for the broker's CONNACK (``edgeagent doctor``); NotifyError otherwise."""
        import paho.mqtt.client as mqtt

        result: dict[str, Any] = {}
        done = threading.Event()
        client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"edgeagent-doctor-{uuid.uuid4().hex[:8]}")
        parts = urlsplit(self.cfg.url)
        if parts.username is not None:
            client.username_pw_set(unquote(parts.username), unquote(parts.password) if parts.password is not None else None)
        if parts.scheme.lower() == "mqtts":
            client.tls_set_context(_tls_context(self.cfg))

        def on_connect(_c: Any, _u: Any, _f: Any, rc: Any, _p: Any = None) -> None:
            result["rc"] = rc
            done.set()

        client.on_connect = on_connect
        host, port = self._address()
        try:
            client.connect(host, port, keepalive=10)
        except (OSError, ssl.SSLError) as exc:
            raise NotifyError(redact(f"{self.cfg.masked_url}: cannot connect: {exc}")) from None
        client.loop_start()
        try:
            if not done.wait(self.cfg.timeout_s):
                raise NotifyError(f"{self.cfg.masked_url}: no answer from the broker within {self.cfg.timeout_s:g} s")
            rc = result["rc"]
            if getattr(rc, "is_failure", False):
                raise NotifyError(f"{self.cfg.masked_url}: the broker refused the connection: {rc}")
        finally:
            client.disconnect()
            client.loop_stop()
        return f"{self.cfg.masked_url}: broker accepts the connection"


# --------------------------------------------------------------------------------------------- webhook


class _NoRedirects(urllib.request.HTTPRedirectHandler):
    """Hand every 3xx back to the sink: urllib would turn a POST's 301/302/303 into a bodiless GET."""

    def redirect_request(self, *_args: Any, **_kw: Any) -> None:
        return None


class WebhookSink:
    """One JSON POST per event; signed with ``secret`` (headers :data:`SIGNATURE_HEADER`,
    :data:`TIMESTAMP_HEADER`) when set.

    Only a 2xx answer to the POST itself is delivered. 307/308 are followed with the same body (at most
    :data:`MAX_REDIRECTS`, never from https to http); 301/302/303 (which would drop the body) are delivery
    errors naming the new location, retried like 5xx, 408, 429 and network errors; any other reply is a
    :class:`PermanentError` (logged, and the event skipped for this sink)."""

    def __init__(self, cfg: NotifyConfig, site: str, name: str):
        self.cfg = cfg
        self.name = name
        self.site = site
        self._tls = _tls_context(cfg) if urlsplit(cfg.url).scheme.lower() == "https" else None
        handlers: list[Any] = [_NoRedirects()]
        if self._tls is not None:
            handlers.append(urllib.request.HTTPSHandler(context=self._tls))
        self._opener = urllib.request.build_opener(*handlers)

    def start(self) -> None:
        pass

    def _post(self, url: str, body: bytes, event_id: str) -> tuple[int, str]:
        """``(status, Location header)`` of one POST to ``url`` (redirects not followed)."""
        headers = {"Content-Type": "application/json", "User-Agent": f"edgeagent/{__version__}", "X-Edgeagent-Event": event_id}
        if self.cfg.secret:
            stamp = str(int(time.time()))
            headers[TIMESTAMP_HEADER] = stamp
            headers[SIGNATURE_HEADER] = signature(self.cfg.secret, body, stamp)
        req = urllib.request.Request(url, data=body, headers=headers, method="POST")
        try:
            with self._opener.open(req, timeout=self.cfg.timeout_s) as resp:
                return int(resp.status), ""
        except urllib.error.HTTPError as exc:
            location = exc.headers.get("Location", "") if exc.headers is not None else ""
            exc.close()
            return int(exc.code), location
        except OSError as exc:  # URLError and TimeoutError are OSErrors
            reason = getattr(exc, "reason", exc)
            raise NotifyError(redact(f"{self.cfg.masked_url}: POST failed: {reason}")) from None

    def send(self, event: dict[str, Any]) -> None:
        body, event_id = _body(event), str(event.get("id", ""))
        url = self.cfg.url
        for _hop in range(MAX_REDIRECTS + 1):
            code, location = self._post(url, body, event_id)
            if 200 <= code < 300:
                return
            if code in (301, 302, 303, 307, 308):
                target = urllib.parse.urljoin(url, location) if location else ""
                shown = mask_url(target) if target else "(no Location header)"
                if code in (301, 302, 303):
                    raise NotifyError(f"{self.cfg.masked_url}: receiver redirected the POST with HTTP {code} to "
                                      f"{shown}, which would drop the event's body; not delivered (set [[notify]] "
                                      "url to the new location); will retry")
                old_scheme, new_scheme = urlsplit(url).scheme.lower(), urlsplit(target).scheme.lower()
                if not target or new_scheme not in ("http", "https") or (old_scheme == "https" and new_scheme != "https"):
                    raise NotifyError(f"{self.cfg.masked_url}: receiver redirected with HTTP {code} to {shown}, "
                                      "which is not followed (not http(s), or https to http); will retry")
                url = target
                continue
            if code >= 500 or code in (408, 429):
                raise NotifyError(f"{self.cfg.masked_url}: receiver answered HTTP {code}; will retry")
            raise PermanentError(f"{self.cfg.masked_url}: receiver refused event {event.get('id')} with HTTP {code}")
        raise NotifyError(f"{self.cfg.masked_url}: more than {MAX_REDIRECTS} redirects (last to {mask_url(url)}); "
                          "will retry")

    def wants_state(self) -> bool:
        return False

    def publish_state(self, camera: str | None, state: dict[str, Any]) -> None:
        pass

    def close(self) -> None:
        pass

    def check(self) -> str:
        """Open a TCP (and TLS) connection to the receiver without sending an event (``edgeagent doctor``)."""
        parts = urlsplit(self.cfg.url)
        port = parts.port or (443 if parts.scheme.lower() == "https" else 80)
        try:
            with socket.create_connection((parts.hostname, port), timeout=self.cfg.timeout_s) as sock:
                if self._tls is not None:
                    with self._tls.wrap_socket(sock, server_hostname=parts.hostname):
                        pass
        except (OSError, ssl.SSLError) as exc:
            raise NotifyError(redact(f"{self.cfg.masked_url}: cannot connect: {exc}")) from None
        return f"{self.cfg.masked_url}: receiver reachable"

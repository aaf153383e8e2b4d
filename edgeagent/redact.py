"""Masking of secrets (camera passwords, tokens) in URLs and free text.

A URL's secrets are its userinfo password and the values of query parameters whose name says secret
(:data:`SECRET_PARAMS`): ``rtsp://admin:***@cam/live?token=***``. The URL is parsed, so a password
holding ``@``, ``:``, ``%`` escapes, spaces or non-ASCII letters is masked whole. Free text (log lines,
exception messages) is scanned for URLs the same way; where a URL's end is ambiguous the mask errs on
the side of hiding too much.
"""

from __future__ import annotations

import logging
import re
from urllib.parse import urlsplit, urlunsplit

__all__ = ["mask_url", "redact", "has_secret", "RedactingFilter", "SECRET_PARAMS"]

#: Query parameters whose values are secrets (case-insensitive).
SECRET_PARAMS = frozenset({"password", "passwd", "pass", "pwd", "token", "key", "apikey", "api_key",
                           "secret", "auth", "access_token", "sig", "signature"})

_SCHEME_USER = re.compile(r"(?P<scheme>[a-zA-Z][a-zA-Z0-9+.\-]*://)(?P<user>[^:/@\s]*):")
_QUERY_SECRET = re.compile(r"(?P<key>[?&;](?:" + "|".join(sorted(SECRET_PARAMS, key=len, reverse=True)) + r")=)[^&;#\s]*",
                           re.IGNORECASE)


def _mask_query(query: str) -> str:
    out = []
    for item in query.split("&"):
        name, eq, _value = item.partition("=")
        out.append(f"{name}=***" if eq and name.lower() in SECRET_PARAMS else item)
    return "&".join(out)


def mask_url(url: str) -> str:
    """``url`` with its password and secret query values replaced by ``***``
    (``rtsp://user:***@host:554/path?token=***``); a value that is not a URL is masked as free text."""
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError:
        return redact(url)
    if not parts.scheme or not parts.netloc:
        return redact(url)
    netloc = parts.netloc
    if parts.password is not None:
        host = parts.hostname or ""
        if ":" in host:
            host = f"[{host}]"
        if port is not None:
            host = f"{host}:{port}"
        netloc = f"{parts.username or ''}:***@{host}"
    return urlunsplit((parts.scheme, netloc, parts.path, _mask_query(parts.query), parts.fragment))


def has_secret(url: str) -> bool:
    """True when ``url`` carries a password or a secret query parameter."""
    return mask_url(url) != url


def _mask_userinfo(text: str) -> str:
    out, pos = [], 0
    for m in _SCHEME_USER.finditer(text):
        if m.start() < pos:
            continue
        start = m.end()
        line_end = text.find("\n", start)
        line_end = len(text) if line_end < 0 else line_end
        first_at = text.find("@", start, line_end)
        if first_at < 0:
            continue  # scheme://user:... with no userinfo: a port, not a password
        slash = text.find("/", first_at, line_end)
        end = slash if slash >= 0 else line_end
        last_at = text.rfind("@", first_at, end)
        out.append(text[pos:start])
        out.append("***")
        pos = last_at
    out.append(text[pos:])
    return "".join(out)


def redact(text: str) -> str:
    """Mask every URL password (``scheme://user:***@``) and secret query value (``?token=***``) in ``text``."""
    if "@" in text:
        text = _mask_userinfo(text)
    if "=" in text:
        text = _QUERY_SECRET.sub(lambda m: f"{m['key']}***", text)
    return text


class RedactingFilter(logging.Filter):
    """Logging filter that masks passwords in the formatted message and in exception text."""

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            message = record.getMessage()
        except Exception:  # noqa: BLE001 - a bad format string must not kill logging
            message = str(record.msg)
        record.msg = redact(message)
        record.args = None
        if record.exc_info and record.exc_info[1] is not None:
            import traceback

            record.exc_text = redact("".join(traceback.format_exception(*record.exc_info)).rstrip())
            record.exc_info = None
        return True

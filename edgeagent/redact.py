"""Masking of secrets (camera passwords, tokens) in URLs and free text.

A URL's secrets are (each replaced by ``***``):

- its userinfo: the password of ``user:password@``, and a user-only ``token@`` whole;
- the values of query (``?k=v&...``) and path (``;k=v``) parameters whose name says secret
  (:func:`secret_param`: :data:`SECRET_PARAMS`, ``api-key``, ``x_auth_token``, ``client_secret`` ...);
- opaque path segments (:func:`opaque_segment`): the tokens of webhook URLs such as
  ``hooks.slack.com/services/T000/B000/<secret>`` and ``discord.com/api/webhooks/<id>/<token>``, on any host.

The URL is parsed, so a password holding ``@``, ``:``, ``%`` escapes, spaces or non-ASCII letters is masked
whole. Free text (log lines, exception messages) is scanned for URLs the same way; where a URL's end is
ambiguous the mask errs on the side of hiding too much.
"""

from __future__ import annotations

import logging
import re
from urllib.parse import unquote, urlsplit, urlunsplit

__all__ = ["mask_url", "redact", "has_secret", "RedactingFilter", "SECRET_PARAMS", "secret_param", "opaque_segment"]

#: Parameter names whose values are secrets (case-insensitive, ``-`` read as ``_``).
SECRET_PARAMS = frozenset({"password", "passwd", "pass", "pwd", "token", "key", "apikey", "api_key",
                           "secret", "auth", "access_token", "sig", "signature", "authorization", "credentials"})
#: A parameter whose (normalised) name ends with one of these is secret too (``x_api_key``, ``auth_token``).
_SECRET_SUFFIXES = ("token", "secret", "password", "passwd", "key", "sig", "signature", "auth")

# A scheme is at most 32 characters here: an unbounded run made each of these scans quadratic in a long
# word (a 40 000-character one took 3 s; a 70 000-character camera name stalled the heartbeat for 42 s).
_SCHEME = r"[a-zA-Z][a-zA-Z0-9+.\-]{0,31}://"
_SCHEME_USER = re.compile(r"(?P<scheme>" + _SCHEME + r")(?P<user>[^:/@\s]*):")
_PARAM = re.compile(r"(?P<lead>[?&;])(?P<name>[A-Za-z0-9_.\-]+)=(?P<value>[^&;#\s]*)")
_URL = re.compile(_SCHEME + r"[^\s\"'<>]+")
_ALNUM_RUN = re.compile(r"[A-Za-z0-9]{16,}")
_TOKEN_CHARS = re.compile(r"[A-Za-z0-9._~+=\-]{32,}")


def secret_param(name: str) -> bool:
    """True when a URL parameter called ``name`` carries a secret (``token``, ``API-Key``, ``x_auth_token``)."""
    norm = name.lower().replace("-", "_")
    return norm in SECRET_PARAMS or norm.endswith(_SECRET_SUFFIXES)


def opaque_segment(segment: str) -> bool:
    """True when a URL path segment looks like a token rather than a name: a run of 16 or more letters and
    digits holding both, or 32 or more token characters (base64url, hex). ``Streaming``, ``101``,
    ``h264Preview_01_main`` and long all-digit ids are names; ``B07QZ8R1ZRG`` ``XkD93Jz...`` tokens."""
    seg = unquote(segment)
    for run in _ALNUM_RUN.findall(seg):
        if any(ch.isdigit() for ch in run) and any(ch.isalpha() for ch in run):
            return True
    return bool(_TOKEN_CHARS.fullmatch(seg)) and not seg.isdigit()


def _mask_params(text: str, lead: str) -> str:
    """``k=v`` items after ``lead`` (``?``-split query or ``;`` path parameters) with secret values masked."""
    out = []
    for item in text.split(lead):
        name, eq, _value = item.partition("=")
        out.append(f"{name}=***" if eq and secret_param(name) else item)
    return lead.join(out)


def _mask_path(path: str) -> str:
    segments = []
    for seg in path.split("/"):
        head, semi, params = seg.partition(";")
        head = "***" if opaque_segment(head) else head
        segments.append(head + (semi + _mask_params(params, ";") if semi else ""))
    return "/".join(segments)


def _mask_parts(url: str) -> str | None:
    """The masked URL, or None when ``url`` does not parse as one."""
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError:
        return None
    if not parts.scheme or not parts.netloc:
        return None
    netloc = parts.netloc
    if "@" in netloc:
        host = parts.hostname or ""
        if ":" in host:
            host = f"[{host}]"
        if port is not None:
            host = f"{host}:{port}"
        user = f"{parts.username or ''}:***" if parts.password is not None else "***"
        netloc = f"{user}@{host}"
    return urlunsplit((parts.scheme, netloc, _mask_path(parts.path), _mask_params(parts.query, "&"),
                       parts.fragment))


def mask_url(url: str) -> str:
    """``url`` with every secret replaced by ``***`` (``rtsp://user:***@host:554/path?token=***``,
    ``https://hooks.slack.com/services/T0001/B0001/***``); a value that is not a URL is masked as free text."""
    masked = _mask_parts(url)
    return redact(url) if masked is None else masked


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
    """Mask every URL secret in ``text``: passwords (``scheme://user:***@``), user-only tokens, secret
    parameter values (``?token=***``, ``;key=***``) and opaque path segments (:func:`mask_url`)."""
    if "@" in text:
        text = _mask_userinfo(text)
    if "=" in text:
        text = _PARAM.sub(lambda m: f"{m['lead']}{m['name']}=***" if secret_param(m["name"]) else m[0], text)
    if "://" in text:
        text = _URL.sub(lambda m: _mask_parts(m[0]) or m[0], text)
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

"""One error class per area, each with a message a user can act on.

Every message passes through :func:`edgeagent.redact.redact` so that a camera password can never reach a
log line, a terminal or a traceback through an exception.
"""

from __future__ import annotations

from edgeagent.redact import redact

__all__ = [
    "EdgeAgentError",
    "BadInputError",
    "ConfigError",
    "SurveyError",
    "BundleError",
    "ModelError",
    "PointmapUnavailable",
    "StreamError",
    "RetrievalError",
    "StoreError",
    "ExportError",
    "SimError",
    "NotifyError",
    "SiteModelError",
    "ProgressError",
]


class EdgeAgentError(Exception):
    """Base class of every error edgeagent raises on purpose; the CLI prints it as one line."""

    #: CLI exit code: 1 runtime failure, 2 bad input.
    exit_code = 1

    def __init__(self, message: str):
        super().__init__(redact(str(message)))

    def __str__(self) -> str:
        return redact(super().__str__())


class BadInputError(EdgeAgentError):
    """Bad arguments, files or values given by the user (exit 2)."""

    exit_code = 2


class ConfigError(BadInputError):
    """The configuration file is missing, malformed or holds bad values."""

    def __init__(self, message: str, problems: list[str] | None = None):
        self.problems = [redact(p) for p in (problems or [])]
        super().__init__(message)


class SurveyError(EdgeAgentError):
    """Building, importing or loading a reference bundle failed."""


class BundleError(SurveyError):
    """A reference bundle is missing, corrupt or not one (bad input: exit 2), naming the file."""

    exit_code = 2


class ModelError(BadInputError):
    """A pointmap or descriptor model is missing, corrupt or off-contract."""


class PointmapUnavailable(ModelError):
    """A pointmap server did not answer (``kind``: refused, timeout, server_error, unloaded, busy): the
    frame path falls back (``registration.fallback``) instead of recording a model failure."""

    def __init__(self, message: str, kind: str = "refused"):
        super().__init__(message)
        self.kind = kind


class StreamError(EdgeAgentError):
    """A camera stream cannot be opened or read."""


class RetrievalError(EdgeAgentError):
    """Global descriptors could not be computed or queried."""


class StoreError(EdgeAgentError):
    """The SQLite database could not be opened, migrated or written."""


class ExportError(EdgeAgentError):
    """A site cloud could not be exported."""


class SimError(EdgeAgentError):
    """The synthetic site could not be generated or read."""


class NotifyError(EdgeAgentError):
    """A notification sink (MQTT broker, webhook receiver) could not be reached or refused an event;
    the message names the sink's URL with its password masked."""


class SiteModelError(EdgeAgentError):
    """The live site model (edgeagent.sitemodel) could not be built, loaded or compared: a grid that does
    not match the stored one, a baseline that cannot be read, a time that is not one."""


class ProgressError(BadInputError):
    """Progress against a BIM model (edgeagent.progress) could not be measured: an IFC file that cannot be
    opened, holds no building elements, or cannot be placed in the site frame (no IfcMapConversion to the
    site frame and no ``[progress] ifc_to_site``); the message names the file and the reason."""

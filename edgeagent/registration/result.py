"""The registration result record, re-exported from :mod:`edgeagent.records` (where it lives, below the
stages, so that the store, the monitor and the site model can name it)."""

from __future__ import annotations

from edgeagent.records import RegistrationResult, Status

__all__ = ["RegistrationResult", "Status"]

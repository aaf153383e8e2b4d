"""The one writer of a reference bundle's manifest, ``REF/reference.json`` (a foundation module).

Every stage that writes the manifest goes through here: ``survey build`` / ``survey import`` / the
fabricated bundles (:func:`edgeagent.survey.bundle.write_bundle`, a whole new document),
:func:`edgeagent.survey.bundle.update_manifest` (some fields changed, then sealed) and ``survey describe`` (:func:`edgeagent.retrieval.index.build_index`, the ``descriptor``
entry), and the retrieval bench's toy bundles. Writes are atomic: the document goes to a temporary file
in the bundle's folder, is flushed to disk and renamed onto ``reference.json``, so a reader (the daemon
starting, a concurrent ``survey describe``) sees the old manifest or the new one, never half of one.
Sealing the bundle (``checksums.json``) stays with the survey stage, which owns the bundle's layout.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
from pathlib import Path
from typing import Any

from edgeagent.errors import BadInputError, EdgeAgentError
from edgeagent.jsonio import json_default

__all__ = ["MANIFEST_NAME", "write_manifest", "update_manifest_fields"]

#: The manifest's file name inside a bundle folder.
MANIFEST_NAME = "reference.json"


def write_manifest(ref_dir: str | os.PathLike, doc: dict[str, Any]) -> Path:
    """Write ``doc`` as ``ref_dir/reference.json`` (indented JSON, numpy values and paths converted by
    :func:`edgeagent.jsonio.json_default`), atomically; returns the manifest's path. An OSError (a full
    disk, a read-only folder) propagates with the temporary file removed."""
    mpath = Path(ref_dir) / MANIFEST_NAME
    text = json.dumps(doc, indent=2, default=json_default) + "\n"
    # os.open with 0o666: the umask gives the mode, as for the bundle's other files (mkstemp would make 0600).
    tmp = mpath.with_name(f".{MANIFEST_NAME}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, mpath)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return mpath


def update_manifest_fields(ref_dir: str | os.PathLike, error: type[EdgeAgentError] = BadInputError,
                           **fields: Any) -> dict[str, Any]:
    """Re-read ``ref_dir/reference.json``, set ``fields`` (top-level keys) and write it back with
    :func:`write_manifest`; returns the new document. Reading right before writing keeps what another
    stage wrote meanwhile. A missing or unreadable manifest raises ``error`` naming the file."""
    mpath = Path(ref_dir) / MANIFEST_NAME
    try:
        doc = json.loads(mpath.read_text())
    except (OSError, ValueError) as exc:
        raise error(f"{mpath}: unreadable manifest ({exc})") from None
    if not isinstance(doc, dict):
        raise error(f"{mpath}: unreadable manifest (not a JSON object)")
    doc.update(fields)
    write_manifest(mpath.parent, doc)
    return doc

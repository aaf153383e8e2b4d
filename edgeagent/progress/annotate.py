"""The annotated IFC: a copy of the as-planned file with ``Pset_EdgeagentProgress`` on every judged element.

:func:`annotate_ifc` opens the input with ifcopenshell, adds (or edits) the property set through
``ifcopenshell.api.pset`` on each element that has a status (Status, ObservedFraction, SeenFraction, LastSeen as
ISO 8601 UTC text, Cameras as a comma list, PlannedDate as an IfcDate, absent when the element has none,
BehindPlan as an IfcLogical: TRUE, FALSE or UNKNOWN for the report's null, Reason as text: ``hollow``,
``enclosed``, ``low top`` for a not-built element whose surface something else occupies, empty for none) and writes the copy atomically (a
temp file in the same folder, then a rename); the input file is never written.
"""

from __future__ import annotations

import os
import tempfile
import time as _time
from collections.abc import Iterable
from pathlib import Path

from edgeagent.errors import ProgressError
from edgeagent.progress.status import ElementStatus

__all__ = ["PSET", "pset_values", "annotate_ifc"]

#: The property set's name.
PSET = "Pset_EdgeagentProgress"


def iso_utc(t: float | None) -> str:
    """UNIX s as ISO 8601 UTC text (``2026-12-24T04:55:00Z``); empty for none."""
    return "" if t is None else _time.strftime("%Y-%m-%dT%H:%M:%SZ", _time.gmtime(t))


def pset_values(e: ElementStatus) -> dict[str, object]:
    """The property set's values for one element (pure). ObservedFraction is -1 when nothing was seen (IFC
    has no null real; the Status says ``unseen``). PlannedDate is the ISO date or None (no property),
    BehindPlan True, False or None (written as IfcLogical UNKNOWN): :func:`annotate_ifc` types them. Reason
    is the report's reason (temporary work in the element's place), empty for none (as LastSeen)."""
    return {"Status": e.status,
            "ObservedFraction": -1.0 if e.observed_fraction is None else float(e.observed_fraction),
            "SeenFraction": float(e.seen_fraction),
            "LastSeen": iso_utc(e.last_seen),
            "Cameras": ",".join(e.cameras),
            "PlannedDate": e.planned_date,
            "BehindPlan": e.behind_plan,
            "Reason": e.reason or ""}


def annotate_ifc(src: str | Path, out: str | Path, statuses: Iterable[ElementStatus]) -> Path:
    """Write ``out``: ``src`` with :data:`PSET` on every element of ``statuses`` (matched by GlobalId)."""
    import ifcopenshell
    import ifcopenshell.api.pset
    import ifcopenshell.util.element

    src, out = Path(src), Path(out)
    if out.resolve() == src.resolve():
        raise ProgressError(f"--out {out}: the annotated copy must not overwrite the input IFC")
    if not out.parent.is_dir():
        raise ProgressError(f"--out {out}: folder {out.parent} does not exist")
    try:
        f = ifcopenshell.open(str(src))
    except Exception as exc:  # noqa: BLE001 - ifcopenshell raises several kinds
        raise ProgressError(f"{src}: cannot open as IFC ({exc})") from None
    for e in statuses:
        try:
            product = f.by_guid(e.global_id)
        except RuntimeError:
            raise ProgressError(f"{src}: no element with GlobalId {e.global_id!r} to annotate") from None
        existing = ifcopenshell.util.element.get_psets(product).get(PSET)
        pset = f.by_id(existing["id"]) if existing else ifcopenshell.api.pset.add_pset(f, product=product, name=PSET)
        values = pset_values(e)
        # Typed here, as the api would make text of a date and cannot write an unknown logical.
        if values["PlannedDate"] is not None:
            values["PlannedDate"] = f.create_entity("IfcDate", values["PlannedDate"])
        values["BehindPlan"] = f.create_entity("IfcLogical", "UNKNOWN" if e.behind_plan is None else bool(e.behind_plan))
        ifcopenshell.api.pset.edit_pset(f, pset=pset, properties=values)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    os.close(fd)
    try:
        f.write(tmp)
        os.replace(tmp, out)
    except OSError as exc:
        raise ProgressError(f"{out}: could not write the annotated IFC ({exc})") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out

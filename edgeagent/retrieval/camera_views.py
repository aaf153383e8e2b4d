"""Which survey images a camera's frame is matched against, kept per camera while its view holds.

:class:`CameraViews` is the retrieval stage as the daemon (and ``edgeagent register``) uses it: for each
frame of a camera it returns the survey images to register against (best first), retrieving only when
needed. A frame whose small grey thumbnail correlates with the last described frame's (the camera did
not move) costs no descriptor; otherwise the frame's global descriptor is compared with the cached choice
(:class:`~edgeagent.retrieval.retriever.ViewCache`: ``retrieval.reretrieve_below`` and
``retrieval.view_change_below``), and a new top-k retrieval runs only when the view moved. A registration
that failed with the cached images drops the choice (:meth:`CameraViews.forget`).

Each camera's entries are touched only by that camera's tick (the daemon never runs two ticks of one
camera at once), so no lock is needed across cameras.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from edgeagent.retrieval.retriever import ViewCache, view_thumbnail

if TYPE_CHECKING:
    from edgeagent.retrieval.retriever import Retriever

__all__ = ["CameraViews", "ViewPick"]

log = logging.getLogger("edgeagent.retrieval")


@dataclass(frozen=True)
class ViewPick:
    """The survey images for one frame (best first) and, when retrieval ran for it, the frame's descriptor
    (``descriptor``; None when the cached choice was reused)."""

    names: list[str]
    descriptor: np.ndarray | None = None

    @property
    def retrieved(self) -> bool:
        return self.descriptor is not None


class CameraViews:
    """Per-camera survey-image choice over a :class:`~edgeagent.retrieval.retriever.Retriever`.

    ``reretrieve_below`` and ``view_change_below``: the ``[retrieval]`` keys of the same names
    (:class:`~edgeagent.retrieval.retriever.ViewCache`).
    """

    def __init__(self, retriever: Retriever, *, reretrieve_below: float = 0.85, view_change_below: float = 0.85):
        self.retriever = retriever
        self.cache = ViewCache(retriever.matrix, retriever.names, reretrieve_below, view_change_below)
        self._names: dict[str, list[str]] = {}
        #: Ticks per camera whose frame showed the view last described: no descriptor, no retrieval.
        self.same_view: dict[str, int] = {}

    def pick(self, camera: str, frame_rgb: np.ndarray, *, rerank: bool = True) -> ViewPick:
        """The survey images to register ``camera``'s frame (h,w,3 uint8 RGB) against, best first.

        ``rerank=False``: cosine ranking only (pnp ranks the views by its own matches, then calls
        :meth:`confirm`). Raises :class:`~edgeagent.errors.RetrievalError` when the descriptor or the
        query fails (the camera's choice is dropped first).
        """
        names = self._names.get(camera, [])
        thumb = view_thumbnail(frame_rgb)
        if names and self.cache.same_view(camera, thumb):
            self.same_view[camera] = self.same_view.get(camera, 0) + 1
            return ViewPick(list(names))
        try:
            desc = self.retriever.describe(frame_rgb)
            self.cache.remember_view(camera, thumb)
            decision = self.cache.check(camera, desc)
            if not (decision.retrieve or not names):
                return ViewPick(list(names))
            cands = self.retriever.query(frame_rgb, desc) if rerank else self.retriever.rank(desc)
        except Exception:
            self._names.pop(camera, None)
            raise
        names = [c.name for c in cands]
        self._names[camera] = names
        if names:
            self.cache.choose(camera, names[0], desc)
        if decision.view_changed:
            log.info("camera %s: view changed, now matched to %s", camera, names[:1])
        return ViewPick(list(names), desc)

    def confirm(self, camera: str, pick: ViewPick, used: str | None) -> None:
        """The registration of a freshly retrieved frame matched ``used`` best: cache it as ``camera``'s
        view and try it first from now on (nothing when the pick reused the cache or ``used`` is not in it)."""
        if pick.descriptor is None or used is None or used not in pick.names:
            return
        self.cache.choose(camera, used, pick.descriptor)
        self._names[camera] = [used] + [n for n in pick.names if n != used]

    def forget(self, camera: str) -> None:
        """Drop ``camera``'s choice (its registration failed: the view may have moved): retrieve next time."""
        self.cache.forget(camera)
        self._names.pop(camera, None)

    def names(self, camera: str) -> list[str]:
        """``camera``'s current survey images (best first; empty before its first retrieval)."""
        return list(self._names.get(camera, []))

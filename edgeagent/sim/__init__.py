"""sim stage (docs/sim.md): the synthetic construction site with ground truth, and the simulated
pointmap model that the benchmark and the demo use (never presented as a network). See docs/sim.md.

imports: pointmap, survey (and the foundation); used by: bench, commands, and the pointmap registry by name (``simulated``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from edgeagent.sim.generate import generate
from edgeagent.sim.pointmap_model import SimTruth, SimulatedPointmap

if TYPE_CHECKING:
    from edgeagent.config import PointmapConfig

__all__ = ["generate", "SimulatedPointmap", "SimTruth", "simulated_source"]


def simulated_source(cfg: PointmapConfig) -> SimulatedPointmap:
    """The ``simulated`` entry of the pointmap registry (:data:`edgeagent.pointmap.base.SOURCES`): the
    simulated model of the site at ``[pointmap] sim_dir`` (SimError naming ``sim.json`` if unreadable)."""
    return SimulatedPointmap(cfg.sim_dir)

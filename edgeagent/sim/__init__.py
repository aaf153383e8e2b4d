"""sim stage (DESIGN.md §9): the synthetic construction site with ground truth, and the simulated
pointmap model that the benchmark and the demo use (never presented as a network). See docs/sim.md."""

from __future__ import annotations

from edgeagent.sim.generate import generate
from edgeagent.sim.pointmap_model import SimTruth, SimulatedPointmap

__all__ = ["generate", "SimulatedPointmap", "SimTruth"]

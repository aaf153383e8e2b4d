"""sim stage (DESIGN.md §9): the synthetic construction site with ground truth, and the simulated
pointmap model that the benchmark and the demo use (never presented as a network)."""

from __future__ import annotations

from edgeagent.sim.generate import generate

__all__ = ["generate"]

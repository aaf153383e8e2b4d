"""densify room: a dense, coloured cloud for a registered frame without a network (multi-view stereo).

imports: the foundation (geometry), pointmap, survey, registration; used by: agent, bench.
:mod:`~edgeagent.densify.planesweep` is the pure plane-sweep stereo (arrays in, a depth map out).
"""

from edgeagent.densify.planesweep import DepthMap, SweepParams, View, plane_sweep, to_grey

__all__ = ["DepthMap", "SweepParams", "View", "plane_sweep", "to_grey"]

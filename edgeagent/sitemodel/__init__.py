"""The live site model: a voxel map of the site frame fused from accepted clouds, and its changes (docs/sitemodel.md).

- :mod:`edgeagent.sitemodel.grid`: the voxel grid and ray carving (pure);
- :mod:`edgeagent.sitemodel.model`: :class:`SiteModel`, log-odds occupancy with first/last seen and cameras;
- :mod:`edgeagent.sitemodel.changes`: added/removed voxels against a baseline, clustered into regions (pure);
- :mod:`edgeagent.sitemodel.persist`: the model to and from the database, and building it from stored clouds.
"""

from edgeagent.sitemodel.changes import ChangeParams, ChangeRegion, Changes, extract_changes
from edgeagent.sitemodel.grid import Grid
from edgeagent.sitemodel.model import FuseReport, SiteModel, SiteModelParams

__all__ = ["ChangeParams", "ChangeRegion", "Changes", "FuseReport", "Grid", "SiteModel", "SiteModelParams",
           "extract_changes"]

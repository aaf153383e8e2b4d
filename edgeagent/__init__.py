"""edgeagent: registered, metric 3D point clouds of a construction site from its surveillance cameras."""

__version__ = "0.1.0"
__all__ = ["__version__"]

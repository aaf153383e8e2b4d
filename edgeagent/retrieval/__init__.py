"""retrieval stage (docs/retrieval.md; its room and arrows: docs/architecture.md).

imports: pointmap (and the foundation); used by: survey, agent, oneshot, bench.
"""

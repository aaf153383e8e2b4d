"""survey stage (docs/survey.md; its room and arrows: docs/architecture.md).

imports: pointmap, retrieval (and the foundation); used by: registration, export, sim, agent, oneshot, commands, bench.
"""

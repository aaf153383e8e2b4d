"""pointmap stage (docs/pointmap.md; its room and arrows: docs/architecture.md).

imports: the foundation only (the simulated model is a plug-in named by string in ``base.SOURCES``); used by: retrieval, survey, registration, sim, agent, oneshot, commands, bench.
"""

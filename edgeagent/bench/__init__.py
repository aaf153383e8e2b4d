"""bench stage (the figures and their commands: README.md "Measured figures" and each docs/*.md "Figures"; room and arrows: docs/architecture.md).

imports: the stages, agent, sim, oneshot (and the foundation); used by: commands (``edgeagent bench NAME``, by name).
"""

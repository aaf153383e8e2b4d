"""bench stage (see DESIGN.md §2).

imports: the stages, agent, sim, oneshot (and the foundation); used by: commands (``edgeagent bench NAME``, by name).
"""

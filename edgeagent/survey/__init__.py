"""survey stage (see DESIGN.md §2).

imports: pointmap, retrieval (and the foundation); used by: registration, export, sim, agent, oneshot, commands, bench.
"""

"""retrieval stage (see DESIGN.md §2).

imports: pointmap (and the foundation); used by: survey, agent, oneshot, bench.
"""

"""retrieval stage (see DESIGN.md §2)."""

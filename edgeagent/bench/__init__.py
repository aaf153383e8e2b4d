"""bench stage (see DESIGN.md §2)."""

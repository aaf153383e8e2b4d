"""pointmap stage (see DESIGN.md §2)."""

"""registration stage (see DESIGN.md §2)."""

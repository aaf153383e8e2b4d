"""capture stage (see DESIGN.md §2)."""

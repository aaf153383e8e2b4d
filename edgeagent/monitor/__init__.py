"""monitor stage (see DESIGN.md §2)."""

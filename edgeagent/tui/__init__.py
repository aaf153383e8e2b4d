"""tui stage (see DESIGN.md §2)."""

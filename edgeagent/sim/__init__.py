"""sim stage (see DESIGN.md §2)."""

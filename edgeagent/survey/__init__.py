"""survey stage (see DESIGN.md §2)."""

"""tui stage: the Textual dashboard (docs/dashboard.md; its room and arrows: docs/architecture.md)."""

"""SQLite store: schema, migrations, cloud blobs, retention (DESIGN.md §6)."""

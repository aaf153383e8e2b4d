"""Progress against the BIM model: the as-planned IFC's building elements held against the live site model
(docs/progress.md). ``ifc.py`` reads and places the elements, ``status.py`` decides each one's status (pure),
``report.py`` loads the stored model and writes the table, JSON and CSV."""

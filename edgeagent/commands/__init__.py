"""One module per top-level command: ``HELP``, ``configure(parser)``, ``main(args) -> int``.

Keep imports at the top of these modules light (no numpy/open3d/pycolmap): import inside ``main``.
"""

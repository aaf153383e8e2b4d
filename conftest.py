"""Root conftest: shared fixture modules, one per area, so that areas do not edit one file, and the skip
allow-list (tests/skip_allowlist.py): a run with a skip that is not on it fails."""

pytest_plugins = [
    "tests.skip_allowlist",
    "tests.fixtures.sim",
    "tests.fixtures.survey",
    "tests.fixtures.store",
    "tests.fixtures.rtsp",
    "tests.fixtures.pointmap",
    "tests.fixtures.triton",
    "tests.fixtures.logging_state",
]

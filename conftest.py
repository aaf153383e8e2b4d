"""Root conftest: shared fixture modules, one per area, so that areas do not edit one file."""

pytest_plugins = [
    "tests.fixtures.sim",
    "tests.fixtures.survey",
    "tests.fixtures.store",
    "tests.fixtures.rtsp",
    "tests.fixtures.pointmap",
]

"""fit_columns: a table's columns are as wide as its cells as soon as the rows are added (not on its next idle)."""

from __future__ import annotations

import asyncio

from rich.text import Text
from textual.app import App
from textual.widgets import DataTable

from edgeagent.tui.components.fit import fit_columns


def test_columns_fit_their_cells_before_the_table_is_idle():
    widths: dict[str, int] = {}

    class One(App):
        def compose(self):
            yield DataTable()

        def on_mount(self) -> None:
            t = self.query_one(DataTable)
            t.add_column("Raised (UTC)", key="raised")
            t.add_column("Message", key="message")
            rows = [(Text("2027-01-15 07:59:40"), Text("3 registrations rejected in a row"))]
            t.add_row(*rows[0])
            fit_columns(t, ["raised", "message"], rows)
            widths.update({str(k.value): c.content_width for k, c in t.columns.items()})  # before any idle

    async def run() -> None:
        async with One().run_test() as pilot:
            await pilot.pause()

    asyncio.run(run())
    assert widths == {"raised": 19, "message": 33}

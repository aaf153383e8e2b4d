"""Column widths of a DataTable set when its rows are, not on its next idle."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from rich.text import Text
from textual.widgets import DataTable
from textual.widgets.data_table import ColumnKey


def fit_columns(table: DataTable, keys: Sequence[str], rows: Iterable[Sequence[Text | str]]) -> None:
    """Widen ``table``'s columns ``keys`` to their labels and the cells of ``rows`` (what was just added or
    updated). Textual measures new rows on the table's next Idle event; a frame drawn in between showed every
    cell cut to its label's width (the snapshots caught it one run in three). Columns never narrow here."""
    widths = {k: 0 for k in keys}
    for row in rows:
        for k, cell in zip(keys, row, strict=True):
            widths[k] = max(widths[k], cell.cell_len if isinstance(cell, Text) else Text(str(cell)).cell_len)
    for k, w in widths.items():
        column = table.columns.get(ColumnKey(k))
        if column is not None:
            column.content_width = max(column.content_width, w, column.label.cell_len)

"""Read-only tables of results: text left, numbers right in a monospaced face, flagged rows
marked with a symbol as well as a colour."""

from __future__ import annotations

from collections.abc import Sequence

from PySide6.QtCore import Qt
from PySide6.QtGui import QColor, QFont
from PySide6.QtWidgets import QAbstractItemView, QHeaderView, QTableWidget, QTableWidgetItem

from app.theme import current_theme

_MONO = QFont("DejaVu Sans Mono")


def result_table(columns: Sequence[str], stretch_last: bool = False) -> QTableWidget:
    table = QTableWidget(0, len(columns))
    table.setHorizontalHeaderLabels(list(columns))
    table.verticalHeader().setVisible(False)
    table.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
    table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
    table.setAlternatingRowColors(False)
    header = table.horizontalHeader()
    header.setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
    header.setStretchLastSection(stretch_last)
    return table


def fill_table(
    table: QTableWidget,
    rows: Sequence[Sequence[str]],
    *,
    numeric: Sequence[int] = (),
    status: Sequence[str | None] | None = None,
) -> None:
    """Replace the table's rows; ``numeric`` columns are right-aligned and monospaced;
    ``status`` per row ("good"/"warn"/"bad"/None) colours that row's text."""
    theme = current_theme()
    table.setUpdatesEnabled(False)
    try:
        table.setRowCount(len(rows))
        numeric = set(numeric)
        for r, cells in enumerate(rows):
            color = QColor(theme.status_color(status[r])) if status and status[r] else None
            for c, text in enumerate(cells):
                item = QTableWidgetItem(str(text))
                if c in numeric:
                    item.setTextAlignment(
                        Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter
                    )
                    item.setFont(_MONO)
                if color is not None:
                    item.setForeground(color)
                    font = item.font()
                    font.setBold(True)
                    item.setFont(font)
                table.setItem(r, c, item)
    finally:
        table.setUpdatesEnabled(True)
    table.resizeColumnsToContents()


def cell_texts(table: QTableWidget) -> list[list[str]]:
    """Everything a table shows, for tests and exports."""
    return [
        [table.item(r, c).text() if table.item(r, c) else "" for c in range(table.columnCount())]
        for r in range(table.rowCount())
    ]

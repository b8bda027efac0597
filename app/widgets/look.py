"""What the tool windows add to the field theme: check boxes and radio buttons large enough
to hit with gloves, and number boxes without the tiny arrow buttons (type, or use the arrow
keys and Page Up/Down)."""

from __future__ import annotations

from PySide6.QtWidgets import QAbstractSpinBox, QWidget

TOOL_STYLE = """
QCheckBox, QRadioButton { spacing: 10px; min-height: 30px; }
QCheckBox::indicator, QRadioButton::indicator { width: 22px; height: 22px; }
QTableView::indicator { width: 22px; height: 22px; }
"""


def polish(window: QWidget) -> None:
    """Apply the tool look to ``window`` and everything in it (call after building it)."""
    window.setStyleSheet(TOOL_STYLE)
    for box in window.findChildren(QAbstractSpinBox):
        box.setButtonSymbols(QAbstractSpinBox.ButtonSymbols.NoButtons)
        box.setMinimumWidth(110)

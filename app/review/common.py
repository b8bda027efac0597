"""What the review's pages share: the banner, its style, number formatting."""

from __future__ import annotations

import numpy as np
from PySide6.QtWidgets import (
    QLabel,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from app.widgets.tables import result_table
from core.units import format_length

BANNER = "Review — read-only"
#: Raw angle traces show at most this much of a posture (postures are a few seconds).
TRACE_WINDOW_S = 120.0

REVIEW_STYLE = """
QLabel#ReviewBanner { border: 3px solid #8a5a00; background: #fff4d6; color: #000000;
    font-size: 15pt; font-weight: 700; padding: 8px 12px; }
"""


def signed(value: float, decimals: int = 3) -> str:
    """A difference: with its sign (true minus), “0” when it rounds to nothing."""
    if value is None or not np.isfinite(value):
        return "—"
    text = fmt(value, decimals)
    if float(text.replace("−", "-")) == 0:
        return fmt(0.0, decimals)
    return text if text.startswith("−") else f"+{text}"


def fmt(value: float, decimals: int = 3) -> str:
    """A number for a table: fixed decimals, a true minus, never “−0.00”; — when missing."""
    if value is None or not np.isfinite(value):
        return "—"
    return format_length(float(value), "mm", decimals, with_unit=False)


class ReviewPage(QWidget):
    def __init__(self, title: str, parent=None):
        super().__init__(parent)
        self.layout_ = QVBoxLayout(self)
        self.layout_.setContentsMargins(8, 0, 0, 0)
        self.title = QLabel(title)
        self.title.setObjectName("PageTitle")
        self.title.setWordWrap(True)
        self.layout_.addWidget(self.title)
        self.subtitle = QLabel()
        self.subtitle.setObjectName("PageHint")
        self.subtitle.setWordWrap(True)
        self.layout_.addWidget(self.subtitle)


def add_comparison(page, row, left, button_text: str, note_text: str) -> None:
    """Finish a re-solve tab as every review page lays it out: the settings (``left``) with
    the re-solve button under them, and beside them the stored and re-solved results
    compared. Sets ``page.resolve_button``, ``page.compare_note`` and ``page.compare``."""
    page.resolve_button = QPushButton(button_text)
    page.resolve_button.setObjectName("Primary")
    left.addWidget(page.resolve_button)
    left.addStretch(1)
    row.addLayout(left, 2)
    right = QVBoxLayout()
    page.compare_note = QLabel(note_text)
    page.compare_note.setWordWrap(True)
    right.addWidget(page.compare_note)
    page.compare = result_table(("", "Stored", "Re-solved", "Change"), True)
    right.addWidget(page.compare, 1)
    row.addLayout(right, 3)

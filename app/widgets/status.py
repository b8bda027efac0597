"""Status indicators: labels with a word and a symbol, quality gates, the step navigator."""

from __future__ import annotations

from dataclasses import dataclass

from PySide6.QtCore import QSize, Qt, Signal
from PySide6.QtGui import QColor, QFont
from PySide6.QtWidgets import (
    QGridLayout,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QWidget,
)

from app.theme import STATUS_SYMBOL, current_theme

GATE_WORDS = {"good": "PASS", "warn": "CHECK", "bad": "FAIL", "idle": "—"}
STEP_SYMBOLS = {"done": "✔", "todo": "○", "blocked": "✖", "outdated": "⚠"}


def set_status(label: QLabel, status: str, text: str) -> None:
    """Show ``text`` with the symbol and colour of ``status`` (good / warn / bad / idle)."""
    label.setText(f"{STATUS_SYMBOL.get(status, '')} {text}".strip())
    label.setProperty("status", status)
    label.style().unpolish(label)
    label.style().polish(label)


@dataclass(frozen=True)
class Gate:
    """One live quality check shown to the crew."""

    name: str
    value: str
    threshold: str
    status: str  # good / warn / bad / idle
    message: str = ""


class QualityGatesPanel(QWidget):
    """A grid of gates: what is checked, the value now, the limit, and PASS/CHECK/FAIL."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.grid = QGridLayout(self)
        self.grid.setContentsMargins(0, 0, 0, 0)
        self.grid.setHorizontalSpacing(18)
        for col, title in enumerate(("Check", "Now", "Limit", "")):
            header = QLabel(f"<b>{title}</b>")
            self.grid.addWidget(header, 0, col)
        self.rows: list[tuple[QLabel, QLabel, QLabel, QLabel]] = []
        # What a failing check means and what to do, on the panel (not only in a tooltip).
        self.detail = QLabel()
        self.detail.setWordWrap(True)
        self.detail.setVisible(False)

    def set_gates(self, gates: list[Gate]) -> None:
        while len(self.rows) < len(gates):
            r = len(self.rows) + 1
            row = tuple(QLabel() for _ in range(4))
            for col, label in enumerate(row):
                self.grid.addWidget(label, r, col)
            self.rows.append(row)
        for k, (name, value, limit, verdict) in enumerate(self.rows):
            visible = k < len(gates)
            for label in (name, value, limit, verdict):
                label.setVisible(visible)
            if not visible:
                continue
            gate = gates[k]
            name.setText(gate.name)
            name.setToolTip(gate.message)
            value.setText(gate.value)
            limit.setText(gate.threshold)
            set_status(verdict, gate.status, GATE_WORDS.get(gate.status, ""))
            verdict.setToolTip(gate.message)
        failing = [g.message for g in gates if g.status in ("bad", "warn") and g.message]
        self.grid.addWidget(self.detail, len(self.rows) + 1, 0, 1, 4)
        if failing:
            set_status(self.detail, "bad", " ".join(failing))
        self.detail.setVisible(bool(failing))

    @property
    def all_passed(self) -> bool:
        return all(row[3].property("status") == "good" for row in self.rows if row[3].isVisible())


@dataclass(frozen=True)
class StepState:
    state: str  # "done", "todo", "blocked", "outdated" (solved with a replaced instrument)
    detail: str  # one line: what is done, what is next, or what blocks it


class StepNavigator(QListWidget):
    """The guided workflow's steps, each showing done / next / blocked and why."""

    step_selected = Signal(int)

    def __init__(self, titles: list[str], parent=None):
        super().__init__(parent)
        self.titles = titles
        self.setObjectName("StepNavigator")
        self.setSpacing(2)
        self.setMinimumWidth(230)
        self.setMaximumWidth(300)
        # Long reasons wrap onto more lines (gloves cannot hover for a tooltip), never
        # scroll sideways.
        self.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        self.setWordWrap(True)
        self.setTextElideMode(Qt.TextElideMode.ElideNone)
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)
        for k, title in enumerate(titles):
            item = QListWidgetItem(f"{k + 1}. {title}")
            item.setSizeHint(QSize(240, 84))
            self.addItem(item)
        self.states = [StepState("todo", "") for _ in titles]
        self.currentRowChanged.connect(self.step_selected.emit)
        self.refresh()

    def set_state(self, index: int, state: StepState) -> None:
        self.states[index] = state
        self.refresh()

    def refresh(self) -> None:
        theme = current_theme()
        for k, item in enumerate(self.iter_items()):
            st = self.states[k]
            symbol = STEP_SYMBOLS.get(st.state, "○")
            current = k == self.currentRow()
            marker = "▶ " if current else ""
            item.setText(f"{marker}{symbol} {k + 1}. {self.titles[k]}\n{st.detail}")
            font = QFont(self.font())
            font.setBold(current)
            item.setFont(font)
            color = {"done": theme.good, "blocked": theme.bad, "outdated": theme.warn}.get(
                st.state, theme.text
            )
            item.setForeground(QColor(color))
            item.setToolTip(st.detail)

    def iter_items(self):
        return (self.item(k) for k in range(self.count()))

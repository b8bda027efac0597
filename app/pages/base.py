"""What every page of the guided workflow has: a title, an instruction line, a body."""

from __future__ import annotations

from PySide6.QtWidgets import QLabel, QScrollArea, QVBoxLayout, QWidget

from app.widgets.status import StepState


class Page(QWidget):
    """A page: big title, one line saying what to do now, then the page's own content.

    Subclasses fill ``self.body`` and override :meth:`step_state` so that the navigator can
    show whether the step is done, what is next, or what blocks it.
    """

    title = ""
    instruction = ""

    def __init__(self, parent=None, scroll: bool = False):
        super().__init__(parent)
        outer = QVBoxLayout(self)
        outer.setContentsMargins(16, 12, 16, 12)
        self.title_label = QLabel(self.title)
        self.title_label.setObjectName("PageTitle")
        self.hint_label = QLabel(self.instruction)
        self.hint_label.setObjectName("PageHint")
        self.hint_label.setWordWrap(True)
        outer.addWidget(self.title_label)
        outer.addWidget(self.hint_label)
        self.body_widget = QWidget()
        self.body = QVBoxLayout(self.body_widget)
        self.body.setContentsMargins(0, 8, 0, 0)
        if scroll:
            area = QScrollArea()
            area.setWidgetResizable(True)
            area.setWidget(self.body_widget)
            outer.addWidget(area, 1)
        else:
            outer.addWidget(self.body_widget, 1)

    def set_instruction(self, text: str) -> None:
        self.hint_label.setText(text)

    def step_state(self) -> StepState:
        return StepState("todo", "")

"""Input fields that parse what users type (with or without units) and say what is wrong."""

from __future__ import annotations

import math

from PySide6.QtCore import Signal
from PySide6.QtWidgets import QLabel, QLineEdit

from core.errors import FieldCalError, InputError
from core.units import format_angle, format_length, parse_angle, parse_length


class QuantityEdit(QLineEdit):
    """A line edit for a length (mm inside), an angle (rad inside) or a plain number.

    ``value`` is the parsed value in core units, or None while the text is invalid. On an
    invalid entry the field turns red, its tooltip and the optional ``message_label`` say
    why, and ``value_changed`` is not emitted: nothing downstream sees a bad number.
    """

    value_changed = Signal(float)

    def __init__(
        self,
        kind: str = "number",
        unit: str | None = None,
        decimals: int | None = None,
        message_label: QLabel | None = None,
        parent=None,
    ):
        super().__init__(parent)
        self.kind = kind
        self.unit = unit or {"length": "mm", "angle": "deg"}.get(kind)
        self.decimals = decimals
        self.message_label = message_label
        self._value: float | None = None
        self._shown = ""  # the text set_value showed: while it stands, _value is exact
        self.error: str = ""
        self.setMinimumWidth(120)
        self.editingFinished.connect(self._commit)

    @property
    def value(self) -> float | None:
        return self._value

    def set_unit(self, unit: str) -> None:
        self.unit = unit
        if self._value is not None:
            self.set_value(self._value)

    def set_value(self, value: float | None) -> None:
        """Show ``value`` (core units) without emitting ``value_changed``."""
        self._value = value
        self._set_error("")
        if value is None or not math.isfinite(value):
            self.setText("")
        elif self.kind == "length":
            self.setText(format_length(value, self.unit, self.decimals))
        elif self.kind == "angle":
            self.setText(format_angle(value, self.unit, self.decimals))
        else:
            self.setText(f"{value:.{self.decimals if self.decimals is not None else 6}f}")
        self._shown = self.text()

    def parse(self) -> float:
        text = self.text()
        if self.kind == "length":
            return parse_length(text, self.unit)
        if self.kind == "angle":
            return parse_angle(text, self.unit)
        try:
            number = float(text.strip().replace(",", ".").replace("−", "-"))
        except ValueError:
            raise InputError(
                f"“{text}” is not a number.", "Type a number such as 0.432757."
            ) from None
        if not math.isfinite(number):
            raise InputError(f"“{text}” is not a finite number.")
        return number

    def _commit(self) -> None:
        if self._value is not None and self.text() == self._shown:
            # Not edited (focus passed through, Enter on the shown text): the shown text is
            # rounded, the value behind it is not — parsing it would change a stored value.
            return
        try:
            value = self.parse()
        except FieldCalError as error:
            self._value = None
            self._set_error(str(error))
            return
        self._set_error("")
        changed = self._value is None or value != self._value
        self._value = value
        if changed:
            self.value_changed.emit(value)

    def _set_error(self, message: str) -> None:
        self.error = message
        self.setProperty("invalid", bool(message))
        self.setToolTip(message)
        self.style().unpolish(self)
        self.style().polish(self)
        if self.message_label is not None:
            self.message_label.setText(message)
            self.message_label.setVisible(bool(message))

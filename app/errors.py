"""Telling the user what went wrong — in their language, never as a traceback.

Errors a user can cause are :class:`core.errors.FieldCalError`: the message says what is
wrong and the hint what to do. Anything else is a defect in FieldCal: the user gets a short
apology with the place to find the details (the log file), and the work in memory is kept.
"""

from __future__ import annotations

import logging
import pathlib
import sys
import traceback

from PySide6.QtWidgets import QMessageBox, QWidget

from app.paths import user_folders
from core.errors import FieldCalError

log = logging.getLogger("fieldcal")


def log_directory() -> pathlib.Path:
    path = user_folders().logs
    path.mkdir(parents=True, exist_ok=True)
    return path


def configure_logging() -> pathlib.Path:
    path = log_directory() / "fieldcal.log"
    handler = logging.FileHandler(path, encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    if not any(isinstance(h, logging.FileHandler) for h in root.handlers):
        root.addHandler(handler)
    root.setLevel(logging.INFO)
    return path


def describe(error: BaseException) -> tuple[str, str]:
    """(what happened, what to do) for showing to a user."""
    if isinstance(error, FieldCalError):
        return error.message, error.hint or ""
    return (
        "FieldCal ran into an internal problem and could not finish this step. Your work in "
        "memory is unharmed.",
        f"Please save the project and send the log file ({log_directory() / 'fieldcal.log'}) "
        "to support.",
    )


def show_error(parent: QWidget | None, error: BaseException, title: str = "FieldCal") -> None:
    if not isinstance(error, FieldCalError):
        log.error("Unexpected error: %s", "".join(traceback.format_exception(error)))
    message, hint = describe(error)
    box = QMessageBox(parent)
    box.setIcon(QMessageBox.Icon.Warning)
    box.setWindowTitle(title)
    box.setText(message)
    if hint:
        box.setInformativeText(hint)
    box.setStandardButtons(QMessageBox.StandardButton.Ok)
    box.open()


def install_excepthook() -> None:
    """Unhandled exceptions in slots go to the log and a dialog, not to a console."""

    def hook(kind, value, tb):
        log.error("Unhandled: %s", "".join(traceback.format_exception(kind, value, tb)))
        from PySide6.QtWidgets import QApplication

        app = QApplication.instance()
        if app is not None:
            show_error(app.activeWindow(), value)

    sys.excepthook = hook

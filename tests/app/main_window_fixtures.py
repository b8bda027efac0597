"""The main window as a test drives it: a fresh FieldCal home, errors collected instead of
shown in modal boxes, and "discard" answered when it closes with unsaved changes."""

import pytest
from PySide6.QtWidgets import QMessageBox

from app.main_window import MainWindow
from app.session import Session


@pytest.fixture
def main_window(qtbot, tmp_path, monkeypatch):
    monkeypatch.setenv("FIELDCAL_HOME", str(tmp_path / "home"))
    # An error would open a modal box; the test collects them and asserts there are none.
    errors = []
    monkeypatch.setattr(
        "app.main_window.show_error", lambda parent, error, *a, **k: errors.append(error)
    )
    window = MainWindow(Session(tmp_path / "home"))
    qtbot.addWidget(window)
    window.resize(1366, 768)
    window.show()
    window.errors = errors
    # pytest-qt closes the window before fixtures tear down; closing asks about unsaved
    # changes in a modal box, which the test answers with "discard".
    monkeypatch.setattr(
        "app.main_window.QMessageBox.question",
        lambda *a, **k: QMessageBox.StandardButton.Discard,
    )
    return window


def wait_idle(qtbot, window, timeout=20000):
    """Until file work and solving have finished."""
    qtbot.waitUntil(lambda: window.session.io.pending == 0, timeout=timeout)
    qtbot.waitUntil(lambda: not window.session.runner._live, timeout=timeout)
    qtbot.waitUntil(lambda: window.session.io.pending == 0, timeout=timeout)

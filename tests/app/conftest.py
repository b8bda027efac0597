"""GUI tests run on Qt's offscreen platform with the field theme applied."""

import os
import pathlib

import pytest

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

SCREENSHOTS = pathlib.Path(__file__).resolve().parents[2] / "docs" / "screenshots"


@pytest.fixture(scope="session", autouse=True)
def field_theme(qapp):
    from app.theme import apply_theme

    return apply_theme(qapp, "sunlight")


@pytest.fixture
def screenshot(tmp_path):
    """Save a widget's picture: to docs/screenshots/ when FIELDCAL_SCREENSHOTS=1 (``make
    screenshots``), else to the test's tmp dir, so every test run still renders the page."""

    def save(widget, name: str, size=(1366, 768)):
        from PySide6.QtWidgets import QApplication

        if size is not None:
            widget.resize(*size)
        widget.show()
        for _ in range(5):
            QApplication.processEvents()
        folder = SCREENSHOTS if os.environ.get("FIELDCAL_SCREENSHOTS") == "1" else tmp_path
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{name}.png"
        picture = widget.grab()
        assert picture.save(str(path)), f"could not save {path}"
        # What was saved is the page as asked, and not blank: its size, and more than a
        # handful of colours (text, borders, plots).
        if size is not None:
            assert (picture.width(), picture.height()) == tuple(size), (name, picture.size())
        image = picture.toImage().scaled(160, 90)
        colours = {image.pixel(x, y) for x in range(image.width()) for y in range(image.height())}
        assert len(colours) > 8, f"{name}: the picture is blank"
        return path

    return save

"""The user guide (docs/user-guide.md) in a window of its own, offline.

Qt renders the Markdown itself (QTextBrowser), with the guide's screenshots from
docs/screenshots/. :meth:`GuideWindow.show_section` scrolls to a "## " heading, so that F1
opens the part of the guide about the page the crew is on.
"""

from __future__ import annotations

import pathlib

from PySide6.QtCore import QUrl
from PySide6.QtGui import QTextCursor
from PySide6.QtWidgets import QMainWindow, QTextBrowser

GUIDE = pathlib.Path(__file__).resolve().parents[2] / "docs" / "user-guide.md"
IMAGE_WIDTH = 640  # px: the guide's screenshots, scaled to sit in a 900 px window


class GuideWindow(QMainWindow):
    def __init__(self, path: pathlib.Path = GUIDE, parent=None):
        super().__init__(parent)
        self.setWindowTitle("FieldCal — user guide")
        self.browser = QTextBrowser()
        self.browser.setOpenExternalLinks(False)
        self.browser.setOpenLinks(True)
        self.setCentralWidget(self.browser)
        self.path = pathlib.Path(path)
        # Relative image links (screenshots/…) resolve against the guide's folder.
        self.browser.setSearchPaths([str(self.path.parent)])
        self.browser.document().setBaseUrl(QUrl.fromLocalFile(str(self.path.parent) + "/"))
        if self.path.exists():
            self.browser.setMarkdown(self.path.read_text(encoding="utf-8"))
            self._fit_images(IMAGE_WIDTH)
        else:
            self.browser.setPlainText(
                f"The user guide is missing: {self.path} was not found.\n"
                "Reinstall FieldCal, or read docs/user-guide.md in the source."
            )

    def _fit_images(self, width: int) -> None:
        """Screenshots are 1366 px wide: shown at ``width``, so that the text beside them
        fits the window without scrolling sideways."""
        document = self.browser.document()
        block = document.begin()
        while block.isValid():
            iterator = block.begin()
            while not iterator.atEnd():
                fragment = iterator.fragment()
                if fragment.isValid() and fragment.charFormat().isImageFormat():
                    image = fragment.charFormat().toImageFormat()
                    image.setWidth(width)
                    image.setHeight(width * 768 / 1366)
                    cursor = QTextCursor(document)
                    cursor.setPosition(fragment.position())
                    cursor.setPosition(
                        fragment.position() + fragment.length(), QTextCursor.MoveMode.KeepAnchor
                    )
                    cursor.setCharFormat(image)
                iterator += 1
            block = block.next()

    def headings(self) -> list[str]:
        """The guide's section headings (level 2), in order."""
        found = []
        block = self.browser.document().begin()
        while block.isValid():
            if block.blockFormat().headingLevel() == 2:
                found.append(block.text())
            block = block.next()
        return found

    def show_section(self, heading_start: str) -> bool:
        """Scroll so that the first level-2 heading starting with ``heading_start`` is at
        the top; False when the guide has none."""
        document = self.browser.document()
        block = document.begin()
        while block.isValid():
            if block.blockFormat().headingLevel() == 2 and block.text().startswith(heading_start):
                cursor = QTextCursor(block)
                self.browser.setTextCursor(cursor)
                top = document.documentLayout().blockBoundingRect(block).top()
                self.browser.verticalScrollBar().setValue(int(top))
                return True
            block = block.next()
        return False

    @property
    def top_heading(self) -> str:
        """The heading at the top of the view (what F1 opened)."""
        cursor = self.browser.cursorForPosition(self.browser.viewport().rect().topLeft())
        block = cursor.block()
        while block.isValid() and block.blockFormat().headingLevel() != 2:
            block = block.previous()
        return block.text() if block.isValid() else ""

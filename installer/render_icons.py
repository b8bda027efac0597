"""Render resources/icons/fieldcal.svg to the PNG sizes and the Windows .ico the packages use.

    QT_QPA_PLATFORM=offscreen python installer/render_icons.py

The PNGs are committed (the program loads them, so the frozen build needs no SVG plugin);
run this again after changing the SVG. Qt's QSvgRenderer draws them, so the result does not
depend on an image tool being installed.
"""

from __future__ import annotations

import pathlib
import struct
import sys

ICONS = pathlib.Path(__file__).resolve().parents[1] / "resources" / "icons"
SVG = ICONS / "fieldcal.svg"
#: The freedesktop hicolor sizes the .deb installs, which Windows' .ico also wants.
SIZES = (16, 24, 32, 48, 64, 128, 256)
ICO_SIZES = (16, 24, 32, 48, 64, 128, 256)


def png_path(size: int) -> pathlib.Path:
    return ICONS / f"fieldcal-{size}.png"


def render(size: int):
    from PySide6.QtCore import QBuffer, QByteArray, QIODevice, Qt
    from PySide6.QtGui import QImage, QPainter
    from PySide6.QtSvg import QSvgRenderer

    renderer = QSvgRenderer(str(SVG))
    if not renderer.isValid():
        raise SystemExit(f"{SVG} is not a valid SVG")
    image = QImage(size, size, QImage.Format.Format_ARGB32)
    image.fill(Qt.GlobalColor.transparent)
    painter = QPainter(image)
    painter.setRenderHint(QPainter.RenderHint.Antialiasing)
    renderer.render(painter)
    painter.end()
    data = QByteArray()
    buffer = QBuffer(data)
    buffer.open(QIODevice.OpenModeFlag.WriteOnly)
    image.save(buffer, "PNG")
    return bytes(data.data())


def ico(pngs: dict[int, bytes]) -> bytes:
    """A Windows icon file holding PNG images (Windows Vista and later read PNG entries)."""
    header = struct.pack("<HHH", 0, 1, len(pngs))
    directory, offset = b"", 6 + 16 * len(pngs)
    for size, data in pngs.items():
        side = 0 if size >= 256 else size  # 0 means 256 in an ICONDIRENTRY
        directory += struct.pack("<BBBBHHII", side, side, 0, 0, 1, 32, len(data), offset)
        offset += len(data)
    return header + directory + b"".join(pngs.values())


def main() -> int:
    from PySide6.QtGui import QGuiApplication

    _app = QGuiApplication(sys.argv[:1])
    pngs = {size: render(size) for size in SIZES}
    for size, data in pngs.items():
        png_path(size).write_bytes(data)
    (ICONS / "fieldcal.ico").write_bytes(ico({s: pngs[s] for s in ICO_SIZES}))
    print(f"rendered {SVG.name} to {', '.join(str(s) for s in SIZES)} px and fieldcal.ico")
    return 0


if __name__ == "__main__":
    sys.exit(main())

# PyInstaller spec for FieldCal: one folder, the same on Linux, Windows and macOS.
#
#     python -m PyInstaller --noconfirm --distpath dist --workpath build/pyinstaller \
#         installer/fieldcal.spec
#
# (installer/build.py runs exactly this.) The result is dist/fieldcal/ with the executable
# `fieldcal` (fieldcal.exe on Windows) and everything it needs in dist/fieldcal/_internal/.
# The Linux .deb and .tar.gz and the Windows Inno Setup installer all wrap this folder.
#
# FIELDCAL_FREEZE_ALL_QT=1 builds without the Qt excludes below (to measure what they save).

import os
import pathlib
import sys

from PyInstaller.utils.hooks import collect_data_files, collect_submodules, copy_metadata

ROOT = pathlib.Path(SPECPATH).resolve().parent  # noqa: F821 — PyInstaller defines SPECPATH
RESOURCES = ROOT / "resources"

# pyserial picks its URL handlers (socket://, loop://, rfc2217://, …) by importing
# serial.urlhandler.protocol_<scheme> at run time, which no import analysis sees;
# without them serial_for_url fails in the frozen build (the simulator uses socket://).
hiddenimports = collect_submodules("serial.urlhandler")
# isal's C extension isal_zlib imports isal.igzip_lib from C, which no import analysis sees
# either ("No module named 'isal.igzip_lib'" in a build without it); zlib_ng likewise.
hiddenimports += collect_submodules("isal") + collect_submodules("zlib_ng")
# The program's own packages whole: some pages and tools are imported inside functions.
hiddenimports += collect_submodules("app") + collect_submodules("core")
# reportlab finds its fonts and hyphenation data as package files at run time.
hiddenimports += collect_submodules("reportlab")

datas = [
    # Instrument files, the demo control points, the example inputs and the icons; the
    # program finds them at <bundle>/resources as in the source tree (app/gui.py).
    (str(RESOURCES), "resources"),
]
# fieldcal's dist-info carries the version from pyproject.toml: importlib.metadata reads it
# for --version, Help → About and every project file's header.
datas += copy_metadata("fieldcal")
# The report's templates (Jinja2 reads them from the package folder) and reportlab's data.
datas += [(str(ROOT / "core" / "report" / "templates"), "core/report/templates")]
datas += collect_data_files("reportlab")

# Qt modules FieldCal does not use. app/ imports QtCore, QtGui and QtWidgets; pyqtgraph
# needs QtOpenGL and QtOpenGLWidgets (PlotCurveItem imports them) and tries QtSvg and QtTest,
# carrying on without them. Each Qt module excluded also leaves out its Qt libraries and
# plugins (QtQuick and QtQml alone are about 40 MB).
# QtSvg stays: the field theme draws its check marks and steppers from SVG files through
# Qt's SVG image plugin, which needs the Qt Svg library (the self-test checks it).
UNUSED_QT = [
    "PySide6.QtSvgWidgets",
    "PySide6.QtTest",
    "PySide6.QtNetwork",
    "PySide6.QtDBus",
    "PySide6.QtPrintSupport",
    "PySide6.QtConcurrent",
    "PySide6.QtSql",
    "PySide6.QtXml",
    "PySide6.QtHelp",
    "PySide6.QtDesigner",
    "PySide6.QtUiTools",
    "PySide6.QtQml",
    "PySide6.QtQmlFeatures",
    "PySide6.QtQuick",
    "PySide6.QtQuickControls2",
    "PySide6.QtQuickTest",
    "PySide6.QtQuickWidgets",
    "PySide6.QtLabsStyleKit",
]
# Optional extras of the libraries that FieldCal never reaches, and the test-only packages.
UNUSED_PYTHON = [
    "tkinter",
    "matplotlib",
    "IPython",
    "pytest",
    "hypothesis",
    "pyproj",
    "pyqtgraph.opengl",
    "pyqtgraph.examples",
    "pyqtgraph.jupyter",
]
excludes = UNUSED_PYTHON + ([] if os.environ.get("FIELDCAL_FREEZE_ALL_QT") == "1" else UNUSED_QT)

icon = RESOURCES / "icons" / ("fieldcal.ico" if sys.platform == "win32" else "fieldcal-256.png")

a = Analysis(  # noqa: F821 — PyInstaller's spec namespace
    [str(ROOT / "installer" / "fieldcal_main.py")],
    pathex=[str(ROOT)],
    datas=datas,
    hiddenimports=hiddenimports,
    excludes=excludes,
    noarchive=False,
)
# Qt plugins for embedded boards and kiosks (EGLFS, framebuffer, VNC, evdev input) and image
# formats the program never reads, with the Qt libraries only they need; Qt's translations
# (the program is in English and loads none). The platform plugins that remain: xcb and
# wayland (a laptop's desktop), offscreen (the self-test), minimal; windows / cocoa elsewhere.
UNUSED_QT_PLUGIN_FOLDERS = {"egldeviceintegrations", "generic"}
UNUSED_QT_PLUGINS = {
    "qeglfs", "qlinuxfb", "qvnc", "qvkkhrdisplay", "qminimalegl",
    "qtiff", "qwebp", "qjpeg", "qgif", "qtga", "qicns", "qwbmp",
    # The GTK theme plugin would load the laptop's GTK 3 against the build machine's cairo
    # and pango copied into the folder; FieldCal draws its own theme (app/theme.py).
    "qgtk3",
}  # fmt: skip
UNUSED_QT_LIBRARIES = {
    "Qt6EglFSDeviceIntegration", "Qt6EglFsKmsGbmSupport", "Qt6EglFsKmsSupport", "Qt6Network",
}  # fmt: skip


def unused_qt_file(dest):
    parts = pathlib.PurePosixPath(dest.replace("\\", "/")).parts
    if "PySide6" not in parts:
        return False
    stem = parts[-1].split(".")[0]
    stem = stem[3:] if stem.startswith("lib") else stem
    if "translations" in parts:
        return True
    if "plugins" in parts:
        return parts[-2] in UNUSED_QT_PLUGIN_FOLDERS or stem in UNUSED_QT_PLUGINS
    return stem in UNUSED_QT_LIBRARIES


def without_orphans(binaries):
    """The binaries less the shared libraries that only the removed plugins needed (the
    analysis collected them as those plugins' dependencies). Python extensions, Qt plugins
    and the Python library are what the program loads; a library stays if one of them needs
    it, directly or through others (ldd's closure)."""
    from PyInstaller.depend.bindepend import get_imports

    def is_root(dest, kind):
        return kind == "EXTENSION" or "plugins" in pathlib.PurePath(dest).parts or (
            pathlib.PurePath(dest).name.startswith("libpython")
        )

    needed = set()
    for dest, src, kind in binaries:
        if kind != "SYMLINK" and is_root(dest, kind):
            needed.update(pathlib.PurePath(name).name for name, _path in get_imports(src))
    return [
        (dest, src, kind)
        for dest, src, kind in binaries
        if is_root(dest, kind) or pathlib.PurePath(dest).name in needed
    ]


def without_dangling_symlinks(toc, targets):
    """PyInstaller links Qt's libraries into the top folder; a link stays with its target."""
    return [
        (dest, src, kind)
        for dest, src, kind in toc
        if kind != "SYMLINK" or str(pathlib.PurePath(dest).parent / src) in targets
    ]


if os.environ.get("FIELDCAL_FREEZE_ALL_QT") != "1":
    a.binaries = [entry for entry in a.binaries if not unused_qt_file(entry[0])]
    a.datas = [entry for entry in a.datas if not unused_qt_file(entry[0])]
    if sys.platform.startswith("linux"):
        a.binaries = without_orphans(a.binaries)
    targets = {dest for dest, _src, kind in a.binaries + a.datas if kind != "SYMLINK"}
    a.binaries = without_dangling_symlinks(a.binaries, targets)
    a.datas = without_dangling_symlinks(a.datas, targets)

# No strip: the wheels' libraries patched by auditwheel (numpy's OpenBLAS) no longer load
# when stripped ("ELF load command address/offset not page-aligned"). installer/build.py
# strips the debug information off the Python library alone, where a build has it.
STRIP = False

pyz = PYZ(a.pure)  # noqa: F821
def executable(name, console):
    return EXE(  # noqa: F821
        pyz,
        a.scripts,
        [],
        exclude_binaries=True,
        name=name,
        icon=str(icon) if sys.platform in ("win32", "darwin") else None,
        console=console,
        strip=STRIP,
        upx=False,
    )


# `fieldcal` prints to its console: --self-test, --version, `fieldcal demo --headless`.
executables = [executable("fieldcal", console=True)]
if sys.platform == "win32":
    # The Start-menu entry and double-clicked .fieldcal files start this one, which opens
    # no console window beside the program's.
    executables.append(executable("FieldCal-GUI", console=False))
coll = COLLECT(  # noqa: F821
    *executables,
    a.binaries,
    a.datas,
    strip=STRIP,
    upx=False,
    name="fieldcal",
)

"""What the installers are made of, checked without building them: the desktop entry, the
MIME type, the Inno Setup script, the spec's Qt excludes, the icons, the .deb layout (built
with dpkg-deb around a stand-in folder) and the one version everything reports."""

import configparser
import importlib.util
import os
import pathlib
import re
import shutil
import struct
import subprocess
import sys
import tomllib
import xml.etree.ElementTree as ET

import pytest

from app.session import PROJECT_SUFFIX
from tests.architecture.test_core_has_no_qt import imported_modules

ROOT = pathlib.Path(__file__).resolve().parents[2]
INSTALLER = ROOT / "installer"


def _load(name: str):
    """installer/ is not a package (and "installer" is also a PyPI name): load by path."""
    spec = importlib.util.spec_from_file_location(
        f"fieldcal_installer_{name}", INSTALLER / f"{name}.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


debian = _load("debian")
MIME_NS = "{http://www.freedesktop.org/standards/shared-mime-info}"


def pyproject_version() -> str:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]


def desktop_entry() -> configparser.SectionProxy:
    parser = configparser.ConfigParser(interpolation=None)
    parser.optionxform = str  # keys are case-sensitive
    parser.read(debian.DESKTOP_FILE, encoding="utf-8")
    return parser["Desktop Entry"]


# ------------------------------------------------------------------ desktop entry and MIME
def test_the_desktop_entry_passes_desktop_file_validate():
    validate = shutil.which("desktop-file-validate")
    if validate is None:
        pytest.skip("desktop-file-validate is not installed (Debian: desktop-file-utils)")
    result = subprocess.run([validate, str(debian.DESKTOP_FILE)], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    assert not result.stdout.strip(), result.stdout  # warnings and hints too


def test_the_desktop_entry_opens_project_files_with_the_gui_command():
    from app.cli import build_parser

    entry = desktop_entry()
    assert entry["Type"] == "Application"
    assert entry["Icon"] == "fieldcal"
    assert entry["MimeType"].rstrip(";").split(";") == [debian.MIME_TYPE]
    command = entry["Exec"].split()
    assert command[0] == "fieldcal"
    assert command[-1] == "%f"
    # The launcher's arguments, with the field code replaced by a file, parse as a command
    # that opens that project.
    args = build_parser().parse_args([*command[1:-1], "site.fieldcal"])
    assert args.command == "gui"
    assert args.project == "site.fieldcal"


def test_the_mime_type_claims_the_project_suffix():
    root = ET.parse(debian.MIME_FILE).getroot()
    (mime_type,) = root.findall(f"{MIME_NS}mime-type")
    assert mime_type.get("type") == debian.MIME_TYPE
    globs = [g.get("pattern") for g in mime_type.findall(f"{MIME_NS}glob")]
    assert globs == [f"*{PROJECT_SUFFIX}"]
    icon = mime_type.find(f"{MIME_NS}generic-icon").get("name")
    assert icon == debian.MIME_TYPE.replace("/", "-")


def test_shared_mime_info_compiles_the_type_and_its_glob(tmp_path):
    update = shutil.which("update-mime-database")
    if update is None:
        pytest.skip("update-mime-database is not installed (Debian: shared-mime-info)")
    packages = tmp_path / "mime" / "packages"
    packages.mkdir(parents=True)
    shutil.copy(debian.MIME_FILE, packages / "fieldcal.xml")
    # In the search path, so that it says nothing but what is wrong with the file.
    env = {**os.environ, "XDG_DATA_DIRS": str(tmp_path), "XDG_DATA_HOME": str(tmp_path)}
    result = subprocess.run(
        [update, str(tmp_path / "mime")], capture_output=True, text=True, env=env
    )
    assert result.returncode == 0, result.stderr
    assert not result.stderr.strip(), result.stderr
    globs = (tmp_path / "mime" / "globs2").read_text()
    assert f"{debian.MIME_TYPE}:*{PROJECT_SUFFIX}" in globs


# ------------------------------------------------------------------ Inno Setup and the spec
def test_the_inno_setup_script_associates_the_suffix_with_the_windowed_executable():
    iss = (INSTALLER / "fieldcal.iss").read_text()
    spec = (INSTALLER / "fieldcal.spec").read_text()
    gui_exe = re.search(r'#define GuiExe "([^"]+)\.exe"', iss).group(1)
    assert f'executable("{gui_exe}", console=False)' in spec
    assert f'Subkey: "Software\\Classes\\{PROJECT_SUFFIX}"' in iss
    assert 'ValueData: """{app}\\{#GuiExe}"" gui ""%1"""' in iss
    assert "PrivilegesRequired=lowest" in iss  # per user, no administrator
    assert "{autoprograms}" in iss  # the Start menu
    assert "[UninstallDelete]" in iss
    # Every registry key the installer writes goes with the uninstaller.
    for line in iss.splitlines():
        if line.startswith("Root: HKA") and "DefaultIcon" not in line and "command" not in line:
            assert "uninsdelete" in line, line


def spec_list(name: str) -> list[str]:
    spec = (INSTALLER / "fieldcal.spec").read_text()
    block = re.search(rf"^{name} = \[(.*?)^\]", spec, re.S | re.M).group(1)
    return re.findall(r'"([^"]+)"', block)


def test_the_spec_excludes_no_qt_module_the_application_imports():
    imported = {
        name.split(".")[0] + "." + name.split(".")[1]
        for path in (ROOT / "app").rglob("*.py")
        for name, _line in imported_modules(path)
        if name.startswith("PySide6.Qt")
    }
    assert {"PySide6.QtCore", "PySide6.QtGui", "PySide6.QtWidgets"} <= imported
    excluded = set(spec_list("UNUSED_QT"))
    assert excluded, "the spec's UNUSED_QT list was not found"
    assert not imported & excluded
    # pyqtgraph's PlotCurveItem imports these unconditionally.
    assert not {"PySide6.QtOpenGL", "PySide6.QtOpenGLWidgets"} & excluded


def test_the_spec_collects_the_modules_imported_behind_analysis_back():
    spec = (INSTALLER / "fieldcal.spec").read_text()
    for package in ("serial.urlhandler", "isal", "zlib_ng", "app", "core"):
        assert f'collect_submodules("{package}")' in spec
    assert 'copy_metadata("fieldcal")' in spec


# ------------------------------------------------------------------ icons
def test_the_icons_are_rendered_in_every_size():
    for size in debian.ICON_SIZES:
        data = (debian.ICONS / f"fieldcal-{size}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        width, height = struct.unpack(">II", data[16:24])  # the IHDR chunk
        assert (width, height) == (size, size)
    ico = (debian.ICONS / "fieldcal.ico").read_bytes()
    reserved, kind, count = struct.unpack("<HHH", ico[:6])
    assert (reserved, kind, count) == (0, 1, len(debian.ICON_SIZES))


# ------------------------------------------------------------------ the .deb
def test_debian_versions_sort_pre_releases_first():
    assert debian.debian_version("0.1.0") == "0.1.0"
    assert debian.debian_version("0.2.0rc1") == "0.2.0~rc1"
    assert debian.debian_version("1.0b2") == "1.0~b2"
    assert debian.debian_version("1.0.dev3") == "1.0~dev3"
    assert debian.package_name("0.1.0", "amd64") == "fieldcal_0.1.0_amd64.deb"


@pytest.fixture
def stand_in_folder(tmp_path):
    """A folder shaped like PyInstaller's: an executable and _internal/."""
    folder = tmp_path / "fieldcal"
    (folder / "_internal").mkdir(parents=True)
    launcher = folder / "fieldcal"
    launcher.write_text("#!/bin/sh\necho fieldcal\n")
    launcher.chmod(0o700)
    (folder / "_internal" / "data.txt").write_text("x")
    return folder


def test_the_deb_holds_the_folder_launcher_desktop_entry_icons_and_mime_type(
    stand_in_folder, tmp_path
):
    if shutil.which("dpkg-deb") is None:
        pytest.skip("dpkg-deb is not installed")
    version = pyproject_version()
    deb = debian.build_deb(stand_in_folder, version, tmp_path)
    assert deb.name == debian.package_name(version)
    info = subprocess.run(["dpkg-deb", "--field", str(deb)], capture_output=True, text=True)
    fields = dict(line.split(": ", 1) for line in info.stdout.splitlines() if ": " in line)
    assert fields["Package"] == "fieldcal"
    assert fields["Version"] == debian.debian_version(version)
    assert "fonts-dejavu-core" in fields["Depends"]
    listing = subprocess.run(["dpkg-deb", "--contents", str(deb)], capture_output=True, text=True)
    entries = {line.split()[5].lstrip("."): line for line in listing.stdout.splitlines()}
    assert entries["/opt/fieldcal/fieldcal"].startswith("-rwxr-xr-x root/root")
    assert entries["/opt/fieldcal/_internal/data.txt"].startswith("-rw-r--r-- root/root")
    assert "-> /opt/fieldcal/fieldcal" in entries["/usr/bin/fieldcal"]
    assert "/usr/share/applications/fieldcal.desktop" in entries
    assert "/usr/share/mime/packages/fieldcal.xml" in entries
    for size in debian.ICON_SIZES:
        assert f"/usr/share/icons/hicolor/{size}x{size}/apps/fieldcal.png" in entries
        assert (
            f"/usr/share/icons/hicolor/{size}x{size}/mimetypes/"
            "application-x-fieldcal-project.png" in entries
        )
    assert "/usr/share/icons/hicolor/scalable/apps/fieldcal.svg" in entries


# ------------------------------------------------------------------ one version
def test_version_agrees_between_pyproject_the_command_and_about():
    from app.main_window import about_text
    from core.project.schema import program_version

    version = pyproject_version()
    result = subprocess.run(
        [sys.executable, "-m", "app.cli", "--version"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    assert result.stdout.strip() == f"fieldcal {version}"
    assert program_version() == version
    assert about_text().startswith(f"FieldCal {version} —")

"""The Debian package: the one-folder build in /opt/fieldcal, a launcher in the PATH, the
desktop entry, the icons and the MIME type of .fieldcal project files. Built with dpkg-deb
alone (no dpkg-dev, no debhelper), so that any Debian or Ubuntu machine can build it.

Layout of the package:

    /opt/fieldcal/                        the PyInstaller folder (fieldcal + _internal/)
    /usr/bin/fieldcal                     → /opt/fieldcal/fieldcal
    /usr/share/applications/fieldcal.desktop
    /usr/share/mime/packages/fieldcal.xml application/x-fieldcal-project, *.fieldcal
    /usr/share/icons/hicolor/NxN/apps/fieldcal.png              (and scalable/…/fieldcal.svg)
    /usr/share/icons/hicolor/NxN/mimetypes/application-x-fieldcal-project.png

No maintainer scripts: the desktop database, the MIME database and the icon cache are
refreshed by the dpkg triggers of desktop-file-utils, shared-mime-info and the icon theme,
on installing and on removing alike.
"""

from __future__ import annotations

import pathlib
import platform
import re
import shutil
import subprocess
import tempfile

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent
ICONS = ROOT / "resources" / "icons"
DESKTOP_FILE = HERE / "linux" / "fieldcal.desktop"
MIME_FILE = HERE / "linux" / "fieldcal-mime.xml"
MIME_TYPE = "application/x-fieldcal-project"
INSTALL_DIR = "opt/fieldcal"
#: The hicolor sizes rendered by installer/render_icons.py.
ICON_SIZES = (16, 24, 32, 48, 64, 128, 256)

#: The system libraries the folder does not carry. PyInstaller leaves out the C library, the
#: GL / EGL drivers' front ends and libxcb (they must be the machine's own); the fonts and
#: fontconfig's configuration give the theme its DejaVu Sans, as in `make demo`.
DEPENDS = ("libc6", "libgl1", "libegl1", "libxcb1", "fontconfig-config", "fonts-dejavu-core")
#: Qt's Wayland plugin needs these; without them Qt uses X11 (XWayland) on a Wayland desktop.
RECOMMENDS = ("libwayland-client0", "libwayland-cursor0", "libwayland-egl1")


def debian_version(version: str) -> str:
    """A PEP 440 version as Debian orders it: pre-releases and dev releases sort before the
    release (0.2.0rc1 → 0.2.0~rc1), local labels after it."""
    text = re.sub(r"(?<=\d)\.?(a|b|rc)(?=\d)", r"~\1", version)
    return re.sub(r"\.?dev(?=\d)", "~dev", text)


def architecture() -> str:
    try:
        return subprocess.run(
            ["dpkg", "--print-architecture"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        machine = platform.machine().lower()
        return {"x86_64": "amd64", "aarch64": "arm64"}.get(machine, machine)


def package_name(version: str, arch: str | None = None) -> str:
    return f"fieldcal_{debian_version(version)}_{arch or architecture()}.deb"


def control(version: str, arch: str, installed_kib: int) -> str:
    return (
        "Package: fieldcal\n"
        f"Version: {debian_version(version)}\n"
        "Section: science\n"
        "Priority: optional\n"
        f"Architecture: {arch}\n"
        f"Installed-Size: {installed_kib}\n"
        f"Depends: {', '.join(DEPENDS)}\n"
        f"Recommends: {', '.join(RECOMMENDS)}\n"
        "Maintainer: FieldCal <support@fieldcal.invalid>\n"
        "Description: field calibration of rotary-laser (wMPS / iGPS) transmitters\n"
        " Probe calibration, posture capture, resection and docking to total-station\n"
        " control points with a 7-parameter Helmert transform, with a project file in\n"
        " HDF5. Self-contained: Python and Qt are inside /opt/fieldcal.\n"
    )


def folder_size(path: pathlib.Path) -> int:
    """Bytes of the regular files under ``path`` (symbolic links not followed)."""
    return sum(p.lstat().st_size for p in path.rglob("*") if p.is_file() and not p.is_symlink())


def stage(folder: pathlib.Path, root: pathlib.Path, version: str, arch: str) -> None:
    """Lay the package's files out under ``root`` (the future /)."""
    shutil.copytree(folder, root / INSTALL_DIR, symlinks=True)
    (root / "usr" / "bin").mkdir(parents=True)
    (root / "usr" / "bin" / "fieldcal").symlink_to(f"/{INSTALL_DIR}/fieldcal")
    share = root / "usr" / "share"
    (share / "applications").mkdir(parents=True)
    shutil.copy(DESKTOP_FILE, share / "applications" / "fieldcal.desktop")
    (share / "mime" / "packages").mkdir(parents=True)
    shutil.copy(MIME_FILE, share / "mime" / "packages" / "fieldcal.xml")
    hicolor = share / "icons" / "hicolor"
    mime_icon = MIME_TYPE.replace("/", "-")
    for size in ICON_SIZES:
        for kind, name in (("apps", "fieldcal"), ("mimetypes", mime_icon)):
            target = hicolor / f"{size}x{size}" / kind
            target.mkdir(parents=True, exist_ok=True)
            shutil.copy(ICONS / f"fieldcal-{size}.png", target / f"{name}.png")
    for kind, name in (("apps", "fieldcal"), ("mimetypes", mime_icon)):
        target = hicolor / "scalable" / kind
        target.mkdir(parents=True, exist_ok=True)
        shutil.copy(ICONS / "fieldcal.svg", target / f"{name}.svg")
    for path in root.rglob("*"):
        if path.is_symlink():
            continue
        if path.is_dir():
            path.chmod(0o755)
        else:
            executable = path.stat().st_mode & 0o111
            path.chmod(0o755 if executable else 0o644)
    debian = root / "DEBIAN"
    debian.mkdir(mode=0o755)
    installed_kib = (folder_size(root) + 1023) // 1024
    (debian / "control").write_text(control(version, arch, installed_kib), encoding="utf-8")


def build_deb(folder: pathlib.Path, version: str, out_dir: pathlib.Path) -> pathlib.Path:
    """``fieldcal_<version>_<arch>.deb`` in ``out_dir`` from the one-folder build ``folder``."""
    arch = architecture()
    out = out_dir / package_name(version, arch)
    with tempfile.TemporaryDirectory(prefix="fieldcal-deb-") as work:
        root = pathlib.Path(work) / "root"
        root.mkdir()
        stage(folder, root, version, arch)
        # gzip: every dpkg reads it, and it packs ~280 MB in under a minute where xz took over
        # ten on CI's two shared cores, for a package of about the same size as the .tar.gz.
        subprocess.run(
            ["dpkg-deb", "--root-owner-group", "-Zgzip", "-z6", "--build", str(root), str(out)],
            check=True,
            stdout=subprocess.DEVNULL,
        )
    return out

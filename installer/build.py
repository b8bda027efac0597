"""Build FieldCal's installers: ``make installer`` runs this.

    python installer/build.py [--no-packages]

1. Checks that the installed fieldcal metadata carries pyproject.toml's version (the frozen
   build copies that metadata: it is where --version, About and project files read it).
2. Freezes the program with PyInstaller and installer/fieldcal.spec into dist/fieldcal/
   (PyInstaller's work files in build/pyinstaller/ make a second build incremental).
3. On Linux: strips the debug information off the Python library, checks that every library
   in the folder finds the libraries it links to, then writes
   dist/fieldcal-<version>-linux-<machine>.tar.gz and dist/fieldcal_<version>_<arch>.deb.
   On Windows: compiles installer/fieldcal.iss with Inno Setup when ISCC is found.
4. Prints the sizes: the folder, the packages, and the compression libraries' share.

Then check the result with ``dist/fieldcal/fieldcal --self-test``.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import os
import pathlib
import platform
import shutil
import subprocess
import sys
import tarfile
import time
import tomllib

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent
DIST = ROOT / "dist"
WORK = ROOT / "build" / "pyinstaller"
FOLDER = DIST / "fieldcal"
SPEC = HERE / "fieldcal.spec"
ISS = HERE / "fieldcal.iss"

sys.path.insert(0, str(HERE))
import debian  # noqa: E402 — installer/ is not a package: its modules sit beside this one


def project_version() -> str:
    """The one source of the version: pyproject.toml's [project] version."""
    with open(ROOT / "pyproject.toml", "rb") as file:
        return tomllib.load(file)["project"]["version"]


def check_installed_version(version: str) -> None:
    try:
        installed = importlib.metadata.version("fieldcal")
    except importlib.metadata.PackageNotFoundError:
        raise SystemExit(
            "fieldcal is not installed in this Python, so the build would carry no version. "
            "Install it first: pip install -e '.[installer]' (make installer does)."
        ) from None
    if installed != version:
        raise SystemExit(
            f"The installed fieldcal metadata says {installed} but pyproject.toml says "
            f"{version}: reinstall (pip install -e '.[installer]') so that they agree."
        )


def freeze() -> None:
    subprocess.run(
        [
            sys.executable,
            "-m",
            "PyInstaller",
            "--noconfirm",
            "--log-level=WARN",
            f"--distpath={DIST}",
            f"--workpath={WORK}",
            str(SPEC),
        ],
        cwd=ROOT,
        check=True,
    )
    # PyInstaller links Qt's libraries into _internal/; a link whose library the spec left
    # out would dangle.
    for path in FOLDER.rglob("*"):
        if path.is_symlink() and not path.exists():
            path.unlink()


#: Libraries the folder may leave to the laptop: PyInstaller never bundles the C library, the
#: GL / EGL front ends, libxcb and Wayland's (they must match the machine's drivers and
#: compositor). The .deb depends on (or recommends) their packages: installer/debian.py.
SYSTEM_LIBRARIES = ("libwayland-",)


def check_libraries() -> None:
    """Every library and plugin in the folder finds what it links to, in the folder or on
    this machine. A Qt library missing on the build machine (libxcb-cursor0, …) would be
    missing in the folder as well, and Qt would fail to start on X11 at a crew's laptop."""
    ldd = shutil.which("ldd")
    if ldd is None:
        print("  ldd not found: the folder's libraries are not checked")
        return
    internal = FOLDER / "_internal"
    search = [internal, internal / "PySide6" / "Qt" / "lib"]
    env = {**os.environ, "LD_LIBRARY_PATH": os.pathsep.join(map(str, search))}
    missing: dict[str, set[str]] = {}
    for path in [FOLDER / "fieldcal", *internal.rglob("*.so*")]:
        if path.is_symlink() or not path.is_file():
            continue
        result = subprocess.run([ldd, str(path)], capture_output=True, text=True, env=env)
        for line in result.stdout.splitlines():
            name, _, where = line.strip().partition(" => ")
            if where == "not found" and not name.startswith(SYSTEM_LIBRARIES):
                missing.setdefault(name, set()).add(str(path.relative_to(FOLDER)))
    if missing:
        lines = [f"  {name}, needed by {', '.join(sorted(u)[:3])}" for name, u in missing.items()]
        raise SystemExit(
            "The frozen folder lacks libraries that this machine does not have either:\n"
            + "\n".join(lines)
            + "\nInstall their packages on the build machine (installer/README.md) and build "
            "again."
        )


def strip_python_library() -> None:
    """pyenv and other source builds of Python keep debug information in libpython and the
    standard library's extensions (libpython 23 MB → 6 MB). Only these: the wheels' own
    libraries, patched by auditwheel, break when stripped."""
    strip = shutil.which("strip")
    if strip is None:
        print("  strip not found: the Python library keeps its debug information")
        return
    internal = FOLDER / "_internal"
    targets = [p for p in internal.glob("libpython*.so*") if not p.is_symlink()]
    targets += [p for p in internal.glob("python3*/lib-dynload/*.so") if not p.is_symlink()]
    subprocess.run([strip, "--strip-debug", *map(str, targets)], check=True)


def write_archive(version: str) -> pathlib.Path:
    machine = platform.machine().lower()
    out = DIST / f"fieldcal-{version}-linux-{machine}.tar.gz"
    with tarfile.open(out, "w:gz", compresslevel=6) as archive:
        archive.add(FOLDER, arcname=f"fieldcal-{version}")
    return out


def compile_inno_setup(version: str) -> pathlib.Path | None:
    candidates = [shutil.which("iscc")]
    for base in (os.environ.get("PROGRAMFILES(X86)"), os.environ.get("PROGRAMFILES")):
        if base:
            candidates.append(str(pathlib.Path(base) / "Inno Setup 6" / "ISCC.exe"))
    iscc = next((c for c in candidates if c and pathlib.Path(c).exists()), None)
    if iscc is None:
        print(f'  Inno Setup not found: run  iscc /DAppVersion={version} "{ISS}"')
        return None
    subprocess.run([iscc, f"/DAppVersion={version}", str(ISS)], check=True)
    return DIST / f"fieldcal-{version}-windows-setup.exe"


def megabytes(size: int) -> str:
    return f"{size / 1e6:.1f} MB"


def report_sizes(outputs: list[pathlib.Path]) -> None:
    internal = FOLDER / "_internal"
    print(f"  folder dist/fieldcal: {megabytes(debian.folder_size(FOLDER))}")
    for name in ("isal", "zlib_ng"):
        parts = [internal / name, *internal.glob(f"{name}-*.dist-info")]
        size = sum(debian.folder_size(p) for p in parts if p.exists())
        print(f"    of which {name}: {megabytes(size)}")
    for name in ("PySide6", "scipy", "scipy.libs", "numpy", "numpy.libs", "h5py", "h5py.libs"):
        if (internal / name).exists():
            print(f"    of which {name}: {megabytes(debian.folder_size(internal / name))}")
    for path in outputs:
        print(f"  {path.relative_to(ROOT)}: {megabytes(path.stat().st_size)}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--no-packages", action="store_true", help="freeze only: no .tar.gz, .deb or setup.exe"
    )
    args = parser.parse_args(argv)
    version = project_version()
    check_installed_version(version)
    started = time.monotonic()
    print(f"FieldCal {version}: freezing with PyInstaller …", flush=True)
    freeze()
    outputs: list[pathlib.Path] = []
    if sys.platform.startswith("linux"):
        strip_python_library()
        check_libraries()
    print(f"  frozen in {time.monotonic() - started:.0f} s", flush=True)
    if not args.no_packages:
        if sys.platform.startswith("linux"):
            step = time.monotonic()
            outputs.append(write_archive(version))
            print(f"  archive in {time.monotonic() - step:.0f} s", flush=True)
            if shutil.which("dpkg-deb"):
                step = time.monotonic()
                outputs.append(debian.build_deb(FOLDER, version, DIST))
                print(f"  .deb in {time.monotonic() - step:.0f} s", flush=True)
            else:
                print("  dpkg-deb not found: no .deb")
        elif sys.platform == "win32":
            setup = compile_inno_setup(version)
            if setup is not None:
                outputs.append(setup)
    report_sizes(outputs)
    print(
        f"Built in {time.monotonic() - started:.0f} s. Check it: {FOLDER / 'fieldcal'} --self-test"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

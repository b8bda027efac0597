"""``fieldcal --self-test`` as a crew (or CI, on the frozen build) runs it: in a process of
its own, with its output and exit code. One run that passes, and two that must fail with a
message: a missing Qt platform plugin and a missing library."""

import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


def self_test(env_changes: dict[str, str], extra_path: pathlib.Path | None = None):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.update(env_changes)
    if extra_path is not None:
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(extra_path), env.get("PYTHONPATH")]))
    return subprocess.run(
        [sys.executable, "-m", "app.cli", "--self-test"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
    )


@pytest.mark.slow
def test_the_self_test_drives_the_whole_workflow_and_passes(tmp_path):
    home = tmp_path / "home"
    result = self_test({"QT_QPA_PLATFORM": "offscreen", "HOME": str(home)})
    assert result.returncode == 0, result.stdout + result.stderr
    lines = result.stdout.splitlines()
    for check in (
        "libraries",
        "program version",
        "serial URL handlers",
        "Qt platform plugin: offscreen",
        "main window",
        "probe calibration",
        "resection of the points",
        "docking to the control points",
        "project file written and read back",
        "theme images",
        "control-point report (PDF and HTML)",
    ):
        assert any(line.strip().startswith(f"ok    {check}") for line in lines), check
    assert lines[-1].startswith("All 15 checks passed")
    # Nothing of the self-test is left in the user's home folder.
    # Nothing lands in the user's own FieldCal folders (platformdirs' places under HOME).
    assert not (home / ".fieldcal").exists()
    assert not (home / ".local" / "share" / "FieldCal").exists()
    assert not (home / ".config" / "FieldCal").exists()


def test_a_missing_qt_platform_plugin_fails_with_a_message():
    result = self_test({"QT_QPA_PLATFORM": "nosuchplatform"})
    assert result.returncode == 1
    assert "FAIL  Qt platform plugin" in result.stdout
    assert "missing Qt plugin: the platform plugin 'nosuchplatform' is in none of" in result.stdout
    assert "Self-test failed at 'Qt platform plugin' after 4 passing check(s)" in result.stdout


def test_a_missing_library_fails_with_a_message(tmp_path):
    # A stand-in h5py earlier on the path that fails to import, as a build without it would.
    fake = tmp_path / "site" / "h5py"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text(
        "raise ImportError('libhdf5.so: cannot open shared object')\n"
    )
    result = self_test({"QT_QPA_PLATFORM": "offscreen"}, extra_path=tmp_path / "site")
    assert result.returncode == 1
    assert "FAIL  libraries" in result.stdout
    assert "missing library h5py (the project file (HDF5)): ImportError: libhdf5.so" in (
        result.stdout
    )

"""``fieldcal --self-test``: does this installation work, end to end, on this computer?

Written for the frozen build (PyInstaller) above all: a library, a Qt plugin or a resource file
left out of the folder shows up only when the program reaches it. So the self-test reaches
everything a crew's day reaches: it imports every library, checks the compression and serial
URL handlers, opens the main window on Qt's offscreen platform (when no display is given),
drives the built-in simulator through a probe calibration, resections on three points and a
docking to 000 Table 6's control points, saves the project in a temporary folder and reads it
back. It prints one line per check and exits 0, or stops at the first failure with a message
saying what is missing and exits 1.

It never touches the user's FieldCal folder: the logs, recovery files and the project go to a
temporary folder that is removed at the end.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import pathlib
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable

#: What a frozen build must carry; "module: what it is for" for the failure message.
LIBRARIES = {
    "numpy": "arrays",
    "scipy.linalg": "least squares",
    "scipy.optimize": "resection and docking",
    "scipy.stats": "quality gates",
    "h5py": "the project file (HDF5)",
    "reportlab.pdfgen.canvas": "the report's PDF",
    "jinja2": "the report's HTML",
    "bidi": "right-to-left names in the report",
    "platformdirs": "FieldCal's own folders",
    "serial": "the receiver link",
    "serial.urlhandler.protocol_socket": "the simulator's and a network receiver's socket://",
    "serial.urlhandler.protocol_loop": "loop:// ports",
    "pyqtgraph": "plots",
    "PySide6.QtCore": "Qt",
    "PySide6.QtGui": "Qt",
    "PySide6.QtWidgets": "Qt",
}
#: Seconds a simulated capture holds; the whole self-test takes about half a minute.
CAPTURE_S = 1.0
#: How long one step of the GUI may take before the self-test calls it stuck.
STEP_TIMEOUT_S = 90.0
#: 000 Table 6's points used: three span the docking, their coordinates in the demo CSV.
POINTS = ("1", "5", "7")
POSTURES_PER_POINT = 2


class CheckFailed(Exception):
    """A check found the installation broken; the message says what is wrong."""


class SelfTest:
    def __init__(self, out=None):
        self.out = out or sys.stdout
        self.checks: list[str] = []
        self.shown_errors: list[BaseException] = []
        self.window = None
        self.app = None

    # ---------------------------------------------------------------- reporting
    def say(self, text: str) -> None:
        print(text, file=self.out, flush=True)

    def run(self) -> int:
        started = time.monotonic()
        self.say("FieldCal self-test")
        with tempfile.TemporaryDirectory(prefix="fieldcal-self-test-") as folder:
            self.folder = pathlib.Path(folder)
            # Logs, recovery files and the lock owner go here, not to the user's FieldCal home.
            os.environ["FIELDCAL_HOME"] = str(self.folder / "home")
            steps: list[tuple[str, Callable[[], str]]] = [
                ("libraries", self.libraries),
                ("program version", self.version),
                ("compression of raw events", self.compression),
                ("serial URL handlers", self.serial_urls),
                ("Qt platform plugin", self.platform_plugin),
                ("application, theme and fonts", self.application),
                ("application icon", self.icon),
                ("theme images (check marks, steppers)", self.theme_images),
                ("main window", self.main_window),
                ("demo project and built-in simulator", self.demo_project),
                ("probe calibration", self.probe_calibration),
                ("resection of the points", self.resection),
                ("docking to the control points", self.docking),
                ("project file written and read back", self.project_file),
                ("control-point report (PDF and HTML)", self.report),
            ]
            try:
                for title, step in steps:
                    try:
                        detail = step()
                        self._no_errors_shown(title)
                    except CheckFailed as failure:
                        return self._fail(title, str(failure))
                    except Exception as error:
                        return self._fail(title, _traceback_text(error))
                    self.checks.append(title)
                    self.say(f"  ok    {title}: {detail}")
            finally:
                self._close()
        self.say(
            f"All {len(self.checks)} checks passed in {time.monotonic() - started:.0f} s. "
            "FieldCal works on this computer."
        )
        return 0

    def _fail(self, title: str, message: str) -> int:
        self.say(f"  FAIL  {title}")
        for line in message.rstrip().splitlines():
            self.say(f"        {line}")
        self.say(
            f"Self-test failed at '{title}' after {len(self.checks)} passing check(s). "
            "The installation is incomplete or broken: reinstall FieldCal, and if it fails "
            "again send this output to support."
        )
        return 1

    def _no_errors_shown(self, title: str) -> None:
        if self.shown_errors:
            error = self.shown_errors[0]
            raise CheckFailed(f"the program reported an error: {_traceback_text(error)}")

    # ---------------------------------------------------------------- libraries
    def libraries(self) -> str:
        for name, purpose in LIBRARIES.items():
            try:
                importlib.import_module(name)
            except Exception as error:
                raise CheckFailed(
                    f"missing library {name} ({purpose}): {type(error).__name__}: {error}"
                ) from error
        import h5py
        import numpy
        import pyqtgraph
        import PySide6
        import scipy

        return (
            f"numpy {numpy.__version__}, scipy {scipy.__version__}, h5py {h5py.__version__} "
            f"(HDF5 {h5py.version.hdf5_version}), PySide6 {PySide6.__version__}, "
            f"pyqtgraph {pyqtgraph.__version__}"
        )

    def version(self) -> str:
        from core.project.schema import program_version

        version = program_version()
        if version == "0+unknown":
            raise CheckFailed(
                "the package metadata of fieldcal is missing, so the program does not know its "
                "version (a frozen build must carry fieldcal's dist-info: copy_metadata)"
            )
        return version

    def compression(self) -> str:
        import numpy as np

        from core.project.chunks import DEFLATE_LIBRARY, INFLATE_LIBRARY, deflate, inflate

        data = np.arange(100_000, dtype="<u4").tobytes()
        packed = deflate(data, 1)
        if inflate(packed) != data:
            raise CheckFailed("raw events did not survive compression and decompression")
        return (
            f"{len(data)} bytes → {len(packed)} and back ({DEFLATE_LIBRARY} deflate, "
            f"{INFLATE_LIBRARY} inflate)"
        )

    def serial_urls(self) -> str:
        import serial

        port = serial.serial_for_url("loop://", timeout=1.0)
        try:
            port.write(b"FieldCal")
            echoed = port.read(8)
        finally:
            port.close()
        if echoed != b"FieldCal":
            raise CheckFailed(f"loop:// returned {echoed!r} instead of what was written")
        return "loop:// echoes; socket:// is checked by the simulator below"

    # ---------------------------------------------------------------- Qt
    def platform_plugin(self) -> str:
        if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
            os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
        name = os.environ.get("QT_QPA_PLATFORM", "").split(":")[0] or _default_platform()
        found = find_platform_plugin(name)
        if found is None:
            raise CheckFailed(
                f"missing Qt plugin: the platform plugin '{name}' is in none of "
                f"{', '.join(str(d) for d in platform_plugin_dirs()) or 'no folder'}; Qt "
                "cannot open a window without it"
            )
        return f"{name} ({found})"

    def application(self) -> str:
        from PySide6.QtGui import QFontInfo

        from app.gui import build_app

        self.app = build_app(["fieldcal", "--self-test"])
        # A failure inside a slot or a thread is collected and fails the check, not shown in
        # a box or lost on a console.
        sys.excepthook = lambda kind, value, tb: self.shown_errors.append(value)
        threading.excepthook = lambda hook_args: self.shown_errors.append(hook_args.exc_value)
        theme = self.app.property("fieldcal_theme")
        if theme != "sunlight":
            raise CheckFailed(f"the field theme is not applied (theme: {theme!r})")
        font = QFontInfo(self.app.font())
        return (
            f"platform {self.app.platformName()}, theme {theme}, "
            f"font {font.family()} {font.pointSize()} pt"
        )

    def icon(self) -> str:
        icon = self.app.windowIcon()
        sizes = sorted(s.width() for s in icon.availableSizes())
        if icon.isNull() or not sizes:
            raise CheckFailed("the application icon did not load from resources/icons")
        return f"{len(sizes)} sizes, {sizes[0]}–{sizes[-1]} px"

    def theme_images(self) -> str:
        """The field theme draws its check marks and spin-box steppers from SVG files: a
        build without Qt's SVG image plugin would show blank indicators."""
        from PySide6.QtGui import QImage, QImageReader

        from app.theme import ICONS

        if b"svg" not in [bytes(f) for f in QImageReader.supportedImageFormats()]:
            raise CheckFailed("Qt's SVG image plugin is missing: check boxes would be blank")
        names = ("check.svg", "step-up.svg", "step-down.svg", "combo-down.svg")
        for name in names:
            if QImage(str(ICONS / name)).isNull():
                raise CheckFailed(f"the theme image {name} did not load")
        return f"{len(names)} SVG images drawn"

    def main_window(self) -> str:
        from PySide6.QtWidgets import QMessageBox

        import app.main_window as main_window_module
        from app.main_window import STEPS, MainWindow
        from app.session import Session

        # An error would open a box nobody answers: collect it and fail the check instead.
        for module in list(sys.modules.values()):
            name = getattr(module, "__name__", "")
            if name.startswith("app.") and hasattr(module, "show_error"):
                module.show_error = lambda parent, error, *a, **k: self.shown_errors.append(error)
        self.window = MainWindow(Session(self.folder / "home"))
        self.window.resize(1366, 768)
        self.window.show()
        # Closing at the end must not ask about unsaved changes.
        main_window_module.QMessageBox.question = lambda *a, **k: QMessageBox.StandardButton.Discard
        self._process()
        if len(self.window.pages) != len(STEPS):
            raise CheckFailed(f"the main window has {len(self.window.pages)} pages")
        return f"'{self.window.windowTitle()}' with {len(STEPS)} steps"

    # ---------------------------------------------------------------- the workflow
    def demo_project(self) -> str:
        from app.gui import prepare_demo

        window = self.window
        prepare_demo(window)
        self._wait(
            lambda: window.connection_page.visible_receivers() == 6,
            "the simulated receiver shows six receivers",
        )
        return "seed-000 instruments entered, 6 receivers seen over the simulator's socket://"

    def probe_calibration(self) -> str:
        import numpy as np

        window, session = self.window, self.window.session
        window.go_to(3)
        probe = window.probe_page
        for k in range(4):
            window.simulator_panel.choose(0, k)
            self._capture(probe.panel)
            if len(session.array.calibration_postures) != k + 1:
                raise CheckFailed(f"posture {k + 1} was not kept: {probe.panel.outcome.text()}")
        self._wait(lambda: session.calibration_draft is not None, "the probe calibration solves")
        probe.refresh()
        if not probe.accept_button.isEnabled():
            raise CheckFailed(f"the calibration cannot be accepted: {probe.verdict.text()}")
        offset = session.calibration_draft.offset
        # The simulated array is the calibrated one: the tip is at its origin.
        if not np.all(np.abs(offset) < 3.0):
            raise CheckFailed(f"the probe tip came out at {offset} mm instead of near 0")
        probe.accept_button.click()
        self._idle()
        if session.probe_calibration is None:
            raise CheckFailed("accepting the probe calibration did not keep it")
        return f"4 postures, tip offset {np.linalg.norm(offset):.2f} mm"

    def resection(self) -> str:
        import numpy as np

        from core.scenes.seed000 import demo_points_truth, seed000_site_points

        window, session = self.window, self.window.session
        window.go_to(4)
        page = window.points_page
        ids = seed000_site_points()[0]
        # The demo puts the probe on the real points (the control points' file holds the
        # total station's view of them) and its array is off its file by a calibration
        # error, as on site: so each point is judged against its own uncertainty.
        tx_points = demo_points_truth()
        worst = 0.0
        for name in POINTS:
            page.name.setText(name)
            page.add_button.click()
            self._idle()
            for k in range(POSTURES_PER_POINT):
                window.simulator_panel.choose(ids.index(name) + 1, k)
                self._capture(page.panel)
            point = next(p for p in session.state.points.values() if p.name == name)
            if len(point.postures) != POSTURES_PER_POINT or point.estimate is None:
                raise CheckFailed(f"point {name}: {len(point.postures)} postures, no estimate")
            offset = point.estimate.point - tx_points[ids.index(name)]
            # Mahalanobis distance: beyond 5 (χ²(3) tail below 10⁻⁴) the solve is wrong.
            distance = float(np.sqrt(offset @ np.linalg.solve(point.estimate.covariance, offset)))
            if not distance < 5.0:
                raise CheckFailed(
                    f"point {name} is {np.linalg.norm(offset):.2f} mm from where it is, "
                    f"{distance:.1f} times its own uncertainty"
                )
            worst = max(worst, distance)
        return (
            f"points {', '.join(POINTS)}, {POSTURES_PER_POINT} postures each, "
            f"within {worst:.1f} σ of the simulated truth"
        )

    def docking(self) -> str:
        from app.gui import RESOURCES

        window, session = self.window, self.window.session
        window.go_to(5)
        session.import_control_points(str(RESOURCES / "demo" / "control_points_000_table6.csv"))
        self._idle()
        dock = window.docking_page
        dock.refresh()
        if not set(POINTS) <= set(dock.role_boxes):
            raise CheckFailed(f"the control points matched only {sorted(dock.role_boxes)}")
        dock.compute_button.click()
        self._idle()
        self._wait(lambda: dock.current_docking_id is not None, "the transform is computed")
        estimate = session.state.dockings[dock.current_docking_id].estimate
        rz = estimate.angles("position_vector")[2]
        if abs(rz - 0.889006) > 0.01:  # 000 Table 5: 50.94° about Z
            raise CheckFailed(f"the docking rotation about Z is {rz:.4f} rad, not 0.889 rad")
        dock.accept_button.click()
        self._idle()
        if session.accepted_docking is None:
            raise CheckFailed("accepting the transform did not keep it")
        return f"{len(POINTS)} points, rotation about Z {rz:.4f} rad (000 Table 5: 0.8890)"

    def project_file(self) -> str:
        from core.project import ProjectReview
        from core.project.schema import program_version

        session = self.window.session
        path = self.folder / "self-test.fieldcal"
        session.save(path)
        self._idle()
        if not path.exists() or session.project.dirty:
            raise CheckFailed(f"the project was not saved to {path}")
        summary = ProjectReview.open(path).summary
        if summary.problems:
            raise CheckFailed(f"the saved file has problems: {summary.problems}")
        names = [p.name for p in summary.points]
        if names != list(POINTS) or len(summary.dockings) != 1:
            raise CheckFailed(f"read back points {names} and {len(summary.dockings)} docking(s)")
        if summary.arrays[0].probe_calibration is None:
            raise CheckFailed("the probe calibration is missing from the saved file")
        written_by = summary.header.program_version
        if written_by != program_version():
            raise CheckFailed(f"the file says FieldCal {written_by}, not {program_version()}")
        return (
            f"{path.stat().st_size} bytes, {len(summary.postures)} postures, "
            f"{len(names)} points and the docking read back, written by FieldCal {written_by}"
        )

    def report(self) -> str:
        from core.project import ProjectReview
        from core.report import build_report, write_export

        report = build_report(ProjectReview.open(self.folder / "self-test.fieldcal"))
        pdf = write_export("pdf", report, self.folder / "self-test.pdf")
        html = write_export("html", report, self.folder / "self-test.html")
        if not pdf.read_bytes().startswith(b"%PDF") or pdf.stat().st_size < 10_000:
            raise CheckFailed(f"the report PDF is not a PDF ({pdf.stat().st_size} bytes)")
        if "<html" not in html.read_text(encoding="utf-8")[:500].lower():
            raise CheckFailed("the report HTML is not HTML")
        return f"PDF {pdf.stat().st_size} bytes, HTML {html.stat().st_size} bytes"

    # ---------------------------------------------------------------- helpers
    def _process(self) -> None:
        from PySide6.QtWidgets import QApplication

        QApplication.processEvents()

    def _wait(self, condition: Callable[[], bool], what: str) -> None:
        deadline = time.monotonic() + STEP_TIMEOUT_S
        while not condition():
            self._no_errors_shown(what)
            if time.monotonic() > deadline:
                raise CheckFailed(f"stuck: waited {STEP_TIMEOUT_S:.0f} s for {what}")
            self._process()
            time.sleep(0.01)

    def _idle(self) -> None:
        session = self.window.session
        self._wait(lambda: session.io.pending == 0, "file work to finish")
        self._wait(lambda: not session.runner._live, "solving to finish")
        self._wait(lambda: session.io.pending == 0, "file work to finish")

    def _capture(self, panel) -> None:
        panel.duration.setValue(CAPTURE_S)
        self._wait(panel.capture_button.isEnabled, "the capture button")
        panel.capture_button.click()
        self._wait(lambda: panel.cancel_button.isEnabled(), "the capture to start")
        self._wait(lambda: not panel.cancel_button.isEnabled(), "the capture to finish")
        self._idle()

    def _close(self) -> None:
        import logging

        with contextlib.suppress(Exception):
            if self.window is not None:
                self.window.disconnect()
                self.window.close()
                self._process()
        # The log file is in the temporary folder, which is removed next (Windows cannot
        # remove an open file).
        root = logging.getLogger()
        for handler in list(root.handlers):
            if isinstance(handler, logging.FileHandler):
                handler.close()
                root.removeHandler(handler)


def _default_platform() -> str:
    return {"win32": "windows", "darwin": "cocoa"}.get(sys.platform, "xcb")


def platform_plugin_dirs() -> list[pathlib.Path]:
    """Where Qt looks for platform plugins (before an application exists)."""
    from PySide6.QtCore import QCoreApplication, QLibraryInfo

    dirs = []
    if os.environ.get("QT_QPA_PLATFORM_PLUGIN_PATH"):
        dirs.append(pathlib.Path(os.environ["QT_QPA_PLATFORM_PLUGIN_PATH"]))
    plugins = QLibraryInfo.path(QLibraryInfo.LibraryPath.PluginsPath)
    for base in [*QCoreApplication.libraryPaths(), plugins]:
        if base:
            dirs.append(pathlib.Path(base) / "platforms")
    return list(dict.fromkeys(d for d in dirs if d.is_dir()))


def find_platform_plugin(name: str) -> pathlib.Path | None:
    """The platform plugin file for ``name`` (libqxcb.so, qwindows.dll, libqcocoa.dylib)."""
    for folder in platform_plugin_dirs():
        for candidate in folder.iterdir():
            stem = candidate.name.split(".")[0]
            if stem in (f"libq{name}", f"q{name}"):
                return candidate
    return None


def _traceback_text(error: BaseException) -> str:
    return "".join(traceback.format_exception(error)).rstrip()


def run() -> int:
    return SelfTest().run()

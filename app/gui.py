"""Starting the desktop application (``fieldcal`` and ``fieldcal demo``)."""

from __future__ import annotations

import pathlib
import sys

# In the frozen build app/ sits in the bundle's folder next to resources/, as in the source tree.
RESOURCES = pathlib.Path(__file__).resolve().parents[1] / "resources"
ICONS = RESOURCES / "icons"


def application_icon():
    """The FieldCal icon in every size rendered to resources/icons (PNG: no SVG plugin needed)."""
    from PySide6.QtGui import QIcon

    icon = QIcon()
    for png in sorted(ICONS.glob("fieldcal-*.png")):
        icon.addFile(str(png))
    return icon


def build_app(argv=None):
    from PySide6.QtWidgets import QApplication

    from app.errors import configure_logging, install_excepthook
    from app.theme import apply_theme
    from core.project.schema import program_version

    app = QApplication.instance() or QApplication(list(argv or sys.argv))
    app.setApplicationName("FieldCal")
    app.setOrganizationName("FieldCal")
    app.setApplicationVersion(program_version())
    app.setWindowIcon(application_icon())
    configure_logging()
    install_excepthook()
    apply_theme(app, "sunlight")
    return app


def prepare_demo(window) -> None:
    """A ready demo project: the seed-000 instruments entered and the simulator running."""
    from core.instruments.array import ReceiverArray
    from core.instruments.files import read_array_file, read_transmitter_file

    session = window.session
    session.new_project(
        {
            "project_name": "Demo — seed 000 set-up",
            "site": "Simulated test hall (000 Tables 1–6)",
            "operator": "demo",
            "transmitter_serial": "000-T1",
            "notes": "The built-in simulator plays the receiver and the crew. Move the "
            "simulated array with the Simulator panel at the bottom.",
        }
    )
    info = read_transmitter_file(RESOURCES / "instruments" / "seed000_transmitter.fctx.json")
    # The array file with its calibration σ (0.1 mm per axis), which the simulated array
    # really is off by: the demo's uncertainties are those of a real day.
    array: ReceiverArray = read_array_file(RESOURCES / "instruments" / "seed000_array.json")
    session.set_transmitter(info, "factory file", "seed000_transmitter.fctx.json")
    session.set_array(array, tuple(range(len(array))))
    window.start_simulator(1, len(array))
    window.go_to(2)


def run(*, demo: bool = False, project: str | None = None, argv=None) -> int:
    app = build_app(argv)
    from app.main_window import MainWindow
    from app.session import Session

    window = MainWindow(Session())
    window.show()
    if demo:
        prepare_demo(window)
    elif project:
        window.open_project(str(pathlib.Path(project).resolve()))
    return app.exec()

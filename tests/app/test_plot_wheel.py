"""A live plot on a scrolling page: the wheel is left to the page, it does not zoom the
plot (a glove scrolling the Receivers page over a trace zoomed it out of sight). Qt passes
an ignored wheel event on to the scroll area; a test's sent event is not passed on, so the
test checks that the plot leaves it (seen scrolling under Xvfb)."""

from PySide6.QtCore import QPoint, QPointF, Qt
from PySide6.QtGui import QWheelEvent
from PySide6.QtWidgets import QApplication

from app.widgets.plots import AngleTraceWidget


def wheel_down(widget) -> QWheelEvent:
    centre = QPointF(widget.width() / 2, widget.height() / 2)
    event = QWheelEvent(
        centre,
        QPointF(widget.mapToGlobal(QPoint(int(centre.x()), int(centre.y())))),
        QPoint(0, 0),
        QPoint(0, -360),
        Qt.MouseButton.NoButton,
        Qt.KeyboardModifier.NoModifier,
        Qt.ScrollPhase.NoScrollPhase,
        False,
    )
    QApplication.sendEvent(widget, event)
    return event


def test_the_wheel_over_a_live_trace_is_left_to_the_page(qtbot):
    traces = AngleTraceWidget(["P0", "P1"])
    traces.resize(600, 500)
    qtbot.addWidget(traces)
    traces.show()
    qtbot.waitExposed(traces)
    qtbot.wait(300)  # the first redraws set the ranges
    for plot in traces.plots:
        before = [list(r) for r in plot.getViewBox().viewRange()]
        event = wheel_down(plot.viewport())
        qtbot.wait(20)
        assert not event.isAccepted()
        assert [list(r) for r in plot.getViewBox().viewRange()] == before


def test_a_live_plot_has_no_pan_zoom_or_menu_to_lose_its_view_by(qtbot):
    traces = AngleTraceWidget(["P0", "P1"])
    qtbot.addWidget(traces)
    for plot in traces.plots:
        item = plot.getPlotItem()
        assert not item.menuEnabled()
        assert item.getViewBox().menu is None
        assert item.getViewBox().state["mouseEnabled"] == [False, False]

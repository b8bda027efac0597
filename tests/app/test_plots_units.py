"""Plots say their units and scales (issue 18): the plan view's exaggeration comes from the
docking points and is stated as a person reads it; residual bars name their axis unit."""

import numpy as np

from app.widgets.plots import (
    AngleTraceWidget,
    LivePoseScatter,
    PlanView,
    ResidualBars,
    exaggeration_text,
)


def test_an_off_point_with_a_large_residual_does_not_shrink_the_docking_vectors(qtbot):
    view = PlanView()
    qtbot.addWidget(view)
    east, north = np.array([0.0, 10.0, 20.0, 5.0]), np.array([0.0, 8.0, 1.0, 15.0])
    d_east, d_north = np.array([1.0, -2.0, 1.5, 900.0]), np.array([0.5, 1.0, -1.0, 0.0])
    roles = ["docking", "docking", "docking", "off"]
    view.set_vectors(["1", "2", "3", "4"], east, north, d_east, d_north, roles)
    with_off = view.exaggeration
    view.set_vectors(["1", "2", "3"], east[:3], north[:3], d_east[:3], d_north[:3], roles[:3])
    assert view.exaggeration == with_off  # the off point's 900 mm changed nothing
    assert with_off >= 100
    title = view.plot.getPlotItem().titleLabel.text
    assert "×0" not in title
    assert "1 mm →" in title


def test_exaggeration_is_stated_without_a_zero_factor():
    assert exaggeration_text(2000) == "×2,000 (1 mm → 2 m)"
    assert exaggeration_text(0.5) == "×0.5 (1 mm → 0.5 mm)"


def test_residual_bars_name_their_unit(qtbot):
    bars = ResidualBars("Residuals", "″")
    qtbot.addWidget(bars)
    assert "″" in bars.plot.getAxis("left").labelString()


def test_a_live_trace_keeps_its_time_axis_while_its_window_fills(qtbot):
    """The time axis is the whole window from the first event on, as on a strip chart: a
    range that grew with the data re-ticked both plots once a second for the window's
    first 20 s, and each time stalled the event loop for 40–90 ms (bench/bench_gui.py)."""
    traces = AngleTraceWidget(["P0", "P1"], window_s=20.0, rate_hz=50.0)
    qtbot.addWidget(traces)
    traces.show()
    qtbot.waitExposed(traces)
    rng = np.random.default_rng(3)
    ranges = []
    for second in range(12):
        t = second + np.arange(50) / 50.0
        theta = 1.0 + 1e-5 * rng.normal(size=(50, 2))
        traces.append(np.zeros(50, dtype=int), t, theta)
        traces.redraw()
        ranges.append([tuple(plot.getViewBox().viewRange()[0]) for plot in traces.plots])
    assert all(r == ranges[0] for r in ranges)
    (left, right), _ = ranges[0]
    assert left < -20.0 < -19.0 < 0.0 <= right < 1.0  # the window, with a little padding


def test_the_pose_scatter_builds_one_transmitter_plot_per_turn_of_the_event_loop(qtbot):
    """Four transmitters' first poses: one plot built per timer tick, not four at once (that
    froze the window for half a second while streaming); every one drawn once built."""
    from core.station.live_poses import FAILURE_WORDS, LivePoseState, TransmitterTrace

    scatter = LivePoseScatter()
    scatter.timer.stop()  # the test turns the loop by hand
    qtbot.addWidget(scatter)
    scatter.show()
    qtbot.waitExposed(scatter)
    rng = np.random.default_rng(4)
    traces = tuple(
        TransmitterTrace(
            transmitter_id=k,
            source="simulator's model",
            time_s=np.arange(20) / 50.0,
            positions=np.array([1e4, 0.0, 0.0]) + rng.normal(0.0, 0.3, (20, 3)),
            epochs=20,
            solved=20,
            failures=dict.fromkeys(FAILURE_WORDS, 0),
            variance_factor=1.0,
        )
        for k in range(4)
    )
    scatter.show_state(LivePoseState(traces, window_s=10.0, version=1, batches=1))
    built = []
    for _ in range(4):
        scatter._tick()
        built.append(len(scatter.cells))
    assert built == [1, 2, 3, 4]
    for _ in range(4):
        scatter._tick()
    for cell in scatter.cells.values():
        assert len(cell.scatter.getData()[0]) == 20

"""Plots say their units and scales (issue 18): the plan view's exaggeration comes from the
docking points and is stated as a person reads it; residual bars name their axis unit."""

import numpy as np

from app.widgets.plots import PlanView, ResidualBars, exaggeration_text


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

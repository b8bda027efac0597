"""Map grids from extents and a step, and maps computed in blocks for a progress bar (the
same maps as in one go)."""

import numpy as np
import pytest

from core.errors import InputError
from core.network import Station
from core.scenes import seed001 as sc
from core.scenes.seed000 import seed000_array, seed000_transmitter
from core.uncertainty import maps
from core.uncertainty.maps import MapGrid, axis_values, check_size, network_map, resection_map


class Stop(Exception):
    pass


def assert_same_map(a, b):
    for name in ("radius", "mean_error", "std", "covariance", "determined"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.component_radius.keys() == b.component_radius.keys()
    for key in a.component_radius:
        np.testing.assert_array_equal(a.component_radius[key], b.component_radius[key])
    assert a.assumptions == b.assumptions


def test_blocked_resection_map_equals_one_call(monkeypatch):
    monkeypatch.setattr(maps, "PROGRESS_BLOCK_POINTS", 97)  # blocks that do not divide
    grid = MapGrid.horizontal(-1000.0, np.linspace(-9000, 9000, 23), np.linspace(-9000, 9000, 19))
    station = Station(seed000_transmitter(), np.eye(3), np.zeros(3))
    array = seed000_array(0.05)
    reports = []
    blocked = resection_map(
        station, array, grid, postures=2, progress=lambda f, m: reports.append((f, m))
    )
    plain = resection_map(station, array, grid, postures=2)
    assert_same_map(blocked, plain)
    assert not blocked.determined.all()  # the grid reaches beyond the fans: NaNs survive
    fractions = [f for f, _ in reports]
    assert fractions[0] == 0.0
    assert fractions[-1] == 1.0
    assert len(fractions) == 1 + int(np.ceil(23 * 19 / 97))
    assert reports[-1][1] == "437 of 437 points"


def test_blocked_network_map_with_station_covariances_equals_one_call(monkeypatch):
    monkeypatch.setattr(maps, "PROGRESS_BLOCK_POINTS", 50)
    grid = MapGrid.box(np.linspace(0, 10000, 6), np.linspace(1000, 10000, 5), [-2000.0, 0, 2000])
    stations = sc.table_i_stations()
    cov = np.stack([np.diag([1e-10] * 3 + [0.01] * 3)] * 2)
    blocked = network_map(stations, grid, station_covariances=cov, progress=lambda f, m: None)
    plain = network_map(stations, grid, station_covariances=cov)
    assert_same_map(blocked, plain)
    assert blocked.radius.shape == (6, 5, 3)


def test_a_raising_progress_abandons_the_map(monkeypatch):
    monkeypatch.setattr(maps, "PROGRESS_BLOCK_POINTS", 10)
    grid = MapGrid.vertical(10000.0, np.linspace(0, 10000, 10), np.linspace(-5000, 5000, 10))
    calls = []

    def stop_halfway(fraction, message):
        calls.append(fraction)
        if fraction >= 0.5:
            raise Stop()

    with pytest.raises(Stop):
        network_map(sc.table_i_stations(), grid, progress=stop_halfway)
    assert calls[-1] == pytest.approx(0.5)


def test_axis_values_include_both_ends_and_divide_the_span():
    np.testing.assert_allclose(axis_values(0, 10000, 2500), [0, 2500, 5000, 7500, 10000])
    # 10 m in steps of about 3 m: four intervals of 2.5 m (never a step longer than asked).
    values = axis_values(0, 10000, 3000)
    np.testing.assert_allclose(values, [0, 2500, 5000, 7500, 10000])
    assert np.all(np.diff(values) <= 3000)
    np.testing.assert_allclose(axis_values(-500, -500, 100), [-500])
    assert len(axis_values(-12000, 12000, 250)) == 97
    with pytest.raises(InputError, match="step must be positive"):
        axis_values(0, 1, 0)
    with pytest.raises(InputError, match="runs backwards"):
        axis_values(5, 1, 1)
    with pytest.raises(InputError, match="far too many"):
        axis_values(0, 1e9, 1)
    with pytest.raises(InputError, match="finite"):
        axis_values(0, float("nan"), 1)
    assert check_size((100, 100)) == 10000
    with pytest.raises(InputError, match="larger grid step"):
        check_size((1000, 1000, 2))

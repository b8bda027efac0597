"""Maps over a working volume (001 Figs 8–9) and the crew's planning answers."""

import numpy as np
import pytest

from core.errors import InputError
from core.scenes import seed001 as sc
from core.scenes.seed000 import seed000_array, seed000_transmitter
from core.uncertainty.coverage import radial_quantile
from core.uncertainty.maps import MapGrid, network_map, resection_map
from core.uncertainty.planning import (
    DEFAULT_WEIGHT_DRAWS,
    expect_at,
    rank_placements,
    upright_stations,
    with_added_station,
)
from core.uncertainty.points import AngleNoise, predict_network, predict_resection

# 001 §V.A.3 and the whole-space maps: 15″ + 5″ × rand. Its random part, uniform over 5″,
# has σ = 5″/√12.
UNIFORM_5 = AngleNoise.of_reading(5 / np.sqrt(12) * sc.ARCSEC)


def test_map_values_are_indexed_like_the_axes():
    x = np.linspace(0, 10000, 7)
    z = np.linspace(-5000, 5000, 5)
    grid = MapGrid.vertical(10000.0, x, z)
    m = network_map(sc.table_i_stations(), grid, noise=UNIFORM_5)
    assert m.radius.shape == (7, 5)
    i, j = 2, 4
    point = np.array([x[i], 10000.0, z[j]])
    np.testing.assert_allclose(grid.points[i, j], point)
    direct = predict_network(sc.table_i_stations(), point, noise=UNIFORM_5)
    assert m.radius[i, j] == pytest.approx(direct.radius()[0], rel=1e-9)
    np.testing.assert_allclose(m.covariance[i, j], direct.covariance[0], rtol=1e-12)
    assert m.component_radius["angle noise"][i, j] == pytest.approx(m.radius[i, j], rel=1e-9)


def test_plane_grids_and_bad_grids():
    g = MapGrid.plane((0, 0, 0), (1, 1, 0), (0, 0, 2), [0, 1], [0, 3, 6])
    np.testing.assert_allclose(g.points[1, 2], [np.sqrt(0.5), np.sqrt(0.5), 6])
    assert MapGrid.box([0, 1], [0, 1, 2], [5]).shape == (2, 3, 1)
    with pytest.raises(InputError, match="parallel"):
        MapGrid.plane((0, 0, 0), (1, 0, 0), (2, 0, 0), [0], [0])
    with pytest.raises(InputError, match="axis"):
        MapGrid.horizontal(0.0, [], [1.0])
    with pytest.raises(InputError, match="MapGrid"):
        network_map(sc.table_i_stations(), np.zeros((3, 3)))


@pytest.mark.slow
def test_001_whole_space_mean_error_matches_simulated_positioning():
    # 001 Figs 8–9 / Table VIII: the real ML intersection on simulated angles over the 10 m
    # cube (core.scenes.seed001), with the zero-mean part of 15″ + 5″×rand, against the
    # map's predicted mean distance error at the same grid points.
    zero_mean = sc.ScanAngleError(-2.5, 5.0, "uniform")
    experiment = sc.whole_space_experiment(
        sc.table_i_stations(), step=1000.0, error=zero_mean, seed=4
    )
    points = experiment.points
    predicted = predict_network(sc.table_i_stations(), points, noise=UNIFORM_5)
    from core.uncertainty.coverage import mean_radial_error

    me = mean_radial_error(predicted.covariance)
    simulated = experiment.errors["ML (angles)"]
    both = np.isfinite(me) & np.isfinite(simulated)
    assert both.sum() > 0.95 * len(points)
    assert np.mean(simulated[both]) == pytest.approx(np.mean(me[both]), rel=0.06)
    # Point by point: the predicted 95 % radius holds at least 95 % of the draws. More (about
    # 97.5 %), because 001's uniform angle errors have lighter tails than the normal ones
    # the radius assumes — it is conservative for them.
    r95 = radial_quantile(predicted.covariance)
    inside = np.mean(simulated[both] <= r95[both])
    assert 0.95 <= inside <= 0.99


def test_001_error_grows_away_from_the_transmitters():
    # 001 §V.A.3 on Figs 8–9: "as the receiver is further away from the transmitters, the
    # positioning error becomes larger and larger".
    # Beyond the region near the baseline, where the two stations' bearings meet at a
    # grazing angle, the error grows with the distance.
    y = np.linspace(1000, 10000, 10)
    grid = MapGrid.horizontal(0.0, [5000.0], y)
    m = network_map(sc.table_i_stations(), grid, noise=UNIFORM_5)
    assert np.all(np.diff(m.radius[0, 3:]) > 0)
    assert m.radius[0, -1] > 2 * m.radius[0, 3]
    assert m.radius[0, 0] > m.radius[0, 3]
    # And the baseline itself (Y = 0) cannot be intersected: the fans' planes meet in a line.
    on_baseline = network_map(sc.table_i_stations(), MapGrid.horizontal(0.0, [5000.0], [0.0]))
    assert not on_baseline.determined.any()


def test_resection_map_grows_with_range_and_reports_coverage():
    tx, array = seed000_transmitter(), seed000_array(position_sigma=0.05)
    grid = MapGrid.horizontal(-1000.0, np.linspace(2000, 16000, 8), [0.0, 3000.0], frame="tx")
    m = resection_map(tx, array, grid)
    assert m.determined.all()
    assert np.all(np.diff(m.radius[:, 0]) > 0)
    assert set(m.component_radius) == {"angle noise", "array calibration"}
    s = m.summary()
    assert s["determined"] == 16
    assert s["radius_min"] < s["radius_median"] < s["radius_max"]
    # Too close for the 25.6° fan 1: the receivers 1 m above the probe are out of reach.
    near = resection_map(tx, array, MapGrid.horizontal(-1000.0, [800.0], [0.0], frame="tx"))
    assert not near.determined.any()
    assert np.isnan(near.radius).all()


# ---------------------------------------------------------------- planning answers
def test_expect_at_gives_the_crew_one_number_and_its_assumptions():
    tx, array = seed000_transmitter(), seed000_array(position_sigma=0.1)
    nest = [9558.6, 1474.0, -1126.5]
    a = expect_at(tx, nest, array=array, postures=4)
    reference = predict_resection(tx, array, nest, postures=4, weight_draws=DEFAULT_WEIGHT_DRAWS)
    assert a.radius == pytest.approx(reference.radius()[0])
    assert f"expect ± {a.radius:.2f} mm (95 %)" in a.message
    assert a.dominant == "array calibration"
    assert "Array calibration makes up" in a.message
    assert "array calibration σ 0.1 mm" in a.assumptions
    assert "100 revolution(s) averaged" in a.assumptions
    assert sum(a.shares.values()) == pytest.approx(1.0)
    np.testing.assert_allclose(a.expanded, 1.959963985 * a.std)
    # A different coverage probability gives a different radius, said so.
    a99 = expect_at(tx, nest, array=array, postures=4, probability=0.99)
    assert a99.radius > a.radius
    assert "(99 %)" in a99.message


def test_expect_at_says_when_a_point_is_not_covered():
    a = expect_at(sc.table_i_stations(), [5000.0, 0.0, 0.0])
    assert not a.determined
    assert np.isnan(a.radius)
    assert "not covered" in a.message
    assert "two transmitters" in a.message
    tx = seed000_transmitter()
    b = expect_at(tx, [800.0, 0.0, -1000.0], array=seed000_array())
    assert not b.determined
    assert "receivers" in b.message


def test_expect_at_refuses_incomplete_layouts():
    with pytest.raises(InputError, match="receiver array"):
        expect_at(seed000_transmitter(), [9000.0, 0, 0])
    with pytest.raises(InputError, match="two or more"):
        expect_at([sc.table_i_stations()[0]], [9000.0, 0, 0])
    with pytest.raises(InputError, match="three coordinates"):
        expect_at(sc.table_i_stations(), [1.0, 2.0])


def test_best_second_transmitter_for_001_targets():
    t1 = sc.table_i_stations()[0]
    positions = [[10000, 0, 0], [300, 0, 0], [10000, 10000, 0], [5000, 20000, 0]]
    candidates = with_added_station([t1], sc.table_i_transmitter(), positions)
    targets = np.array(sc.TABLE_V_RECEIVERS)
    ranking = rank_placements(candidates, targets, noise=UNIFORM_5)
    assert ranking.covered.tolist() == [6, 6, 6, 6]
    # A 0.3 m baseline is the worst; the ranking is by the worst radius.
    assert ranking.order[-1] == 1
    assert ranking.worst[ranking.best] == np.nanmin(ranking.worst)
    assert ranking.table()[0]["name"] == ranking.names[ranking.best]
    assert "Best placement" in ranking.message
    assert "stations at" in ranking.names[0]
    by_mean = rank_placements(candidates, targets, noise=UNIFORM_5, criterion="mean")
    assert by_mean.mean[by_mean.best] == np.nanmin(by_mean.mean)


def test_coverage_comes_before_precision_in_the_ranking():
    tx, array = seed000_transmitter(), seed000_array(position_sigma=0.05)
    targets = np.array([[8000.0, 0.0, -1000.0], [9000.0, 2000.0, -1000.0], [5800.0, 0, -1000]])
    # Far away every target is covered; close by, the nearest target's receivers are
    # beyond the fans, although the others are measured better.
    far, near = upright_stations(tx, [[-6000.0, 0.0, 0.0], [5000.0, 0.0, 0.0]])
    ranking = rank_placements([near, far], targets, array=array, names=["near", "far"])
    assert ranking.covered.tolist() == [2, 3]
    assert ranking.names[ranking.best] == "far"
    assert "covers 3 of 3" in ranking.message
    with pytest.raises(InputError, match="criterion"):
        rank_placements([far], targets, array=array, criterion="median")
    with pytest.raises(InputError, match="names"):
        rank_placements([far], targets, array=array, names=["a", "b"])
    with pytest.raises(InputError, match="Targets"):
        rank_placements([far], [[1.0, 2.0]], array=array)


def test_points_exactly_at_a_fan_limit_are_quietly_undetermined():
    # (0, 500, -500) is at exactly T1's 45° fan limit: an infinite angle derivative.
    # The test suite turns RuntimeWarnings into errors, so this also checks that none leaks.
    points = np.array([[0.0, 500.0, -500.0], [5000.0, 10000.0, 400.0]])
    p = predict_network(sc.table_i_stations(), points, station_covariances=np.zeros((2, 6, 6)))
    np.testing.assert_array_equal(np.isfinite(p.radius()), p.determined)
    assert p.determined[1]
    tx, array = seed000_transmitter(), seed000_array()
    limit = np.tan(tx.elevation_limits()[0])
    probe = [4000.0, 0.0, -4000.0 * limit]
    assert np.isfinite(predict_resection(tx, array, [probe, [9000.0, 0.0, -1000.0]]).radius()[1])

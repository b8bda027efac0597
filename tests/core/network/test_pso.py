"""The vectorized particle swarm (001 eqs 33–36) and the PSO calibration."""

import numpy as np
import pytest

from core.errors import InputError
from core.network import SwarmSettings, calibrate_network, network_problem, particle_swarm
from core.network.model import NetworkModel, NetworkState
from core.scenes import seed001 as sc


def test_swarm_finds_the_minimum_of_a_shifted_bowl():
    centre = np.linspace(-0.7, 0.9, 8)

    def bowl(X):
        return np.sum((X - centre) ** 2 * np.arange(1, 9), axis=1)

    calls = []

    def counted(X):
        calls.append(len(X))
        return bowl(X)

    result = particle_swarm(
        counted,
        -np.ones(8) * 2,
        np.ones(8) * 2,
        np.random.default_rng(1),
        settings=SwarmSettings(tolerance=1e-10),
    )
    assert result.stopped == "tolerance"
    np.testing.assert_allclose(result.x, centre, atol=1e-4)
    assert result.fitness <= 1e-10
    assert result.evaluations == sum(calls) == (result.generations + 1) * 64
    assert np.all(np.diff(result.history) <= 0)  # the best never gets worse
    again = particle_swarm(
        bowl,
        -np.ones(8) * 2,
        np.ones(8) * 2,
        np.random.default_rng(1),
        settings=SwarmSettings(tolerance=1e-10),
    )
    np.testing.assert_array_equal(again.x, result.x)


def test_swarm_stays_in_its_box_and_reports_stalling():
    def slope(X):
        return -X.sum(axis=1)  # best at the upper corner

    result = particle_swarm(
        slope,
        np.zeros(3),
        np.ones(3),
        np.random.default_rng(2),
        settings=SwarmSettings(tolerance=-np.inf, stall_generations=30),
    )
    np.testing.assert_allclose(result.x, 1.0)
    assert result.stopped == "stalled"


def test_swarm_settings_are_checked():
    with pytest.raises(InputError):
        SwarmSettings(particles=1)
    with pytest.raises(InputError):
        particle_swarm(lambda X: X[:, 0], np.ones(2), np.zeros(2), np.random.default_rng(0))


@pytest.mark.slow
def test_pso_calibration_of_the_001_scene():
    """001's algorithm on its scene, from a start a few millimetres off: it gets most of the
    way, with far more evaluations and a far worse objective than least squares."""
    stations = sc.table_i_stations()
    frame = sc.table_i_frame()
    angles = sc.TABLE_I_ERROR.apply(sc.observe(stations, frame), np.random.default_rng(0))
    distances = [
        (i, j, float(np.linalg.norm(frame[i] - frame[j]))) for i, j, _ in sc.frame_distance_pairs()
    ]
    problem = network_problem(
        [s.transmitter for s in stations], angles, distances=distances, internal="none"
    )
    exact = calibrate_network(problem, form="paper")
    rng = np.random.default_rng(4)
    start = NetworkState(
        np.stack([s.rotation for s in exact.stations]),
        np.stack([s.translation for s in exact.stations]) + np.array([[0, 0, 0], [2.0, 0.0, -1.5]]),
        exact.internals,
        exact.receivers + rng.uniform(-1.5, 1.5, exact.receivers.shape),
    )
    settings = SwarmSettings(max_generations=800, stall_generations=200)
    pso = calibrate_network(problem, algorithm="pso", swarm=settings, initial=start, rng=3)
    lm = calibrate_network(problem, form="paper", initial=start)
    assert pso.algorithm == "pso"
    assert pso.form == "paper"
    assert pso.evaluations > 100 * lm.evaluations
    paper = NetworkModel(problem, start, "paper")
    start_cost = np.max(np.abs(paper.residuals(np.zeros(paper.layout.size))))
    assert pso.cost < 0.05 * start_cost  # max |e|, 001 eq 33
    start_error = np.max(np.abs(start.receivers - exact.receivers))
    # A small max |e| does not make accurate receivers: they slide along the bearing lines.
    assert np.max(np.abs(pso.receivers - exact.receivers)) < start_error
    np.testing.assert_allclose(lm.receivers, exact.receivers, atol=1e-6)
    lm_max = max(np.nanmax(np.abs(lm.residuals_mm)), np.max(np.abs(lm.distance_residuals)))
    assert lm_max < 1e-6 < pso.cost
    assert pso.covariance.shape == lm.covariance.shape
    same = calibrate_network(problem, algorithm="pso", swarm=settings, initial=start, rng=3)
    np.testing.assert_array_equal(same.receivers, pso.receivers)

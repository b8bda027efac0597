"""Progress reports and cancellation of a network calibration (the GUI's progress bar and
Cancel button rest on these)."""

import numpy as np
import pytest

from core.errors import InputError
from core.network import SwarmSettings, calibrate_network, network_problem, particle_swarm
from core.project import NetworkSettings
from core.scenes import seed001 as sc


class Stop(Exception):
    pass


def table_i_problem(seed=0):
    rng = np.random.default_rng(seed)
    stations = sc.table_i_stations()
    angles = sc.SECTION_VA3_ERROR.apply(sc.observe(stations, sc.table_i_frame()), rng)
    return network_problem(
        [s.transmitter for s in stations],
        angles,
        sigma=1e-5,
        distances=sc.frame_distance_pairs(),
        internal="none",
    )


@pytest.mark.parametrize(
    ("algorithm", "extra"),
    [("lm", {}), ("pso", {"swarm": SwarmSettings(particles=16, max_generations=60)})],
)
def test_progress_rises_to_one_and_does_not_change_the_result(algorithm, extra):
    problem = table_i_problem()
    reports = []
    with_progress = calibrate_network(
        problem, algorithm=algorithm, progress=lambda f, m: reports.append((f, m)), **extra
    )
    without = calibrate_network(problem, algorithm=algorithm, **extra)
    fractions = np.array([f for f, _ in reports])
    assert fractions[0] == 0.0
    assert fractions[-1] == 1.0
    assert np.all(np.diff(fractions) >= 0)
    assert np.all((fractions >= 0) & (fractions <= 1))
    assert all(isinstance(m, str) and m for _, m in reports)
    # More than the start and the end: the adjustment itself reports.
    assert np.sum((fractions > 0.05) & (fractions < 0.95)) >= 3
    np.testing.assert_array_equal(with_progress.receivers, without.receivers)
    np.testing.assert_array_equal(with_progress.covariance, without.covariance)
    assert with_progress.iterations == without.iterations


@pytest.mark.parametrize("algorithm", ["lm", "pso"])
def test_a_raising_progress_abandons_the_calibration(algorithm):
    problem = table_i_problem()
    seen = []

    def cancel_in_adjustment(fraction, message):
        seen.append(fraction)
        if fraction > 0.05:
            raise Stop()

    with pytest.raises(Stop):
        calibrate_network(
            problem,
            algorithm=algorithm,
            swarm=SwarmSettings(particles=16, max_generations=500),
            progress=cancel_in_adjustment,
        )
    assert max(seen) < 0.95  # it stopped inside the adjustment, not after it


def test_swarm_callback_sees_every_generation_and_can_stop_it():
    def bowl(X):
        return np.sum(X**2, axis=1)

    calls = []
    result = particle_swarm(
        bowl,
        -np.ones(3),
        np.ones(3),
        np.random.default_rng(3),
        settings=SwarmSettings(particles=8, max_generations=40, tolerance=0.0),
        callback=lambda g, f: calls.append((g, f)),
    )
    assert [g for g, _ in calls] == list(range(1, result.generations + 1))
    np.testing.assert_array_equal([f for _, f in calls], result.history[1:])

    def stop_at_five(generation, best):
        if generation == 5:
            raise Stop()

    with pytest.raises(Stop):
        particle_swarm(
            bowl,
            -np.ones(3),
            np.ones(3),
            np.random.default_rng(3),
            settings=SwarmSettings(particles=8, max_generations=40, tolerance=0.0),
            callback=stop_at_five,
        )


def test_progress_is_no_stored_setting_of_a_network_calibration():
    with pytest.raises(InputError, match="Unknown network-calibration option"):
        NetworkSettings({"progress": print})
    assert NetworkSettings({"max_evaluations": 300}).options["max_evaluations"] == 300

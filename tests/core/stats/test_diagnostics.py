"""Every solver result states how its solve went in one shape (issue 16)."""

import math

import numpy as np
import pytest

from core.station.postures import combine_postures
from core.station.probe import calibrate_probe
from core.stats.diagnostics import SolveDiagnostics, alpha_of, chi2_tail
from tests.core.station.test_probe import SIGMA, measured_scene, solve


def test_the_global_test_is_judged_at_alpha_and_absent_without_redundancy():
    assert SolveDiagnostics(True, 3, 1.0, 5, 0.2, 0.05).global_test_passed is True
    assert SolveDiagnostics(True, 3, 9.0, 5, 0.001, 0.05).global_test_passed is False
    assert SolveDiagnostics(True, 0, math.nan, 0, math.nan, 0.05).global_test_passed is None
    assert "FAILED" in SolveDiagnostics(True, 3, 9.0, 5, 0.001, 0.05).summary()
    assert "did NOT converge" in SolveDiagnostics(False, 50, 1.0, 5, 0.3, 0.05).summary()


def test_the_tail_probability_and_the_level_agree_with_scipy():
    from scipy import stats

    assert chi2_tail(7.8, 3) == pytest.approx(stats.chi2.sf(7.8, 3))
    assert alpha_of(stats.norm.isf(0.005)) == pytest.approx(0.01)


def test_a_posture_set_reports_its_spread_test_as_its_global_test():
    rng = np.random.default_rng(3)
    points = rng.normal(scale=0.1, size=(5, 3))
    points[3] += 2.0  # one posture off the nest
    posture_set = combine_postures(points, covariances=np.tile(np.eye(3) * 0.01, (5, 1, 1)))
    d = posture_set.diagnostics
    assert d.redundancy == posture_set.dof == 12
    assert d.global_test_p == pytest.approx(posture_set.p_value)
    assert d.global_test_passed is False
    assert any("disagrees" in n for n in d.notes)
    assert "point (" in posture_set.summary()
    assert "global test FAILED" in posture_set.summary()


def test_a_probe_calibration_reports_convergence_and_its_fit():
    tx, measured, _table2, _offset, _nest, postures = measured_scene()
    results = solve(tx, measured, postures, np.random.default_rng(1), sigma=SIGMA)
    calibration = calibrate_probe(results, tx=tx, array=measured)
    d = calibration.diagnostics
    assert d.converged
    assert d.iterations == calibration.iterations
    assert d.redundancy == calibration.dof
    assert d.global_test_p == pytest.approx(calibration.p_value)
    assert calibration.summary().startswith("probe tip (")


def test_a_probe_calibration_cut_short_says_it_did_not_converge():
    tx, measured, _table2, _offset, _nest, postures = measured_scene()
    results = solve(tx, measured, postures, np.random.default_rng(1), sigma=SIGMA)
    calibration = calibrate_probe(results, tx=tx, array=measured, max_iterations=1)
    assert not calibration.converged
    assert "did NOT converge" in calibration.summary()

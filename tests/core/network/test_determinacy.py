"""Determinacy: 001's counting rule (eq 25), FieldCal's gauge-aware count, the Jacobian's rank,
the a-priori precision, and the messages that say what to add."""

import numpy as np
import pytest

from core.network import (
    UnderdeterminedNetworkError,
    calibrate_network,
    check_determinacy,
    network_problem,
)
from core.network.determinacy import assess
from core.network.model import NetworkState, nominal_internals
from core.scenes import seed001 as sc

SIGMA = 1e-5


def scene(receivers, *, distances=True, internal="all", known=()):
    stations = sc.table_i_stations()
    points = np.asarray(receivers, dtype=float)
    pairs = [
        (i, j, float(np.linalg.norm(points[i] - points[j]))) for i, j in sc.all_pairs(len(points))
    ]
    problem = network_problem(
        [s.transmitter for s in stations],
        sc.observe(stations, points),
        sigma=SIGMA,
        distances=pairs if distances else (),
        internal=internal,
        known_points=known,
    )
    truth = NetworkState(
        np.stack([s.rotation for s in stations]),
        np.stack([s.translation for s in stations]),
        nominal_internals(problem),
        points.copy(),
    )
    return problem, truth


def spread_receivers(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.c_[
        rng.uniform(2000, 8000, n), rng.uniform(5000, 9000, n), rng.uniform(-1500, 1500, n)
    ]


def test_001_counting_rule_as_printed_and_with_the_gauge():
    problem, _ = scene(sc.table_i_frame())
    d = assess(problem)
    # 001 eq 26: "39 equations and 38 unknown parameters".
    assert (d.paper_equations, d.paper_unknowns) == (39, 38)
    # The gauge (T1's origin and axes, X towards T2) fixes six of them.
    assert (d.equations, d.unknowns, d.gauge_constraints) == (39, 32, 6)
    assert d.determined
    assert d.rank is None  # counting only


def test_five_receivers_without_distances_are_refused_with_what_to_add():
    problem, _ = scene(sc.table_i_frame()[:5], distances=False)
    with pytest.raises(UnderdeterminedNetworkError) as caught:
        calibrate_network(problem)
    error = caught.value
    assert "20 equations for 29 unknowns (9 missing)" in error.message
    assert "No known distance fixes the scale" in error.message
    assert "scale bar" in error.hint
    assert "9 more known distances" in error.hint
    assert error.determinacy.rank is None


def test_five_receivers_with_distances_suffice_where_001_asks_for_six():
    """001 §III.A case (3): 'at least six receivers' — it counts the six gauge parameters
    as unknowns. Five receivers with their ten distances are determined."""
    problem, truth = scene(spread_receivers(5), internal="none")
    d = check_determinacy(problem, truth)
    assert d.paper_equations < d.paper_unknowns  # 30 < 20 + 15 by eq 25 as printed
    assert (d.equations, d.unknowns) == (30, 21)
    assert d.determined
    assert d.usable
    assert d.rank == 21
    cal = calibrate_network(problem)
    np.testing.assert_allclose(cal.receivers, truth.receivers, atol=1e-5)


def test_twenty_receivers_without_distances_still_lack_a_scale():
    """001 case (4) says twenty receivers calibrate two transmitters without distances;
    by count they do, but nothing fixes the network's size."""
    problem, _ = scene(spread_receivers(20), distances=False)
    d = assess(problem)
    assert d.paper_equations >= d.paper_unknowns  # 80 ≥ 80
    assert not d.determined
    assert any("scale" in p for p in d.problems)


def test_a_receiver_seen_by_one_transmitter_is_named():
    problem, _ = scene(sc.table_i_frame(), internal="none")
    angles = np.array(problem.angles)
    angles[1, 4] = np.nan
    problem = network_problem(
        problem.transmitters, angles, sigma=SIGMA, distances=problem.distances, internal="none"
    )
    d = check_determinacy(problem)
    assert not d.determined
    assert any("Receiver R5 is seen by T1 only" in p for p in d.problems)
    assert any("second transmitter see R5" in a for a in d.advice)


def test_a_transmitter_that_sees_too_little_is_named():
    problem, _ = scene(spread_receivers(12))
    angles = np.array(problem.angles)
    angles[0, 2:] = np.nan  # T1 sees two receivers only
    problem = network_problem(
        problem.transmitters, angles, sigma=SIGMA, distances=problem.distances
    )
    d = assess(problem)
    assert not d.determined
    assert any(
        p.startswith("Transmitter T1 has 4 angles (2 receivers with both fans)") for p in d.problems
    )
    assert any("fix its internal parameters" in a for a in d.advice)


def test_rank_deficiency_that_counting_cannot_see():
    """Two known points fix a line, not a frame: the network may still turn about that line.
    Counting passes; the Jacobian's rank does not."""
    points = spread_receivers(10, seed=3)
    known = [(0, tuple(points[0])), (1, tuple(points[1]))]
    problem, truth = scene(points, distances=False, internal="none", known=known)
    d = check_determinacy(problem, truth)
    assert d.equations >= d.unknowns
    assert not d.determined
    assert d.rank == d.unknowns - 1
    assert "rank" in d.message
    assert any(n.endswith((".rx", ".ry", ".rz")) for n in d.unfixed)
    with pytest.raises(UnderdeterminedNetworkError, match="rank"):
        calibrate_network(problem, initial=truth)


def test_001_scene_with_all_internal_parameters_is_determined_only_in_theory():
    problem, truth = scene(sc.table_i_frame())
    d = check_determinacy(problem, truth)
    assert d.determined  # full rank...
    assert not d.usable  # ...but useless
    assert d.condition_number > 1e6
    names = [n for n, _, _ in d.loose]
    assert any(n.endswith(("theta_off", "delta_z")) for n in names)
    assert "determined only in theory" in d.message
    assert "internal='none'" in d.hint
    with pytest.raises(UnderdeterminedNetworkError, match="only in theory"):
        calibrate_network(problem)
    forced = calibrate_network(problem, allow_weak=True, scale_by_variance_factor=False)
    loosest = dict((n, s) for n, s in zip(forced.parameter_names, forced.std, strict=True))
    for name, std, _ in d.loose:
        assert loosest[name] == pytest.approx(std, rel=0.05)
    assert any("only in theory" in note for note in forced.notes)
    # Fixing the internal parameters makes the same scene usable.
    fixed, truth = scene(sc.table_i_frame(), internal="none")
    assert check_determinacy(fixed, truth).usable


def test_initial_estimate_failure_is_reported_not_raised():
    points = spread_receivers(12, seed=4)
    problem, _ = scene(points, distances=False)
    far = [(0, 11, 5000.0)]  # one scale bar, but no frame and too few common receivers
    angles = np.array(problem.angles)
    angles[1, 3:] = np.nan
    problem = network_problem(
        problem.transmitters, angles, sigma=SIGMA, distances=far, internal="none"
    )
    d = check_determinacy(problem)
    assert not d.determined
    assert d.problems

"""Docking with blunders: the consensus start, hard rejection, tied suspects, wrong IDs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.docking import identities
from core.docking.consensus import EXHAUSTIVE_SUBSETS, consensus, point_tolerance
from core.docking.control_points import ControlPointSet
from core.docking.estimate import dock, estimate
from core.docking.transform import Helmert
from core.errors import FieldCalError, GeometryError
from core.scenes.seed000 import seed000_site_from_tx

TRUTH = seed000_site_from_tx()
SOURCE_SIGMA, TARGET_SIGMA = 0.5, 1.0


def site(rng, n):
    x = rng.uniform(-12000.0, 12000.0, (n, 3))
    x[:, 2] = rng.uniform(-1500.0, 2500.0, n)
    y = TRUTH.apply(x) + rng.normal(scale=TARGET_SIGMA, size=x.shape)
    return x + rng.normal(scale=SOURCE_SIGMA, size=x.shape), y, x


def cov(n, sigma):
    return np.tile(np.eye(3) * sigma**2, (n, 1, 1))


def max_z(result, x_good):
    """Largest shift of a good point from the truth, in its predicted standard deviations."""
    apriori = Helmert(
        result.rotation, result.translation, result.scale, True, result.covariance_apriori
    )
    moved, c = apriori.apply_with_covariance(x_good, np.zeros((len(x_good), 3, 3)))
    shift = np.linalg.norm(moved - TRUTH.apply(x_good), axis=1)
    return float(np.max(shift / np.sqrt(np.trace(c, axis1=1, axis2=2))))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(6, 10),
    size=st.sampled_from([300.0, 1000.0, 4000.0]),
)
def test_one_blunder_is_rejected_named_and_the_transform_stays_within_its_sigma(seed, n, size):
    rng = np.random.default_rng(seed)
    x, y, x_true = site(rng, n)
    k = int(rng.integers(n))
    direction = rng.normal(size=3)
    x[k] += size * direction / np.linalg.norm(direction)
    result = estimate(
        x, y, robust=True, source_covariance=SOURCE_SIGMA, target_covariance=TARGET_SIGMA
    )
    assert result.points.weights[k] == 0.0
    assert result.rejected == (str(k + 1),)
    assert any(f"rejected: {k + 1} " in note for note in result.notes)
    assert result.global_test_passed
    good = np.arange(n) != k
    assert max_z(result, x_true[good]) < 5.0
    # Plain least squares is pulled away but says so.
    plain = estimate(x, y, source_covariance=SOURCE_SIGMA, target_covariance=TARGET_SIGMA)
    assert not plain.global_test_passed


def test_the_consensus_scores_every_subset_or_a_seeded_sample():
    rng = np.random.default_rng(4)
    x, y, _ = site(rng, 8)
    y[3] += 500.0
    tolerance = point_tolerance(cov(8, TARGET_SIGMA), cov(8, SOURCE_SIGMA), 0.001)
    found = consensus(x, y, tolerance, scale_free=True)
    assert found.subsets_scored == 56
    assert not found.inliers[3]
    assert found.inliers.sum() == 7
    x, y, _ = site(rng, 40)  # C(40, 3) = 9880 subsets: a sample, the same every time
    tolerance = point_tolerance(cov(40, TARGET_SIGMA), cov(40, SOURCE_SIGMA), 0.001)
    a = consensus(x, y, tolerance, scale_free=True)
    b = consensus(x, y, tolerance, scale_free=True)
    assert a.subsets_scored == EXHAUSTIVE_SUBSETS
    assert a.subset == b.subset
    assert a.inliers.all()


def test_rejection_always_ends_even_when_every_point_disagrees():
    """Sigmas 10 000 times too small: no point is to blame, and the loop stops."""
    rng = np.random.default_rng(22)
    x, y, _ = site(rng, 8)
    y += rng.normal(scale=100.0, size=y.shape)
    result = estimate(x, y, robust=True, target_covariance=0.01, max_iterations=5)
    assert np.all(result.points.weights > 0)
    assert not result.global_test_passed
    assert any("larger than the given sigmas allow" in n for n in result.notes)


def test_tied_suspects_are_named_together_and_neither_is_blamed():
    """A height blunder at one corner of a square tilts nothing a rigid fit can absorb: all
    four corners get the same |w|, so no single point may be blamed."""
    x = np.array([[0, 0, 0], [10000, 0, 0], [0, 10000, 0], [10000, 10000, 0]], dtype=float)
    y = x.copy()
    y[0, 2] += 40.0
    result = estimate(x, y, scale=False, target_covariance=1.0)
    assert result.suspect is None
    assert set(result.suspects) == {"1", "2", "3", "4"}
    note = next(n for n in result.notes if "fails the w-test" in n)
    assert "cannot tell which is wrong" in note
    assert "1 by 40.0 mm" in note
    assert "before switching any off" in note
    # One clear blunder among well-spread points is named alone.
    rng = np.random.default_rng(3)
    x, y, _ = site(rng, 8)
    y[2] += [0.0, 0.0, 60.0]
    single = estimate(x, y, source_covariance=SOURCE_SIGMA, target_covariance=TARGET_SIGMA)
    assert single.suspect == "3"
    assert single.suspects == ("3",)


def test_a_mirrored_or_inside_out_set_gets_a_message_about_the_points():
    rng = np.random.default_rng(8)
    x, y, _ = site(rng, 6)
    with pytest.raises(GeometryError) as info:
        estimate(x, y @ np.diag([1.0, 1.0, -1.0]))
    assert "point" in str(info.value).lower()
    assert "scale factor must be positive" not in str(info.value)


def test_swapped_ids_never_raise_an_internal_message():
    rng = np.random.default_rng(9)
    messages = []
    for _ in range(12):
        n = int(rng.integers(6, 11))
        x, y, _ = site(rng, n)
        i, j = rng.choice(n, 2, replace=False)
        y[[i, j]] = y[[j, i]]
        for robust in (False, True):
            try:
                estimate(x, y, robust=robust, source_covariance=0.5, target_covariance=1.0)
            except FieldCalError as error:
                messages.append(str(error))
    assert not [m for m in messages if "scale factor must be positive" in m]


# ---------------------------------------------------------------- identities
def named_sets(rng, n, extra=1):
    x, y, x_true = site(rng, n + extra)
    ids = tuple(str(k + 1) for k in range(n + extra))
    measured = ControlPointSet(ids[:n], x[:n], frame="tx", covariance=cov(n, SOURCE_SIGMA))
    control = ControlPointSet(ids, y, frame="site", covariance=cov(n + extra, TARGET_SIGMA))
    return measured, control, x_true


def test_a_swap_is_proposed_as_a_swap():
    rng = np.random.default_rng(10)
    measured, control, _ = named_sets(rng, 8)
    ids = list(measured.ids)
    ids[4], ids[6] = ids[6], ids[4]  # 5 and 7 swapped
    swapped = ControlPointSet(tuple(ids), measured.coordinates, frame="tx",
                              covariance=measured.covariance)  # fmt: skip
    report = identities.propose(swapped, control)
    assert set(report.suspects) == {"5", "7"}
    (proposal,) = report.proposals
    assert proposal.kind == "swap"
    assert set(dict(proposal.renames)) == {"5", "7"}
    assert "look swapped" in proposal.message
    assert proposal.fit_mm < 10.0
    result = dock(swapped, control, robust=True)
    assert proposal.message in result.notes


def test_a_point_on_the_neighbouring_mark_fits_that_control_point():
    rng = np.random.default_rng(11)
    measured, control, x_true = named_sets(rng, 8)
    coords = measured.coordinates.copy()
    coords[2] = x_true[8] + rng.normal(scale=SOURCE_SIGMA, size=3)  # on mark 9, named 3
    wrong = ControlPointSet(measured.ids, coords, frame="tx", covariance=measured.covariance)
    report = identities.propose(wrong, control)
    (proposal,) = report.proposals
    assert (proposal.kind, proposal.measured, proposal.proposed) == ("wrong ID", "3", "9")
    assert proposal.renames == (("3", "9"),)
    assert proposal.message.startswith("Measured 3 fits control point 9 within ")


def test_a_blunder_fits_no_control_point_and_clean_sets_raise_nothing():
    rng = np.random.default_rng(12)
    measured, control, _ = named_sets(rng, 7)
    assert identities.propose(measured, control).proposals == ()
    coords = measured.coordinates.copy()
    coords[0] += [700.0, 0.0, 0.0]
    blunder = ControlPointSet(measured.ids, coords, frame="tx", covariance=measured.covariance)
    (proposal,) = identities.propose(blunder, control).proposals
    assert proposal.kind == "no match"
    assert proposal.measured == "1"

"""001's acceptance scenario (Tables I–VIII), checked against independent references.

What is checked is what the scene implies, not the paper's printed numbers: the paper's
errors of about 1 mm are reproduced where they come from — a 15″ scan-angle bias seen
through stations that do not absorb it — and shown to vanish with a calibration that does.
"""

import numpy as np
import pytest

from core.network import intersect
from core.scenes import seed001 as sc

ARCSEC = sc.ARCSEC


def rotated_ray_midpoints(points, bias_rad):
    """Independent reference for positions computed with the true stations from angles
    biased by ``bias_rad`` on both fans: each transmitter then sees every point turned by the
    bias about its own axis, and the position is the midpoint of the two turned rays."""
    out = []
    for p in points:
        lines = []
        for t in sc.TABLE_I_POSITIONS:
            t = np.array(t)
            c, s = np.cos(bias_rad), np.sin(bias_rad)
            u = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ (p - t)
            lines.append((t, u / np.linalg.norm(u)))
        (a, u), (b, v) = lines
        w = a - b
        uu, uv, vv, uw, vw = u @ u, u @ v, v @ v, u @ w, v @ w
        s1 = (uv * vw - vv * uw) / (uu * vv - uv**2)
        s2 = (uu * vw - uv * uw) / (uu * vv - uv**2)
        out.append((a + s1 * u + b + s2 * v) / 2)
    return np.array(out)


def test_table_i_frame_is_the_grid_its_distances_describe():
    frame = sc.table_i_frame()
    for i, j, d in sc.frame_distance_pairs():
        assert np.linalg.norm(frame[i] - frame[j]) == pytest.approx(d, abs=0.005)
    # Every receiver and test receiver is swept by both fans of both transmitters.
    stations = sc.table_i_stations()
    assert np.isfinite(sc.observe(stations, frame)).all()
    assert np.isfinite(sc.observe(stations, np.array(sc.TABLE_V_RECEIVERS))).all()


def test_bias_seen_through_the_true_stations_is_the_papers_millimetre():
    """001 Table III 'theoretical value': ~1.1 mm, mostly along X. A 15″ bias on both fans
    turns both heads; positioned with the true stations, the receivers move by ~0.9 mm."""
    e = sc.calibration_experiment("distance", "lm")
    tests = np.array(sc.TABLE_V_RECEIVERS)
    reference = rotated_ray_midpoints(tests, 15 * ARCSEC)
    # (Planes, not rays, are intersected, so the two agree to a few hundredths of a mm.)
    np.testing.assert_allclose(tests + e.errors_true_stations, reference, atol=0.02)
    stats = sc.paper_statistics(e.errors_true_stations)
    assert 0.8 < stats["me"][0] < 1.0
    assert stats["me"][2] < 0.05
    assert stats["total_me"] == pytest.approx(0.9, abs=0.05)


@pytest.mark.parametrize("scheme", ["distance", "coordinates"])
def test_calibration_absorbs_the_bias_and_positions_exactly(scheme):
    e = sc.calibration_experiment(scheme, "lm")
    assert sc.paper_statistics(e.errors)["total_me"] < 0.01
    # Each heading takes up the bias (to 0.1″: Table I's distances are rounded to 0.01 mm).
    for station in e.calibration.stations:
        heading = np.arctan2(station.rotation[1, 0], station.rotation[0, 0])
        assert heading == pytest.approx(-15 * ARCSEC, abs=0.1 * ARCSEC)
    # 001 Table VI: L-M needs few iterations from a good start.
    assert e.calibration.iterations <= 10


def test_calibrating_all_internal_parameters_from_this_frame_is_unreliable():
    """With all four internal parameters free, the frame's tiny inconsistencies (721.11 is
    rounded) move the solution millimetres along its weak direction, as its covariance says."""
    e = sc.calibration_experiment("distance", "lm", internal="all")
    cal = e.calibration
    assert not cal.determinacy.usable
    error = np.linalg.norm(cal.receivers - sc.table_i_frame(), axis=1)
    assert error.max() > 0.5
    assert np.all(error < 4 * np.linalg.norm(cal.receiver_std, axis=1))


def test_section_va3_literal_error_has_no_gross_error_for_igg_to_reject():
    """15″ + 5″×rand is bounded: there is nothing for IGG to reject, and it equals LSE (the
    property 001 states below eq 42). With the true stations the mean error is the bias's:
    17.5″ on average, the rotated-ray reference at that bias."""
    e = sc.repeated_point_experiment(sc.table_i_stations(), interference=None)
    # (Equal to rounding: a uniform down-weighting of all four angles leaves the solution.)
    np.testing.assert_allclose(
        e.distances["MLE (eq 41, IGG)"], e.distances["LSE (eq 15)"], rtol=1e-9
    )
    np.testing.assert_allclose(e.distances["ML + IGG"], e.distances["ML (angles)"], rtol=1e-9)
    point = np.array([sc.SECTION_VA3_RECEIVER])
    expected = np.linalg.norm(rotated_ray_midpoints(point, 17.5 * ARCSEC) - point)
    assert e.me_std("LSE (eq 15)")[0] == pytest.approx(expected, rel=0.03)
    calibrated = sc.calibration_experiment("distance", "lm").calibration.stations
    absorbed = sc.repeated_point_experiment(calibrated, interference=None)
    residual_bias = np.linalg.norm(rotated_ray_midpoints(point, 2.5 * ARCSEC) - point)
    assert absorbed.me_std("LSE (eq 15)")[0] == pytest.approx(residual_bias, rel=0.15)


def test_section_va3_with_interference_two_stations_flag_but_cannot_locate():
    e = sc.repeated_point_experiment(sc.table_i_stations(), interference=sc.Interference())
    assert e.hit.sum() >= 5
    # Most hit epochs are flagged, and few others (a 3σ test on clean data, one redundancy).
    assert np.sum(e.unresolved & e.hit) >= 0.8 * e.hit.sum()
    assert np.sum(e.unresolved & ~e.hit) <= 2
    me_all, std_all = e.me_std("ML + IGG")
    me_kept, std_kept = e.me_std("ML + IGG", accepted_only=True)
    assert std_kept < 0.5 * std_all
    assert me_kept < me_all


def test_whole_space_ml_beats_lse_and_igg_changes_nothing_without_gross_errors():
    stations = sc.calibration_experiment("distance", "lm").calibration.stations
    w = sc.whole_space_experiment(stations, step=2000.0)
    assert len(w.points) > 100
    lse, mle, ml = (w.mean_error(k) for k in ("LSE (eq 15)", "MLE (eq 41, IGG)", "ML (angles)"))
    assert mle == pytest.approx(lse, rel=1e-9)
    assert ml < lse
    # Farther from the transmitters, larger errors (001 Fig. 8–9).
    far = w.mean_error("ML (angles)", plane_y=10000.0)
    near = w.mean_error("ML (angles)", plane_y=2000.0)
    assert far > near


def test_igg_with_interference_helps_once_a_third_transmitter_sees_the_point():
    """The robust estimator earns its keep with redundancy: add a station across the room."""
    from core.network.stations import Station

    extra = Station(
        sc.table_i_transmitter("T3"), np.diag([-1.0, -1.0, 1.0]), np.array([5000.0, 20000.0, 0.0])
    )
    stations = (*sc.table_i_stations(), extra)
    point = np.array([sc.SECTION_VA3_RECEIVER])
    rng = np.random.default_rng(3)
    angles = np.repeat(sc.observe(stations, point), 200, axis=1)
    angles = angles + rng.normal(scale=1.5 * ARCSEC, size=angles.shape)
    angles, hit = sc.Interference(0.05).apply(angles, rng)
    plain = intersect(stations, angles, sigma=1.5 * ARCSEC)
    robust = intersect(stations, angles, "igg", sigma=1.5 * ARCSEC)
    err_plain = np.linalg.norm(plain.points - point, axis=1)
    err_robust = np.linalg.norm(robust.points - point, axis=1)
    contaminated = hit.any(axis=(0, 2))
    assert np.mean(err_robust[contaminated]) < 0.5 * np.mean(err_plain[contaminated])
    assert np.mean(err_robust[~contaminated]) == pytest.approx(
        np.mean(err_plain[~contaminated]), rel=0.1
    )

"""Transmitter model: parametrizations, forward model, inverse model, against the papers."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from core.errors import InputError, UnreachablePointError
from core.instruments.transmitter import Transmitter, scan_angle, wrap_angle
from core.scenes.seed000 import seed000_transmitter

DEG = np.pi / 180


def random_points(rng, n, tx, max_elevation_deg=20.0, distance=(2000.0, 20000.0)):
    az = rng.uniform(-np.pi, np.pi, n)
    el = rng.uniform(-max_elevation_deg, max_elevation_deg, n) * DEG
    r = rng.uniform(*distance, n)
    return tx.point_from_direction(az, el, r)


# ---------------------------------------------------------------- reference formulas of the papers
def azimuth_elevation_001(theta1, theta2, phi1, phi2, theta_off):
    """001 eqs 9–11 verbatim: two candidate (α, β) and the mirror test of eq 11."""
    num = np.sin(theta1) * np.tan(phi2) - np.sin(theta2 + theta_off) * np.tan(phi1)
    den = np.cos(theta1) * np.tan(phi2) - np.cos(theta2 + theta_off) * np.tan(phi1)
    n1 = np.array([-np.sin(theta1) * np.cos(phi1), np.cos(theta1) * np.cos(phi1), np.sin(phi1)])
    for alpha in (np.arctan(num / den), np.arctan(num / den) + np.pi):  # eqs 9 and 10
        beta = np.arctan(np.sin(theta1 - alpha) / np.tan(phi1))
        r = np.array([np.cos(alpha) * np.cos(beta), np.sin(alpha) * np.cos(beta), np.sin(beta)])
        if np.cross(r, n1) @ [0, 0, 1] > 0:  # eq 11: the true receiver, not the virtual one
            return np.arctan2(np.sin(alpha), np.cos(alpha)), beta
    raise AssertionError("eq 11 accepted neither solution")


def direction_003(a1, a2, alpha1, alpha2):
    """003 eqs 1–7: the vector n1T × n2T towards the target, with the eq 4 rotation."""

    def m(a):
        return np.array([[np.cos(a), np.sin(a), 0], [-np.sin(a), np.cos(a), 0], [0, 0, 1]])

    n1x = np.array([0, -np.sin(alpha1), np.cos(alpha1)])  # eq 1
    n2x = np.array([0, np.sin(alpha2), -np.cos(alpha2)])  # eq 2
    return np.cross(m(a1) @ n1x, m(a2) @ n2x)  # eqs 4, 6, 7


# ---------------------------------------------------------------- parametrizations
def test_seed000_table1_planes_are_stored_as_given():
    tx = seed000_transmitter()
    np.testing.assert_allclose(tx.normals[0], [0, -0.432757, 0.901510], atol=1e-6)
    np.testing.assert_allclose(tx.normals[1], [-0.757457, 0.00227, 0.652880], atol=1e-6)
    np.testing.assert_allclose(tx.offsets, [0.0, 0.166872])
    # Fan 1 along +X at the strobe (X lies in plane 1), fan 2 a quarter turn behind.
    fans = np.cross([0, 0, 1], tx.normals)
    assert fans[0] @ [1, 0, 0] > 0.99 * np.linalg.norm(fans[0])
    assert fans[1] @ [0, -1, 0] > 0.99 * np.linalg.norm(fans[1])


def test_seed000_in_001_inclinations_round_trips():
    tx = seed000_transmitter()
    inc = tx.to_inclinations()
    # Plane 2 meets the axis at z = −d2/c2, which is Δz by definition.
    assert inc.delta_z == pytest.approx(-tx.offsets[1] / tx.normals[1, 2], rel=1e-12)
    back = Transmitter.from_inclinations(*inc)
    np.testing.assert_allclose(back.normals, tx.normals, atol=1e-15)
    np.testing.assert_allclose(back.offsets, tx.offsets, atol=1e-15)


def test_001_table_i_transmitter_matches_eqs_3_4_and_17_18():
    tx = Transmitter.from_inclinations(45 * DEG, -45 * DEG, -90 * DEG, 0.1)
    s = np.sqrt(0.5)
    # 001's normals (eqs 3–4) are the negatives of ours; d2 = −Δz sin φ2 (eq 18), negated too.
    np.testing.assert_allclose(-tx.normals[0], [0, s, s], atol=1e-15)
    np.testing.assert_allclose(-tx.normals[1], [s, 0, -s], atol=1e-15)
    np.testing.assert_allclose(-tx.offsets, [0, -0.1 * -s], atol=1e-15)
    # Plane 2 passes through (0, 0, Δz).
    assert tx.normals[1] @ [0, 0, 0.1] + tx.offsets[1] == pytest.approx(0, abs=1e-15)


def test_003_table_1_transmitter_elevation_limits():
    tx = Transmitter.from_alphas(np.pi / 2, np.pi - np.pi / 6, np.pi / 6)
    assert tx.rotation_sign == -1
    # 003 §3: fan 1 never above π − α1, fan 2 never above α2 — both 30° here.
    np.testing.assert_allclose(tx.elevation_limits(), [30 * DEG, 30 * DEG], atol=1e-12)
    alphas = tx.to_alphas()
    np.testing.assert_allclose(alphas, [np.pi / 2, 5 * np.pi / 6, np.pi / 6], atol=1e-14)


def test_001_model_in_003_angles_counter_clockwise():
    tx = Transmitter.from_inclinations(45 * DEG, -45 * DEG, -90 * DEG, 0.0)
    alphas = tx.to_alphas()
    back = Transmitter.from_alphas(*alphas, rotation_sign=+1)
    np.testing.assert_allclose(back.normals, tx.normals, atol=1e-15)
    # φ → α = φ + 90°, and fan 2 reaches +X a quarter turn after the strobe.
    np.testing.assert_allclose(alphas, [90 * DEG, 135 * DEG, 45 * DEG], atol=1e-14)


@settings(max_examples=200, deadline=None)
@given(
    phi1=st.floats(-80, 80).filter(lambda v: abs(v) > 5),
    phi2=st.floats(-80, 80).filter(lambda v: abs(v) > 5),
    theta_off=st.floats(-179, 179),
    delta_z=st.floats(-5, 5),
    sign=st.sampled_from([1, -1]),
)
def test_inclinations_round_trip(phi1, phi2, theta_off, delta_z, sign):
    assume(abs(phi1 - phi2) > 2 or abs(theta_off) > 2)  # planes must not be parallel
    tx = Transmitter.from_inclinations(
        phi1 * DEG, phi2 * DEG, theta_off * DEG, delta_z, rotation_sign=sign
    )
    inc = tx.to_inclinations()
    np.testing.assert_allclose(
        [inc.phi1, inc.phi2, inc.theta_off], np.array([phi1, phi2, theta_off]) * DEG, atol=1e-12
    )
    assert inc.delta_z == pytest.approx(delta_z, abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(
    alpha0=st.floats(-179, 179),
    alpha1=st.floats(10, 170),
    alpha2=st.floats(10, 170),
    sign=st.sampled_from([1, -1]),
)
def test_alphas_round_trip_and_equivalent_inclinations(alpha0, alpha1, alpha2, sign):
    assume(abs(alpha1 - alpha2) > 2 or abs(alpha0) > 2)
    assume(abs(alpha2 - 90) > 1e-6)  # plane 2 then contains the axis: no 001 Δz exists
    tx = Transmitter.from_alphas(alpha0 * DEG, alpha1 * DEG, alpha2 * DEG, rotation_sign=sign)
    np.testing.assert_allclose(tx.to_alphas(), np.array([alpha0, alpha1, alpha2]) * DEG, atol=1e-12)
    inc = tx.to_inclinations()
    again = Transmitter.from_inclinations(*inc, rotation_sign=sign)
    np.testing.assert_allclose(again.normals, tx.normals, atol=1e-12)


def test_canonical_frame_restores_standard_planes():
    base = Transmitter.from_inclinations(50 * DEG, -40 * DEG, -85 * DEG, 0.3)
    # Express the same instrument in a frame turned 20° about Z and shifted 2 mm along it.
    R = np.array([[np.cos(0.35), -np.sin(0.35), 0], [np.sin(0.35), np.cos(0.35), 0], [0, 0, 1]])
    shift = np.array([0, 0, 2.0])
    # P_base = R P_other + shift ⇒ n·P_base + d = (Rᵀ n)·P_other + (n·shift + d).
    other = Transmitter.from_normals(
        R.T @ base.normals[0],
        R.T @ base.normals[1],
        base.normals[0] @ shift + base.offsets[0],
        base.normals[1] @ shift + base.offsets[1],
    )
    with pytest.raises(InputError, match=r"canonical\(\)"):
        other.to_inclinations()
    canonical, Rc, tc = other.canonical()
    np.testing.assert_allclose(canonical.normals, base.normals, atol=1e-12)
    np.testing.assert_allclose(canonical.offsets, base.offsets, atol=1e-12)
    p_other = np.array([1000.0, 2000.0, 300.0])
    np.testing.assert_allclose(Rc @ p_other + tc, R @ p_other + shift, atol=1e-9)
    # Scan angles are a property of the instrument, not of the frame.
    np.testing.assert_allclose(
        canonical.predict_angles((Rc @ p_other + tc)[None]),
        other.predict_angles(p_other[None]),
        atol=1e-12,
    )


def test_fan_directions_flip_normals_of_other_sign_conventions():
    tx = seed000_transmitter()
    flipped = Transmitter.from_normals(
        -tx.normals[0],
        -tx.normals[1],
        -tx.offsets[0],
        -tx.offsets[1],
        fan_directions=[[1, 0, 0], [0, -1, 0]],
    )
    np.testing.assert_allclose(flipped.normals, tx.normals)
    np.testing.assert_allclose(flipped.offsets, tx.offsets)


def test_bad_parameters_are_rejected_readably():
    with pytest.raises(InputError, match="unit vectors"):
        Transmitter.from_normals([0, -1, 1], [1, 0, 1])
    with pytest.raises(InputError, match="parallel"):
        Transmitter.from_normals([0, -0.6, 0.8], [0, -0.6, 0.8])
    with pytest.raises(InputError, match="perpendicular to the rotation axis"):
        Transmitter.from_normals([0, 0, 1], [0, -0.6, 0.8])
    with pytest.raises(InputError, match="NaN"):
        Transmitter.from_normals([0, np.nan, 1], [0, -0.6, 0.8])


# ---------------------------------------------------------------- timing
def test_scan_angle_from_timing():
    period = 0.02  # 50 Hz head
    assert scan_angle(0.005, 0.0, period) == pytest.approx(np.pi / 2)
    # Ticks of a 100 MHz clock with a strobe at 1_000_000: a quarter revolution later.
    assert scan_angle(1_000_000 + 500_000, 1_000_000, 2_000_000) == pytest.approx(np.pi / 2)
    # A crossing timed after the next strobe wraps into [0, 2π).
    assert scan_angle(0.025, 0.0, period) == pytest.approx(np.pi / 2)
    assert wrap_angle(2 * np.pi - 0.1) == pytest.approx(-0.1)


# ---------------------------------------------------------------- forward and inverse model
@pytest.mark.parametrize(
    "tx",
    [
        seed000_transmitter(),
        Transmitter.from_inclinations(45 * DEG, -45 * DEG, -90 * DEG, 0.1),
        Transmitter.from_alphas(np.pi / 2, 5 * np.pi / 6, np.pi / 6),
    ],
    ids=["000", "001", "003"],
)
def test_predicted_angles_put_points_on_the_emitting_half_planes(tx):
    rng = np.random.default_rng(2)
    P = random_points(rng, 500, tx)
    theta = tx.predict_angles(P)
    assert theta.shape == (500, 2)
    assert np.all((theta >= 0) & (theta < 2 * np.pi))
    np.testing.assert_allclose(tx.plane_residuals(P, theta), 0.0, atol=1e-8)
    for j in range(2):
        fan = np.cross([0, 0, 1], tx.normal_at(j, theta[:, j]))
        assert np.all(np.einsum("ni,ni->n", fan, P) > 0)
    origins, u = tx.rays(theta)
    rel = P - origins
    # The point lies on its line, on the side the direction points to.
    np.testing.assert_allclose(np.linalg.norm(np.cross(rel, u), axis=1), 0.0, atol=1e-7)
    assert np.all(np.einsum("ni,ni->n", rel, u) > 0)


def test_mirror_receiver_is_rejected():
    tx = Transmitter.from_inclinations(45 * DEG, -45 * DEG, -90 * DEG, 0.0)
    P = np.array([[5000.0, 3000.0, 800.0]])
    theta = tx.predict_angles(P)
    # With d = 0, −P lies on both planes at the same angles, but on the dark halves.
    np.testing.assert_allclose(tx.plane_residuals(-P, theta), 0.0, atol=1e-9)
    assert not np.allclose(tx.predict_angles(-P), theta)
    np.testing.assert_allclose(tx.directions(theta), P / np.linalg.norm(P), atol=1e-12)


def test_azimuth_elevation_agrees_with_001_eqs_9_to_11():
    phi1, phi2, theta_off = 45 * DEG, -45 * DEG, -90 * DEG
    tx = Transmitter.from_inclinations(phi1, phi2, theta_off, 0.0)
    rng = np.random.default_rng(7)
    P = random_points(rng, 300, tx, max_elevation_deg=40)
    theta = tx.predict_angles(P)
    ours = tx.azimuth_elevation(theta)
    truth = np.stack(
        [np.arctan2(P[:, 1], P[:, 0]), np.arctan2(P[:, 2], np.hypot(P[:, 0], P[:, 1]))], axis=1
    )
    np.testing.assert_allclose(ours, truth, atol=1e-11)
    for (t1, t2), (az, el) in zip(theta, ours, strict=True):
        az_ref, el_ref = azimuth_elevation_001(t1, t2, phi1, phi2, theta_off)
        assert wrap_angle(az_ref - az) == pytest.approx(0, abs=1e-10)
        assert el_ref == pytest.approx(el, abs=1e-10)


def test_direction_agrees_with_003_eqs_1_to_10():
    alpha0, alpha1, alpha2 = np.pi / 2, 5 * np.pi / 6, np.pi / 6
    tx = Transmitter.from_alphas(alpha0, alpha1, alpha2)
    rng = np.random.default_rng(8)
    P = random_points(rng, 300, tx, max_elevation_deg=29)
    theta = tx.predict_angles(P)
    for (t1, t2), p in zip(theta, P, strict=True):
        # 003 eq 3 and eq 5: a1 = (t1 − t0) ω, a2 = (t2 − t0) ω − α0.
        x = direction_003(t1, t2 - alpha0, alpha1, alpha2)
        np.testing.assert_allclose(x / np.linalg.norm(x), p / np.linalg.norm(p), atol=1e-10)
        elevation = np.arctan(x[2] / np.hypot(x[0], x[1]))  # eq 9
        assert elevation == pytest.approx(np.arctan2(p[2], np.hypot(p[0], p[1])), abs=1e-10)
        # Eq 10 counts azimuth the other way round (its head turns clockwise).
        assert -np.arctan2(x[1], x[0]) == pytest.approx(-np.arctan2(p[1], p[0]), abs=1e-10)


def test_direction_with_plane_offset_is_off_by_less_than_offset_over_range():
    tx = seed000_transmitter()
    rng = np.random.default_rng(3)
    P = random_points(rng, 200, tx, distance=(5000, 20000))
    u = tx.directions(tx.predict_angles(P))
    truth = P / np.linalg.norm(P, axis=1, keepdims=True)
    err = np.linalg.norm(u - truth, axis=1)
    assert np.all(err < 3 * np.abs(tx.offsets).max() / np.linalg.norm(P, axis=1))


def test_angle_jacobian_matches_finite_differences():
    tx = seed000_transmitter()
    rng = np.random.default_rng(4)
    P = random_points(rng, 50, tx)
    _, J = tx.angle_jacobian(P)
    h = 1e-3
    for i in range(3):
        dP = np.zeros(3)
        dP[i] = h
        numeric = wrap_angle(tx.predict_angles(P + dP) - tx.predict_angles(P - dP)) / (2 * h)
        np.testing.assert_allclose(J[:, :, i], numeric, rtol=1e-6, atol=1e-12)


def roots_by_arccos(tx, P):
    """Reference for the forward model: the emitting root φ − sψ of A cos θ + sB sin θ + C = 0
    with φ = atan2(sB, A) and ψ = acos(−C/ρ), as docs/conventions.md writes it."""
    s = tx.rotation_sign
    out = np.empty((len(P), 2))
    for j, ((a, b, c), d) in enumerate(zip(tx.normals, tx.offsets, strict=True)):
        A = a * P[:, 0] + b * P[:, 1]
        B = a * P[:, 1] - b * P[:, 0]
        C = c * P[:, 2] + d
        out[:, j] = np.arctan2(s * B, A) - s * np.arccos(-C / np.hypot(A, B))
    return np.mod(out, 2 * np.pi)


@settings(max_examples=100, deadline=None)
@given(
    phi1=st.floats(-70, 70).filter(lambda v: abs(v) > 5),
    phi2=st.floats(-70, 70).filter(lambda v: abs(v) > 5),
    theta_off=st.floats(-179, 179),
    delta_z=st.floats(-5, 5),
    sign=st.sampled_from([1, -1]),
    seed=st.integers(0, 2**32 - 1),
)
def test_forward_model_and_its_jacobian_agree_with_the_textbook_root(
    phi1, phi2, theta_off, delta_z, sign, seed
):
    assume(abs(phi1 - phi2) > 2 or abs(theta_off) > 2)
    tx = Transmitter.from_inclinations(
        phi1 * DEG, phi2 * DEG, theta_off * DEG, delta_z, rotation_sign=sign
    )
    P = random_points(np.random.default_rng(seed), 50, tx, max_elevation_deg=4.0)
    theta, J = tx.angle_jacobian(P)
    np.testing.assert_allclose(wrap_angle(theta - roots_by_arccos(tx, P)), 0.0, atol=1e-10)
    np.testing.assert_array_equal(tx.predict_angles(P), theta)
    # ∂θ/∂P = −s n_j(θ) / g with g = (ẑ × n_j(θ))·P, from the normals rotated by θ.
    for j in range(2):
        n = tx.normal_at(j, theta[:, j])
        g = np.einsum("ni,ni->n", np.cross([0.0, 0.0, 1.0], n), P)
        assert np.all(g > 0)
        np.testing.assert_allclose(J[:, j], -sign * n / g[:, None], rtol=1e-9, atol=1e-15)


@settings(max_examples=50, deadline=None)
@given(
    phi1=st.floats(-70, 70).filter(lambda v: abs(v) > 5),
    phi2=st.floats(-70, 70).filter(lambda v: abs(v) > 5),
    theta_off=st.floats(-179, 179),
    sign=st.sampled_from([1, -1]),
    seed=st.integers(0, 2**32 - 1),
)
def test_fan_rows_are_the_angle_model_row_by_row(phi1, phi2, theta_off, sign, seed):
    assume(abs(phi1 - phi2) > 2 or abs(theta_off) > 2)
    tx = Transmitter.from_inclinations(
        phi1 * DEG, phi2 * DEG, theta_off * DEG, 0.3, rotation_sign=sign
    )
    rng = np.random.default_rng(seed)
    P = random_points(rng, 20, tx, max_elevation_deg=4.0)
    P[3] = [0.0, 0.0, 5000.0]  # on the axis: no fan sweeps it
    theta, J = tx.angle_jacobian(P)
    point = rng.integers(0, len(P), 30)
    point[0] = 3
    plane = rng.integers(0, 2, 30)
    weights = rng.uniform(-2.0, 2.0, 30)
    fans = tx.fan_rows(plane, gradient_weights=weights)
    rows_theta, rows_gradient, reachable = fans.angles_with_gradient(P[point])
    np.testing.assert_array_equal(reachable, np.isfinite(theta[point, plane]))
    assert not reachable[0]
    np.testing.assert_allclose(rows_theta, theta[point, plane], rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(
        rows_gradient, weights[:, None] * J[point, plane], rtol=1e-12, atol=1e-18
    )
    # Unreduced angles differ from the reduced ones by whole turns only.
    turns, _, _ = fans.angles_with_gradient(P[point], reduce=False)
    np.testing.assert_allclose(wrap_angle(turns - rows_theta)[reachable], 0.0, atol=1e-12)
    # Without the gradient: the same angles.
    alone, alone_reachable = fans.angles(P[point], reduce=False)
    np.testing.assert_array_equal(alone, turns)
    np.testing.assert_array_equal(alone_reachable, reachable)


def test_unreachable_points_raise_a_clear_error():
    tx = seed000_transmitter()  # fan 1 reaches ±25.6°
    above = np.array([[1000.0, 0.0, 1000.0]])  # 45° up
    with pytest.raises(UnreachablePointError, match=r"elevation 45\.00°.*±25\.64°"):
        tx.predict_angles(above)
    # Plane 2 reaches ±49.2°, so only fan 1's angle is missing.
    theta = tx.predict_angles(above, unreachable="nan")
    assert np.isnan(theta[0, 0])
    assert np.isfinite(theta[0, 1])
    on_axis = np.array([[0.0, 0.0, -500.0]])
    with pytest.raises(UnreachablePointError):
        tx.predict_angles(on_axis)


def test_spec_sheet_elevation_limit():
    tx = Transmitter.from_inclinations(45 * DEG, -45 * DEG, -90 * DEG, 0.0, max_elevation=30 * DEG)
    ok = tx.point_from_direction(0.3, 25 * DEG, 5000.0)[None]
    beyond = tx.point_from_direction(0.3, 35 * DEG, 5000.0)[None]  # planes reach 45°
    assert np.isfinite(tx.predict_angles(ok)).all()
    with pytest.raises(UnreachablePointError, match="spec limit"):
        tx.predict_angles(beyond)


def test_points_of_the_wrong_shape_are_rejected():
    tx = seed000_transmitter()
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        tx.predict_angles(np.zeros((4, 2)))
    with pytest.raises(InputError, match="NaN"):
        tx.predict_angles(np.array([[np.nan, 0, 0]]))

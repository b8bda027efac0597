"""Seed 003's angle model: Monte Carlo against GUM, the Jacobian, and the paper's findings."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.errors import InputError, UnreachablePointError
from core.instruments.transmitter import wrap_angle
from core.uncertainty.angles import (
    INPUT_NAMES,
    AngleModelInputs,
    angle_uncertainty,
    direction_003,
    direction_jacobian,
    gum_angles,
    input_jacobian,
    monte_carlo_angles,
    monte_carlo_angles_loop,
    nominal_times,
)
from core.uncertainty.sensitivity import (
    PAPER_AZIMUTHS,
    PAPER_ELEVATIONS,
    convergence_study,
    direction_study,
    fit_power_law,
    head_speed_study,
    internal_angle_study,
    revolutions_averaged_study,
    speed_revolutions_study,
    timer_study,
)

DEG = np.pi / 180
TABLE1 = AngleModelInputs()
EXACT_SPEED = TABLE1.replace(sigma_t3=0.0, sigma_alpha3=0.0)


def forward(inputs: AngleModelInputs, x, azimuth, elevation):
    """003 eqs 3–11 from the eight inputs x = nominal + deviation (t0 … α3), one target."""
    t1, t2 = nominal_times(inputs, azimuth, elevation)
    t0, e1, e2, t3, alpha0, alpha1, alpha2, alpha3 = x
    omega = alpha3 / t3  # eq 11
    a1 = (t1 + e1 - t0) * omega  # eq 3
    a2 = (t2 + e2 - t0) * omega - alpha0  # eq 5
    return np.array(direction_003(a1, a2, alpha1, alpha2))


def nominal_vector(inputs):
    return np.array(
        [0, 0, 0, inputs.t3, inputs.alpha0, inputs.alpha1, inputs.alpha2, inputs.alpha3],
        dtype=float,
    )


@pytest.fixture(scope="module")
def paper_grid():
    """003 Fig 4's 156 combinations, Monte Carlo with 10 000 trials and GUM."""
    return direction_study(TABLE1, trials=10_000, rng=3)


# ---------------------------------------------------------------- the model itself
def test_paper_grid_has_156_combinations_within_the_stated_ranges():
    assert PAPER_AZIMUTHS.size * PAPER_ELEVATIONS.size == 156
    assert np.degrees(PAPER_AZIMUTHS[[0, -1]]) == pytest.approx([5, 335])
    assert np.degrees(PAPER_ELEVATIONS[[0, -1]]) == pytest.approx([-29, 29])


def test_nominal_times_reproduce_the_targets_through_eqs_1_to_10():
    A, E = np.meshgrid(PAPER_AZIMUTHS, PAPER_ELEVATIONS)
    t1, t2 = nominal_times(TABLE1, A, E)
    az, el = direction_003(
        TABLE1.omega * t1, TABLE1.omega * t2 - TABLE1.alpha0, TABLE1.alpha1, TABLE1.alpha2
    )
    np.testing.assert_allclose(wrap_angle(az - A), 0, atol=1e-12)
    np.testing.assert_allclose(el, E, atol=1e-12)
    # Fan 1 meets a target on the horizon after turning through its (clockwise) azimuth.
    t1_horizon, _ = nominal_times(TABLE1, 100 * DEG, 0.0)
    assert TABLE1.omega * t1_horizon == pytest.approx(100 * DEG, abs=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    alpha0=st.floats(30, 150),
    alpha1=st.floats(120, 170),
    alpha2=st.floats(10, 60),
    azimuth=st.floats(-179, 179),
    elevation_fraction=st.floats(-0.9, 0.9),
)
def test_nominal_times_round_trip_for_any_internal_angles(
    alpha0, alpha1, alpha2, azimuth, elevation_fraction
):
    inputs = AngleModelInputs(alpha0=alpha0 * DEG, alpha1=alpha1 * DEG, alpha2=alpha2 * DEG)
    limit = min(180 - alpha1, alpha2) * DEG
    el = elevation_fraction * limit
    t1, t2 = nominal_times(inputs, azimuth * DEG, el)
    az, el_back = direction_003(
        inputs.omega * t1, inputs.omega * t2 - inputs.alpha0, inputs.alpha1, inputs.alpha2
    )
    assert float(wrap_angle(az - azimuth * DEG)) == pytest.approx(0, abs=1e-10)
    assert float(el_back) == pytest.approx(el, abs=1e-10)


def test_direction_jacobian_matches_finite_differences():
    rng = np.random.default_rng(1)
    a1 = rng.uniform(0, 2 * np.pi, 50)
    a2 = a1 - rng.uniform(0.3, 1.2, 50) - np.pi / 2  # fan 2 a quarter turn behind, ±elevation
    alpha1 = rng.uniform(140, 160, 50) * DEG
    alpha2 = rng.uniform(20, 40, 50) * DEG
    J = direction_jacobian(a1, a2, alpha1, alpha2)
    h = 1e-6
    args = [a1, a2, alpha1, alpha2]
    for i in range(4):
        up = [v + (h if k == i else 0) for k, v in enumerate(args)]
        down = [v - (h if k == i else 0) for k, v in enumerate(args)]
        (az_u, el_u), (az_d, el_d) = direction_003(*up), direction_003(*down)
        np.testing.assert_allclose(J[:, 0, i], wrap_angle(az_u - az_d) / (2 * h), atol=1e-7)
        np.testing.assert_allclose(J[:, 1, i], (el_u - el_d) / (2 * h), atol=1e-7)


def test_input_jacobian_matches_finite_differences_of_the_whole_chain():
    az, el = 250 * DEG, 17 * DEG
    J = input_jacobian(TABLE1, az, el)
    x0 = nominal_vector(TABLE1)
    steps = np.array([1e-8, 1e-8, 1e-8, 1e-8, 1e-6, 1e-6, 1e-6, 1e-6])
    for i, h in enumerate(steps):
        dx = np.zeros(8)
        dx[i] = h
        diff = forward(TABLE1, x0 + dx, az, el) - forward(TABLE1, x0 - dx, az, el)
        diff[0] = wrap_angle(diff[0])
        # Rounding of a difference quotient: ~1e-16 of the angles over the step.
        atol = 1e-6 * np.abs(J[:, i]).max() + 1e-9
        np.testing.assert_allclose(
            J[:, i], diff / (2 * h), rtol=1e-5, atol=atol, err_msg=INPUT_NAMES[i]
        )


def test_eq_12_head_speed_uncertainty():
    # Uω = (ω/α3) √(Uα3² + ω² Ut3²): Table 1 gives 1.59e-4 rad/s.
    expected = 314 / (2 * np.pi) * math.hypot(485e-9, 314 * 10e-9)
    assert TABLE1.head_speed_sigma == pytest.approx(expected, rel=1e-12)
    rng = np.random.default_rng(2)
    omega = (TABLE1.alpha3 + 485e-9 * rng.standard_normal(200_000)) / (
        TABLE1.t3 + 10e-9 * rng.standard_normal(200_000)
    )
    assert omega.std() == pytest.approx(expected, rel=0.01)
    # Counting over k revolutions divides it by k.
    assert TABLE1.replace(speed_revolutions=4).head_speed_sigma == pytest.approx(expected / 4)


# ---------------------------------------------------------------- Monte Carlo against GUM
def test_monte_carlo_agrees_with_gum_over_the_156_combinations(paper_grid):
    assert paper_grid.agrees.all(), paper_grid.message
    assert "agree" in paper_grid.message
    ratio = paper_grid.monte_carlo_std / paper_grid.gum_std
    # 10 000 trials: the standard error of a standard deviation is 0.7 %.
    np.testing.assert_allclose(ratio, 1.0, atol=0.03)


def test_vectorized_monte_carlo_matches_the_trial_by_trial_loop():
    inputs = TABLE1.replace(revolutions=3)
    az = np.array([35, 185, 305]) * DEG
    el = np.array([-20, 0, 25]) * DEG
    loop = monte_carlo_angles_loop(inputs, az, el, trials=3000, rng=5)
    vec = monte_carlo_angles(inputs, az, el, trials=3000, rng=6)
    se = vec.std / math.sqrt(2 * 3000)
    np.testing.assert_array_less(np.abs(loop.std(axis=0, ddof=1) - vec.std), 4 * np.sqrt(2) * se)


def test_monte_carlo_is_reproducible_and_depends_on_the_seed():
    a = monte_carlo_angles(TABLE1, 1.0, 0.1, trials=500, rng=11, keep_samples=True)
    b = monte_carlo_angles(TABLE1, 1.0, 0.1, trials=500, rng=np.random.default_rng(11))
    c = monte_carlo_angles(TABLE1, 1.0, 0.1, trials=500, rng=12)
    np.testing.assert_array_equal(a.std, b.std)
    assert not np.array_equal(a.std, c.std)
    assert a.samples.shape == (500, 2)
    np.testing.assert_allclose(a.samples.std(axis=0, ddof=1), a.std)


def test_expanded_uncertainty_is_the_95_percent_interval():
    r = monte_carlo_angles(TABLE1, 185 * DEG, 0.0, trials=40_000, rng=4, keep_samples=True)
    inside = (r.samples >= r.interval[..., 0]) & (r.samples <= r.interval[..., 1])
    np.testing.assert_allclose(inside.mean(axis=0), 0.95, atol=0.002)
    # A linear model with normal inputs: U95 = 1.96 u.
    np.testing.assert_allclose(r.expanded / r.std, 1.96, rtol=0.03)


def test_the_tool_says_when_gum_and_monte_carlo_differ():
    # 10 µs timing turns into milliradians; at 29.99° the elevation saturates at the fan's
    # 30° limit, which a first-order propagation cannot see.
    inputs = TABLE1.with_timer_sigma(1e-5)
    r = angle_uncertainty(inputs, np.array([185, 185]) * DEG, np.array([0, 29.99]) * DEG, rng=1)
    assert r.agrees[0].all()
    assert not r.agrees[1, 1]
    assert r.relative_difference[1, 1] > 0.05
    assert "differ for elevation at 1 of 2" in r.message
    assert "use the Monte Carlo" in r.message
    # The Monte Carlo sees the saturation: the upper tail is cut short, GUM's is not.
    low, high = r.monte_carlo.interval[1, 1]
    assert -low > 1.1 * high


# ---------------------------------------------------------------- 003's findings (§3)
def test_azimuth_uncertainty_is_above_elevation_uncertainty_everywhere(paper_grid):
    assert np.all(paper_grid.monte_carlo_std[..., 0] > paper_grid.monte_carlo_std[..., 1])
    assert np.all(paper_grid.monte_carlo_std[..., 0] > 2.5 * paper_grid.monte_carlo_std[..., 1])


def test_no_dependence_on_azimuth_from_the_symmetric_inputs():
    # 003 Fig 4(b): the azimuth of the target has no effect — exactly so for t0, t1, t2 and
    # the fan angles, whose effect turns with the head.
    s = direction_study(EXACT_SPEED, trials=10_000, rng=8)
    for j in (0, 1):
        spread = s.monte_carlo_std[..., j].max(axis=1) / s.monte_carlo_std[..., j].min(axis=1)
        assert np.all(spread < 1.01)
        spread_gum = s.gum_std[..., j].max(axis=1) / s.gum_std[..., j].min(axis=1)
        assert np.all(spread_gum < 1 + 1e-9)


def test_head_speed_uncertainty_grows_azimuth_uncertainty_with_time_since_strobe(paper_grid):
    # What 003's statement leaves out: a head-speed error δω/ω scales both scan angles, so
    # with Table 1's fans (azimuth = (a1 + a2)/2) it adds (Uω/ω) ω (t1 + t2)/2 in
    # quadrature — growing with the time from the strobe to the crossings.
    A, E = np.meshgrid(PAPER_AZIMUTHS, PAPER_ELEVATIONS)
    t1, t2 = nominal_times(TABLE1, A, E)
    extra = TABLE1.head_speed_sigma * (t1 + t2) / 2
    exact = gum_angles(EXACT_SPEED, A, E).std[..., 0]
    np.testing.assert_allclose(
        paper_grid.gum_std[..., 0] ** 2 - exact**2, extra**2, rtol=1e-6, atol=1e-20
    )
    np.testing.assert_allclose(
        paper_grid.monte_carlo_std[..., 0], np.hypot(exact, extra), rtol=0.03
    )
    # Over 003's grid that is a rise of about a third from the earliest to the latest
    # crossings.
    row = paper_grid.gum_std[6, :, 0]
    assert 1.15 < row.max() / row.min() < 1.35


def test_extreme_elevations_lower_elevation_and_raise_azimuth_uncertainty(paper_grid):
    std = paper_grid.monte_carlo_std
    middle = np.flatnonzero(np.isclose(PAPER_ELEVATIONS, 0.0))[0]
    for extreme in (0, -1):
        assert np.all(std[extreme, :, 1] < 0.5 * std[middle, :, 1])
        assert np.all(std[extreme, :, 0] > 1.02 * std[middle, :, 0])
    # Without the head-speed term, which depends on where the strobe is, the rise is 22 %:
    # the fan-inclination errors turn the bearing most where the fans meet at a grazing
    # angle, near their elevation limit.
    exact = direction_study(EXACT_SPEED, trials=10_000, rng=8).monte_carlo_std
    for extreme in (0, -1):
        assert np.all(exact[extreme, :, 0] > 1.2 * exact[middle, :, 0])
    # And on the way out: the elevation uncertainty falls monotonically beyond ±5°.
    gum_el = gum_angles(EXACT_SPEED, 185 * DEG, PAPER_ELEVATIONS).std[:, 1]
    assert np.all(np.diff(gum_el[middle + 1 :]) < 0)
    assert np.all(np.diff(gum_el[: middle - 1]) > 0)


def test_uncertainty_is_linear_in_head_speed():
    s = head_speed_study(TABLE1, np.linspace(100, 1000, 10), trials=10_000, rng=9)
    for j in (0, 1):
        slope, intercept = np.polyfit(s.values, s.monte_carlo_std[:, j], 1)
        fitted = slope * s.values + intercept
        assert np.max(np.abs(fitted / s.monte_carlo_std[:, j] - 1)) < 0.06
        assert np.max(np.abs(fitted / s.monte_carlo_std[:, j] - 1)[1:]) < 0.03
        # Through the origin, nearly: the timing errors become angles in proportion to ω.
        assert abs(intercept) < 0.05 * s.monte_carlo_std[-1, j]
        gum_slope, _ = np.polyfit(s.values, s.gum_std[:, j], 1)
        assert slope == pytest.approx(gum_slope, rel=0.03)
    # Exactly: the timing part grows in proportion to ω over the internal angles' floor,
    # which does not depend on ω.
    floors = [
        gum_angles(TABLE1.replace(omega=w).with_timer_sigma(0.0), 185 * DEG, 0.0).std
        for w in s.values
    ]
    timing = np.sqrt(s.gum_std**2 - np.array(floors) ** 2) / s.values[:, None]
    np.testing.assert_allclose(timing, np.broadcast_to(timing[0], timing.shape), rtol=1e-6)
    floors = np.array(floors)
    np.testing.assert_allclose(floors, np.broadcast_to(floors[0], floors.shape), rtol=1e-9)


def test_power_law_in_timer_uncertainty_above_1_ns_flattening_below():
    s = timer_study(TABLE1, np.logspace(-12, -6, 25), trials=10_000, rng=10)
    for j in (0, 1):
        law = fit_power_law(s.values, s.monte_carlo_std[:, j], minimum=3e-9)
        assert 0.95 < law.exponent < 1.02
        assert law.log_rms < 0.03
        below = fit_power_law(s.values, s.monte_carlo_std[:, j], maximum=3e-10)
        assert abs(below.exponent) < 0.05  # flat: the internal angles dominate


def test_higher_accuracy_than_the_internal_angles():
    # 003 Fig 5(d): once the internal angles dominate, the measured angles are known better
    # than the internal angles themselves.
    s = internal_angle_study(TABLE1, np.logspace(-7, -3, 9), trials=10_000, rng=12)
    dominated = s.values >= 1e-4
    ratio = s.monte_carlo_std[dominated] / s.values[dominated, None]
    assert np.all(ratio < 1.0)
    np.testing.assert_allclose(ratio, s.gum_std[dominated] / s.values[dominated, None], rtol=0.04)
    # And a tenth of Table 1's internal-angle uncertainty changes little: timing dominates.
    assert s.gum_std[0, 0] / s.gum_std[2, 0] > 0.95


def test_counting_head_speed_over_more_revolutions_has_diminishing_effect():
    s = speed_revolutions_study(TABLE1, [1, 2, 3, 5, 10], trials=10_000, rng=13)
    gum = s.gum_std[:, 0]
    assert np.all(np.diff(gum) < 0)
    # 003 §3: beyond one revolution the gain is small; here 8 % from the first to the second
    # revolution and under 4 % for everything after it.
    assert 0.05 < 1 - gum[1] / gum[0] < 0.12
    assert 1 - gum[-1] / gum[1] < 0.04
    # The elevation hardly notices (its speed term is the fans' fixed separation).
    assert np.ptp(s.gum_std[:, 1]) / s.gum_std[0, 1] < 0.02


def test_averaging_revolutions_reduces_timing_errors_to_the_internal_angle_floor():
    s = revolutions_averaged_study(TABLE1, [1, 4, 16, 100, 10_000], trials=10_000, rng=14)
    timing_only = gum_angles(TABLE1.with_internal_sigma(0.0), 185 * DEG, 0.0).std
    floor = gum_angles(TABLE1.with_timer_sigma(0.0), 185 * DEG, 0.0).std
    expected = np.sqrt(timing_only**2 / s.values[:, None] + floor**2)
    np.testing.assert_allclose(s.gum_std, expected, rtol=1e-9)
    np.testing.assert_allclose(s.monte_carlo_std, expected, rtol=0.03)
    assert s.monte_carlo_std[-1, 0] == pytest.approx(floor[0], rel=0.03)


@pytest.mark.slow
def test_monte_carlo_converges_with_trials_as_003_fig_3():
    c = convergence_study(TABLE1, (100, 1000, 10_000, 100_000), rng=15)
    bound = 4 / np.sqrt(2 * (c.trials - 1))
    assert np.all(c.relative_error < bound[:, None])
    assert np.all(c.relative_error[-1] < 0.01)


# ---------------------------------------------------------------- bad input
def test_inputs_are_validated():
    with pytest.raises(InputError, match="angular velocity"):
        AngleModelInputs(omega=0)
    with pytest.raises(InputError, match="t1"):
        AngleModelInputs(sigma_t1=-1e-9)
    with pytest.raises(InputError, match="revolutions"):
        AngleModelInputs(revolutions=0)
    with pytest.raises(InputError, match="whole number"):
        AngleModelInputs(speed_revolutions=1.5)
    with pytest.raises(InputError, match="parallel"):
        AngleModelInputs(alpha0=0.0, alpha1=np.pi / 6, alpha2=np.pi / 6)


def test_targets_beyond_the_fans_and_bad_arguments_are_refused():
    with pytest.raises(UnreachablePointError, match=r"elevation 35\.00°"):
        monte_carlo_angles(TABLE1, 0.5, 35 * DEG, trials=10)
    with pytest.raises(InputError, match="finite"):
        gum_angles(TABLE1, np.nan, 0.0)
    with pytest.raises(InputError, match="broadcast"):
        gum_angles(TABLE1, [0.1, 0.2], [0.1, 0.2, 0.3])
    with pytest.raises(InputError, match="seed"):
        monte_carlo_angles(TABLE1, 0.5, 0.0, rng=None)
    with pytest.raises(InputError, match="trials"):
        monte_carlo_angles(TABLE1, 0.5, 0.0, trials=1)
    with pytest.raises(InputError, match="AngleModelInputs"):
        gum_angles({"omega": 314}, 0.5, 0.0)

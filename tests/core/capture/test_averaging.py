"""Capture averaging: sweep events → averaged scan angles, against the timing model.

The reference for every number is the simulator's timing model (000 eq 4, 003 eqs 3, 5):
crossings at t0 + θ T / 2π with white jitter σ_t on every time, so one revolution's angle
from consecutive strobes has variance (2π σ_t / T)² (1 + (1 − f)² + f²), f = θ / 2π, and
from a perfectly known period (2π σ_t / T)² · 2.
"""

import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.capture import (
    FLAG_DEVICE_ERROR,
    MISSING_TICK,
    REJECTION_REASONS,
    SWEEP_EVENT_DTYPE,
    EventBlock,
    PostureCapture,
    average_sweeps,
    evaluate_gates,
    events_from_seconds,
)
from core.errors import InputError
from core.instruments.transmitter import wrap_angle
from core.scenes.seed000 import seed000_array, seed000_nest_postures, seed000_transmitter
from core.scenes.seed000 import simulate_sweep_events as simulate

TICK_HZ = 100e6
PERIOD = 0.02
JITTER = 10e-9
IDS = list(range(6))


@pytest.fixture(scope="module")
def scene():
    tx = seed000_transmitter()
    array = seed000_array()
    _, poses = seed000_nest_postures()
    points = poses[0].apply(array.positions)
    return tx, points, tx.predict_angles(points)


def strobe_std(theta, jitter=JITTER, period=PERIOD):
    f = theta / (2 * np.pi)
    return 2 * np.pi * jitter / period * np.sqrt(1 + (1 - f) ** 2 + f**2)


def z_scores(averaged, true):
    return wrap_angle(averaged.angles - true) / averaged.standard_errors


# ---------------------------------------------------------------- exactness and statistics
def test_noise_free_events_give_the_true_angles(scene):
    tx, points, true = scene
    events = simulate(tx, points, np.random.default_rng(0), revolutions=100, timing_jitter_s=0)
    averaged = average_sweeps(events, TICK_HZ, IDS)
    quantum = 2 * np.pi / (PERIOD * TICK_HZ)  # one tick as a scan angle
    assert np.abs(wrap_angle(averaged.angles - true)).max() <= quantum
    assert averaged.usable.all()
    assert (averaged.used == 100).all()
    assert sum(averaged.rejections.values()) == 0
    # Rounding to ticks is all the scatter there is, and the std never claims less.
    assert (averaged.std >= quantum / np.sqrt(6) * (1 - 1e-12)).all()
    assert averaged.period_s == pytest.approx(PERIOD, rel=1e-9)
    assert averaged.duration_s == pytest.approx(100 * PERIOD, rel=1e-9)
    assert averaged.gaps == []


@pytest.mark.parametrize("source", ["strobes", "fit"])
def test_scatter_matches_the_timing_model(scene, source):
    tx, points, true = scene
    events = simulate(tx, points, np.random.default_rng(1), revolutions=2000)
    averaged = average_sweeps(events, TICK_HZ, IDS, period_source=source)
    if source == "strobes":
        expected = strobe_std(true)
    else:
        expected = np.full(true.shape, 2 * np.pi * JITTER / PERIOD * np.sqrt(2))
    # 2000 revolutions: the std is known to ≈ 1.6 %; rounding to 10 ns ticks adds ≈ 1 %.
    np.testing.assert_allclose(averaged.std, expected, rtol=0.06)
    # Revolutions sharing a strobe correlate: the mean is worth 2 σ²/n either way (see
    # test_standard_errors_are_honest_over_many_captures), not std²/n.
    mean_std = 2 * np.pi * JITTER / PERIOD * np.sqrt(2 / averaged.used)
    np.testing.assert_allclose(averaged.standard_errors, mean_std, rtol=0.08)
    assert averaged.period_source == source


def test_strobe_periods_beat_the_fitted_clock_on_the_same_events(scene):
    """Interpolating between the strobes on either side cancels part of their jitter."""
    tx, points, _ = scene
    events = simulate(tx, points, np.random.default_rng(2), revolutions=1000)
    strobes = average_sweeps(events, TICK_HZ, IDS)
    fitted = average_sweeps(events, TICK_HZ, IDS, period_source="fit")
    assert (strobes.std < fitted.std).all()


@pytest.mark.slow
def test_standard_errors_are_honest_over_many_captures(scene):
    """z = (mean − true) / standard error must be standard normal, capture after capture."""
    tx, points, true = scene
    rng = np.random.default_rng(3)
    z = np.array(
        [
            z_scores(average_sweeps(simulate(tx, points, rng, revolutions=100), TICK_HZ, IDS), true)
            for _ in range(300)
        ]
    )
    # 3600 z-values: their std is known to ≈ 1.2 %, their mean to ≈ 0.017.
    assert np.std(z) == pytest.approx(1.0, abs=0.06)
    assert abs(np.mean(z)) < 0.07


# ---------------------------------------------------------------- what a real stream does
def test_wrap_at_two_pi_averages_across_zero():
    """A receiver swept right at the strobe: some revolutions give 2π − ε, others +ε."""
    rng = np.random.default_rng(4)
    n = 200
    theta = rng.normal(0.0, 2e-5, n)  # true angle 0, scatter 2e-5 rad
    t0 = 1.0 + PERIOD * np.arange(n)
    crossing = t0 + np.mod(theta, 2 * np.pi) / (2 * np.pi) * PERIOD
    events = events_from_seconds(
        0, 7, np.arange(n), t0, crossing, t0 + 0.3 * PERIOD, t0 + PERIOD, tick_hz=TICK_HZ
    )
    averaged = average_sweeps(events, TICK_HZ, [7])
    assert abs(wrap_angle(averaged.angles[0, 0])) < 4 * averaged.standard_errors[0, 0]
    assert averaged.std[0, 0] == pytest.approx(2e-5, rel=0.15)
    assert averaged.rejections["outlier"] == 0


def test_missing_planes_are_counted_and_the_rest_used(scene):
    tx, points, true = scene
    events = simulate(tx, points, np.random.default_rng(5), revolutions=200, dropout=0.1)
    averaged = average_sweeps(events, TICK_HZ, IDS)
    missing = np.array(
        [
            [np.sum((events["receiver"] == r) & (events[f"t{j}"] == MISSING_TICK)) for j in (1, 2)]
            for r in IDS
        ]
    )
    np.testing.assert_array_equal(averaged.missing, missing)
    assert averaged.rejections["plane_missing"] == missing.sum()
    np.testing.assert_array_equal(averaged.used + averaged.rejected, 200 - missing)
    assert np.abs(z_scores(averaged, true)).max() < 4.5


def test_order_and_duplicates_do_not_matter(scene):
    tx, points, _ = scene
    rng = np.random.default_rng(6)
    events = simulate(tx, points, rng, revolutions=100)
    clean = average_sweeps(events, TICK_HZ, IDS)
    copies = events[rng.choice(len(events), 60, replace=False)]
    messy = np.concatenate([events, copies])[rng.permutation(len(events) + 60)]
    averaged = average_sweeps(messy, TICK_HZ, IDS)
    assert averaged.rejections["duplicate"] == 60
    np.testing.assert_array_equal(averaged.angles, clean.angles)
    np.testing.assert_array_equal(averaged.used, clean.used)
    np.testing.assert_array_equal(averaged.rejected, clean.rejected)


def test_a_conflicting_copy_keeps_the_revolution_that_fits_the_clock(scene):
    tx, points, _ = scene
    events = simulate(tx, points, np.random.default_rng(7), revolutions=100)
    clean = average_sweeps(events, TICK_HZ, IDS)
    bad = events[events["revolution"] == 50].copy()
    bad["t0"] += 40  # a strobe 0.4 µs off: the copy, not the original, misfits the clock
    bad["t1"] += 5000
    averaged = average_sweeps(np.concatenate([bad, events]), TICK_HZ, IDS)
    np.testing.assert_array_equal(averaged.angles, clean.angles)
    assert averaged.rejections["duplicate"] + averaged.rejections["strobe_outlier"] == len(bad)


def test_a_receiver_blocked_for_part_of_the_capture(scene):
    tx, points, true = scene
    rng = np.random.default_rng(8)
    events = simulate(tx, points, rng, revolutions=100, blocked={2: (1.4, 3.0), 4: (0.0, 2.7)})
    averaged = average_sweeps(events, TICK_HZ, IDS)
    assert averaged.usable.tolist() == [True, True, True, True, False, True]
    assert averaged.used[2].tolist() == [20, 20]
    assert averaged.longest_blocked_s[2] == pytest.approx(1.6, abs=PERIOD)
    assert np.isnan(averaged.angles[4]).all()
    assert abs(z_scores(averaged, true)[2]).max() < 4.5
    visible = evaluate_gates(averaged, names=seed000_array().names)[0]
    assert visible.name == "visible"
    assert not visible.passed
    assert visible.value == 5
    assert "P4" in visible.message
    assert "blocked 1.7 s" in visible.message  # P4: seen only from 2.7 s of 1.0–3.0 s


def test_outlying_revolutions_are_rejected(scene):
    tx, points, true = scene
    rng = np.random.default_rng(9)
    events = simulate(tx, points, rng, revolutions=300, gross_error_rate=0.03)
    clean = simulate(tx, points, np.random.default_rng(9), revolutions=300)
    hit = (events["t1"] != clean["t1"]).sum() + (events["t2"] != clean["t2"]).sum()
    averaged = average_sweeps(events, TICK_HZ, IDS)
    # Every 2 µs reflection (≈ 300 σ) is caught; a 4σ limit costs ≈ 0.006 % of good ones.
    assert hit <= averaged.rejections["outlier"] <= hit + 2
    assert np.abs(z_scores(averaged, true)).max() < 4.5
    assert averaged.std.max() < 1.2 * strobe_std(true).max()


def test_period_and_its_drift_are_measured(scene):
    tx, points, true = scene
    rng = np.random.default_rng(10)
    events = simulate(tx, points, rng, revolutions=500, period_drift_ppm_per_s=80.0)
    averaged = average_sweeps(events, TICK_HZ, IDS)
    # The simulated period grows by 80 ppm of the nominal period per second.
    assert averaged.drift_ppm_per_s == pytest.approx(80.0, rel=0.02)
    middle_s = 249.5 * PERIOD  # from the first strobe to the middle of 500 revolutions
    assert averaged.period_s == pytest.approx(PERIOD * (1 + 80e-6 * middle_s), rel=1e-7)
    for source in ("strobes", "fit"):
        assert (
            np.abs(z_scores(average_sweeps(events, TICK_HZ, IDS, period_source=source), true)).max()
            < 4.5
        )


def test_the_revolution_counter_may_wrap(scene):
    tx, points, _ = scene
    plain = simulate(tx, points, np.random.default_rng(11), revolutions=100)
    wrapped = simulate(
        tx, points, np.random.default_rng(11), revolutions=100, first_revolution=2**32 - 37
    )
    assert wrapped["revolution"].min() == 0
    assert wrapped["revolution"].max() == 2**32 - 1
    a = average_sweeps(plain, TICK_HZ, IDS)
    b = average_sweeps(wrapped, TICK_HZ, IDS)
    np.testing.assert_array_equal(a.angles, b.angles)
    assert b.revolutions == 100


def test_other_transmitters_and_unknown_receivers(scene):
    tx, points, _ = scene
    rng = np.random.default_rng(12)
    mine = simulate(tx, points, rng, revolutions=100, transmitter_id=2)
    other = simulate(tx, points[::-1], rng, revolutions=100, transmitter_id=1, period_s=0.021)
    stranger = simulate(tx, points[:1], rng, revolutions=100, transmitter_id=2, receiver_ids=[99])
    alone = average_sweeps(mine, TICK_HZ, IDS, transmitter_id=2)
    mixed = average_sweeps(np.concatenate([other, mine, stranger]), TICK_HZ, IDS, 2)
    np.testing.assert_array_equal(mixed.angles, alone.angles)
    assert mixed.rejections["unknown_receiver"] == 100
    assert mixed.transmitter_id == 2
    # Rows follow receiver_ids, whatever their order.
    reordered = average_sweeps(mine, TICK_HZ, IDS[::-1], transmitter_id=2)
    np.testing.assert_array_equal(reordered.angles, alone.angles[::-1])


# ---------------------------------------------------------------- bad events
def corrupt(events, rng, count):
    """Corrupt ``count`` random events each way the issue names; return the expected counts."""
    events = events.copy()
    picks = rng.choice(len(events), 5 * count, replace=False).reshape(5, count)
    # NaN times arrive as "missing" (events_from_seconds maps non-finite to MISSING_TICK).
    events["t0"][picks[0]] = MISSING_TICK
    events["t1"][picks[1]] = -123
    events["t2"][picks[2]] = events["t0_next"][picks[2]] + 500  # after the next strobe
    events["t0_next"][picks[3]] += 2_000_000  # a missed strobe: the period doubles
    events["flags"][picks[4]] |= FLAG_DEVICE_ERROR
    return events, {
        "missing_strobe": count,
        "negative_time": count,
        "outside_revolution": count,
        "period_jump": count,
        "flagged": count,
    }


def test_bad_events_are_rejected_with_counts(scene):
    tx, points, true = scene
    rng = np.random.default_rng(13)
    events = simulate(tx, points, rng, revolutions=200)
    bad, expected = corrupt(events, rng, 15)
    averaged = average_sweeps(bad, TICK_HZ, IDS)
    for reason, count in expected.items():
        assert averaged.rejections[reason] == count, reason
    assert set(averaged.rejections) == set(REJECTION_REASONS)
    assert averaged.usable.all()
    assert np.abs(z_scores(averaged, true)).max() < 4.5


def test_nan_and_infinite_times_from_seconds_are_missing_not_crashes():
    t0 = 1.0 + PERIOD * np.arange(50)
    t1 = t0 + 0.3 * PERIOD
    t1[[3, 7]] = [np.nan, np.inf]
    t0_bad = t0.copy()
    t0_bad[10] = np.nan
    events = events_from_seconds(
        0, 1, np.arange(50), t0_bad, t1, t0 + 0.6 * PERIOD, t0 + PERIOD, tick_hz=TICK_HZ
    )
    averaged = average_sweeps(events, TICK_HZ, [1])
    assert averaged.rejections["missing_strobe"] == 1
    assert averaged.rejections["plane_missing"] == 2
    assert averaged.used[0].tolist() == [47, 49]


def test_garbage_bytes_never_crash():
    rng = np.random.default_rng(14)
    raw = rng.integers(0, 256, size=SWEEP_EVENT_DTYPE.itemsize * 3000, dtype=np.uint8)
    events = raw.view(SWEEP_EVENT_DTYPE).copy()
    events["transmitter"][:2000] = 0
    events["receiver"][:2000] = rng.integers(0, 6, 2000)
    averaged = average_sweeps(events, TICK_HZ, IDS)
    assert not averaged.usable.any()
    assert np.isnan(averaged.angles).all()
    assert averaged.total_rejected > 0


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(0, 2),  # transmitter
            st.integers(0, 7),  # receiver
            st.integers(0, 2**32 - 1),  # revolution
            *(
                st.one_of(st.just(int(MISSING_TICK)), st.integers(-(2**40), 2**40))
                for _ in range(4)
            ),
            st.integers(0, 255),
            st.floats(allow_nan=True, allow_infinity=True),
        ),
        max_size=60,
    )
)
def test_any_event_contents_give_a_result_not_an_exception(rows):
    events = np.zeros(len(rows), dtype=SWEEP_EVENT_DTYPE)
    for i, (tr, rc, rev, t0, t1, t2, tn, flags, host) in enumerate(rows):
        events[i] = (tr, rc, rev, t0, t1, t2, tn, 0, flags, host)
    averaged = average_sweeps(events, TICK_HZ, IDS)
    assert averaged.angles.shape == (6, 2)
    finite = np.isfinite(averaged.angles)
    assert ((averaged.angles[finite] >= 0) & (averaged.angles[finite] < 2 * np.pi)).all()
    assert (averaged.used >= 0).all()
    for gate in evaluate_gates(averaged):
        assert isinstance(gate.message, str)
        assert gate.message


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31), st.integers(0, 40))
def test_junk_mixed_into_a_good_stream_does_not_move_the_angles(seed, junk_count):
    tx = seed000_transmitter()
    _, poses = seed000_nest_postures()
    points = poses[1].apply(seed000_array().positions)
    rng = np.random.default_rng(seed)
    events = simulate(tx, points, rng, revolutions=100)
    clean = average_sweeps(events, TICK_HZ, IDS)
    raw = rng.integers(0, 256, size=SWEEP_EVENT_DTYPE.itemsize * junk_count, dtype=np.uint8)
    junk = raw.view(SWEEP_EVENT_DTYPE).copy()
    junk["transmitter"] = 0
    junk["receiver"] = rng.integers(0, 6, junk_count)
    mixed = average_sweeps(np.concatenate([junk, events]), TICK_HZ, IDS)
    assert mixed.usable.all()
    # Junk either misfits the clock (rejected) or lands on a real revolution as a copy whose
    # strobe fits worse; it can never displace a good revolution's angle by more than noise.
    assert np.abs(wrap_angle(mixed.angles - clean.angles)).max() < 2 * clean.standard_errors.max()


# ---------------------------------------------------------------- live capture and gates
def test_live_capture_in_chunks_equals_one_batch(scene):
    tx, points, _ = scene
    events = simulate(tx, points, np.random.default_rng(15), revolutions=120)
    capture = PostureCapture(IDS, TICK_HZ, duration_s=2.0)
    assert capture.elapsed_s == 0.0
    assert not capture.is_complete
    seen = []
    for chunk in np.array_split(events, 12):
        capture.add(chunk)
        seen.append(capture.elapsed_s)
    assert np.all(np.diff(seen) > 0)
    assert capture.is_complete
    assert capture.elapsed_s == pytest.approx(120 * PERIOD, rel=1e-6)
    batch = average_sweeps(events, TICK_HZ, IDS)
    np.testing.assert_array_equal(capture.result().angles, batch.angles)
    np.testing.assert_array_equal(capture.events, events)
    assert all(g.passed for g in capture.gates()), [g.message for g in capture.gates()]


def test_capture_keeps_every_raw_event_and_accepts_event_blocks(scene):
    tx, points, _ = scene
    rng = np.random.default_rng(16)
    events = simulate(tx, points, rng, revolutions=50)
    junk = rng.integers(0, 256, SWEEP_EVENT_DTYPE.itemsize * 7, dtype=np.uint8).view(
        SWEEP_EVENT_DTYPE
    )
    capture = PostureCapture(IDS, TICK_HZ)
    capture.add(EventBlock(events, TICK_HZ, "simulator"))
    capture.add(junk)
    assert len(capture.events) == len(events) + 7
    big_endian = capture.events.astype(SWEEP_EVENT_DTYPE.newbyteorder(">"))
    again = PostureCapture(IDS, TICK_HZ)
    again.add(big_endian)  # as read back from a file with another byte order
    np.testing.assert_array_equal(again.result().angles, capture.result().angles)
    with pytest.raises(InputError, match="timed at"):
        capture.add(EventBlock(events, 50e6))
    # The events without a copy: read-only, and untouched by what arrives later.
    view = capture.events_view()
    np.testing.assert_array_equal(view, capture.events)
    assert not view.flags.writeable
    before = view.copy()
    capture.add(events)
    np.testing.assert_array_equal(view, before)
    assert capture.count == len(before) + len(events)
    capture.reset()
    assert len(capture.events) == 0


def test_noted_gaps_fail_the_continuity_gate(scene):
    tx, points, _ = scene
    events = simulate(tx, points, np.random.default_rng(17), revolutions=100)
    capture = PostureCapture(IDS, TICK_HZ)
    capture.add(events)
    assert capture.gates()[3].passed
    capture.note_gap(1.5, 1.9)
    capture.note_gap(1.8, 2.1)
    result = capture.result()
    assert result.gaps == [(1.5, 2.1)]
    gate = {g.name: g for g in capture.gates()}["continuous"]
    assert not gate.passed
    assert gate.value == pytest.approx(0.6)
    with pytest.raises(InputError, match="later one"):
        capture.note_gap(3.0, 2.0)
    with pytest.raises(InputError):
        capture.note_gap(float("nan"), 2.0)


def test_silent_revolutions_are_reported_as_gaps(scene):
    tx, points, _ = scene
    events = simulate(tx, points, np.random.default_rng(18), revolutions=100)
    lost = (events["revolution"] >= 40) & (events["revolution"] < 50)
    averaged = average_sweeps(events[~lost], TICK_HZ, IDS)
    assert averaged.missing_revolutions == 10
    ((start, end),) = averaged.gaps
    # Host times of the events on either side of the hole (simulated latency 2 ms).
    assert start == pytest.approx(1.0 + 40 * PERIOD + 0.002, abs=1e-9)
    assert end == pytest.approx(1.0 + 51 * PERIOD + 0.002, abs=1e-9)


def test_still_gate_fails_when_the_array_creeps(scene):
    tx, points, _ = scene
    rng = np.random.default_rng(19)
    chunks = []
    for step in range(20):  # the array creeps 0.6 mm sideways over 2 s
        shifted = points + np.array([0.0, 0.03 * step, 0.0])
        chunks.append(
            simulate(
                tx,
                shifted,
                rng,
                revolutions=5,
                start_s=1.0 + 5 * step * PERIOD,
                first_revolution=5 * step,
            )
        )
    capture = PostureCapture(IDS, TICK_HZ)
    capture.add(np.concatenate(chunks))
    still = {g.name: g for g in capture.gates()}["still"]
    assert not still.passed
    assert "moved" in still.message
    steady = PostureCapture(IDS, TICK_HZ)
    steady.add(simulate(tx, points, rng, revolutions=100))
    assert {g.name: g for g in steady.gates()}["still"].passed


def test_scatter_gate_fails_for_a_noisy_stream(scene):
    tx, points, _ = scene
    capture = PostureCapture(IDS, TICK_HZ)
    capture.add(
        simulate(tx, points, np.random.default_rng(20), revolutions=100, timing_jitter_s=200e-9)
    )
    scatter = {g.name: g for g in capture.gates()}["scatter"]
    assert not scatter.passed
    assert scatter.value > scatter.threshold
    assert "″" in scatter.message
    assert scatter.threshold_text == "5.2″"  # 2.5e-5 rad
    assert scatter.value_text.endswith("″")


def test_gates_before_any_data_say_so():
    gates = PostureCapture(IDS, TICK_HZ).gates()
    assert [g.name for g in gates] == ["visible", "scatter", "still", "continuous"]
    assert not any(g.passed for g in gates[:3])
    assert "not seen" in gates[0].message
    assert gates[1].value_text == "–"
    assert gates[0].threshold_text == "6"


def test_reader_thread_and_gui_thread_together(scene):
    tx, points, _ = scene
    events = simulate(tx, points, np.random.default_rng(21), revolutions=150)
    capture = PostureCapture(IDS, TICK_HZ, duration_s=3.0)
    errors = []

    def reader():
        try:
            for chunk in np.array_split(events, 75):
                capture.add(chunk)
        except Exception as error:  # pragma: no cover - reported below
            errors.append(error)

    thread = threading.Thread(target=reader)
    thread.start()
    while thread.is_alive():
        capture.gates()
        assert capture.elapsed_s <= 3.0 + 1e-9
    thread.join()
    assert not errors
    assert capture.is_complete
    np.testing.assert_array_equal(
        capture.result().angles, average_sweeps(events, TICK_HZ, IDS).angles
    )


# ---------------------------------------------------------------- bad calls
def test_bad_arguments_raise_clear_errors(scene):
    tx, points, _ = scene
    events = simulate(tx, points, np.random.default_rng(22), revolutions=20)
    with pytest.raises(InputError, match="SWEEP_EVENT_DTYPE"):
        average_sweeps(np.zeros(3), TICK_HZ, IDS)
    with pytest.raises(InputError, match="tick rate"):
        average_sweeps(events, 0.0, IDS)
    with pytest.raises(InputError, match="unique"):
        average_sweeps(events, TICK_HZ, [1, 1, 2])
    with pytest.raises(InputError, match="integers"):
        average_sweeps(events, TICK_HZ, ["P0", "P1"])
    with pytest.raises(InputError, match="period_source"):
        average_sweeps(events, TICK_HZ, IDS, period_source="guess")
    with pytest.raises(InputError, match="min_revolutions"):
        PostureCapture(IDS, TICK_HZ, min_revolutions=1)
    with pytest.raises(InputError, match="duration"):
        PostureCapture(IDS, TICK_HZ, duration_s=0)
    with pytest.raises(InputError, match="names"):
        PostureCapture(IDS, TICK_HZ, names=["a"])


def test_a_receiver_channel_with_its_own_latency_is_not_rejected(scene):
    """A fixed detection latency delays a receiver's strobe and crossings alike: its angles
    are unaffected and none of its revolutions may be called strobe outliers."""
    tx, points, _ = scene
    rng = np.random.default_rng(23)
    events = simulate(tx, points, rng, revolutions=100, period_drift_ppm_per_s=5.0)
    clean = average_sweeps(events, TICK_HZ, IDS)
    late = events.copy()
    for receiver, ticks in ((3, 12), (5, -40)):  # +120 ns and −400 ns channels
        mine = late["receiver"] == receiver
        for name in ("t0", "t1", "t2", "t0_next"):
            late[name][mine] += ticks
    averaged = average_sweeps(late, TICK_HZ, IDS)
    assert averaged.rejections["strobe_outlier"] == 0
    np.testing.assert_allclose(averaged.angles, clean.angles, rtol=0, atol=1e-12)

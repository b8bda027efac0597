"""The live capture averages incrementally, block by block, and gives exactly what averaging
the whole capture at once gives (issue 21, finding 10); a restart splits it (finding 6)."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.capture import PostureCapture, average_sweeps
from core.capture import averaging as averaging_module
from core.capture import live as live_module
from core.capture.averaging import BLOCK_REVOLUTIONS
from core.instruments.transmitter import wrap_angle
from core.scenes.seed000 import seed000_array, seed000_nest_postures, seed000_transmitter
from core.scenes.seed000 import simulate_sweep_events as simulate

TICK_HZ = 100e6
IDS = list(range(6))


def scene_points():
    tx = seed000_transmitter()
    _, poses = seed000_nest_postures()
    return tx, poses[0].apply(seed000_array().positions)


def long_stream(seed, revolutions, **kwargs):
    """A capture of several blocks, with the faults a real one has, in order of arrival."""
    tx, points = scene_points()
    rng = np.random.default_rng(seed)
    events = simulate(
        tx,
        points,
        rng,
        revolutions=revolutions,
        first_revolution=2**32 - 300,  # the 32-bit counter wraps inside the capture
        dropout=0.02,
        gross_error_rate=0.01,
        period_drift_ppm_per_s=3.0,
        blocked={2: (3.0, 3.5)},
        **kwargs,
    )
    events["host_time"] = 1000.0 + events["t0_next"] / TICK_HZ
    copies = events[rng.choice(len(events), 30, replace=False)]
    events = np.concatenate([events, copies])
    return events[np.argsort(events["host_time"], kind="stable")]


def assert_identical(a, b):
    for field in dataclasses.fields(a):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=field.name)
        else:
            assert x == y or (x != x and y != y), field.name  # NaN equals NaN here


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 2**16), st.lists(st.integers(1, 400), min_size=1, max_size=40))
def test_live_result_is_exactly_the_whole_capture_averaged_at_once(seed, sizes):
    events = long_stream(seed, 3 * BLOCK_REVOLUTIONS + 40)
    capture = PostureCapture(IDS, TICK_HZ, duration_s=1000.0)
    start = 0
    for k, size in enumerate(sizes * (len(events) // sum(sizes) + 1)):
        if start >= len(events):
            break
        capture.add(events[start : start + size])
        start += size
        if k % 7 == 0:  # results in between, as the GUI polls them
            assert_identical(capture.result(), average_sweeps(capture.events, TICK_HZ, IDS))
    whole = average_sweeps(events, TICK_HZ, IDS)
    assert whole.revolutions == 3 * BLOCK_REVOLUTIONS + 40
    assert_identical(capture.result(), whole)


def test_a_late_event_below_the_first_block_files_everything_again_and_stays_exact():
    events = long_stream(3, BLOCK_REVOLUTIONS + 100)
    early = events[events["revolution"] == events["revolution"][0]][:1].copy()
    early["revolution"] -= 50  # a wrong revolution number, arriving late
    capture = PostureCapture(IDS, TICK_HZ, duration_s=1000.0)
    half = len(events) // 2
    capture.add(events[:half])
    capture.result()
    capture.add(early)
    capture.add(events[half:])
    assert_identical(capture.result(), average_sweeps(capture.events, TICK_HZ, IDS))


def test_each_result_averages_only_the_blocks_that_changed(monkeypatch):
    """The cost per batch does not grow with the capture: counted in events averaged."""
    averaged_sizes = []
    real = live_module.average_block

    def counting(part, *args, **kwargs):
        averaged_sizes.append(len(part))
        return real(part, *args, **kwargs)

    monkeypatch.setattr(live_module, "average_block", counting)
    events = long_stream(4, 6 * BLOCK_REVOLUTIONS)
    capture = PostureCapture(IDS, TICK_HZ, duration_s=1000.0)
    per_result = []
    for start in range(0, len(events), 12):  # two revolutions a batch
        averaged_sizes.clear()
        capture.add(events[start : start + 12])
        capture.result()
        per_result.append(sum(averaged_sizes))
    block_events = 2 * BLOCK_REVOLUTIONS * len(IDS)  # a block, and one more at a boundary
    assert max(per_result) <= block_events
    assert max(per_result[-50:]) <= block_events  # as little at the end as at the start


def test_blocks_agree_with_one_window_to_a_fraction_of_the_standard_error(monkeypatch):
    """Combining blocks is a sound average: against one robust fit over the whole window
    (what the averaging did before blocks), the angles differ by far less than their
    standard errors and the statistics agree."""
    events = long_stream(5, 4 * BLOCK_REVOLUTIONS + 17)
    blocks = average_sweeps(events, TICK_HZ, IDS)
    monkeypatch.setattr(averaging_module, "BLOCK_REVOLUTIONS", 10**9)
    window = average_sweeps(events, TICK_HZ, IDS)
    assert blocks.usable.all()
    difference = wrap_angle(blocks.angles - window.angles)
    assert np.abs(difference / window.standard_errors).max() < 0.1
    np.testing.assert_allclose(blocks.std, window.std, rtol=0.05)
    np.testing.assert_allclose(blocks.standard_errors, window.standard_errors, rtol=0.1)
    np.testing.assert_allclose(
        blocks.drift, window.drift, atol=3 * window.drift_standard_errors.max()
    )
    np.testing.assert_allclose(blocks.drift_standard_errors, window.drift_standard_errors, rtol=0.1)
    for name in ("revolutions", "missing_revolutions"):
        assert getattr(blocks, name) == getattr(window, name)
    np.testing.assert_array_equal(blocks.missing, window.missing)
    np.testing.assert_allclose(blocks.longest_blocked_s, window.longest_blocked_s, rtol=1e-9)
    assert blocks.longest_blocked_s[2] == pytest.approx(0.5, abs=0.05)  # the blocked receiver
    assert blocks.period_s == pytest.approx(window.period_s, rel=1e-9)
    assert blocks.drift_ppm_per_s == pytest.approx(window.drift_ppm_per_s, rel=0.05)
    assert blocks.duration_s == pytest.approx(window.duration_s, rel=1e-9)
    # Rejections: the same events, give or take the borders of the robust tests.
    assert abs(blocks.total_rejected - window.total_rejected) <= 0.05 * window.total_rejected


def test_a_short_capture_is_one_block_and_averages_as_before(monkeypatch):
    events = long_stream(6, 100)
    one_block = average_sweeps(events, TICK_HZ, IDS)
    monkeypatch.setattr(averaging_module, "BLOCK_REVOLUTIONS", 10**9)
    assert_identical(one_block, average_sweeps(events, TICK_HZ, IDS))


def test_a_restart_splits_the_capture_and_the_events_before_are_never_averaged():
    """Issue 21 finding 6: a capture spanning a restart averaged as one."""
    before = long_stream(7, 150)
    after = long_stream(8, 150)  # the same revolution numbers and times again
    after["host_time"] += 10.0
    capture = PostureCapture(IDS, TICK_HZ, duration_s=2.0)
    capture.add(before)
    restart_time = float(before["host_time"].max()) + 5.0
    capture.note_restart(restart_time)
    capture.add(after)
    assert capture.restarts == (restart_time,)
    np.testing.assert_array_equal(capture.events_before_restart, before)
    np.testing.assert_array_equal(capture.events, after)
    gap = (float(before["host_time"].max()), restart_time)
    assert capture.noted_gaps == (gap,)
    result = capture.result()
    assert_identical(result, average_sweeps(after, TICK_HZ, IDS, noted_gaps=[gap]))
    assert result.rejections["duplicate"] == 30  # only the copies within the new boot
    gates = {g.name: g for g in capture.gates()}
    assert not gates["continuous"].passed
    # Averaged as one, the two boots' events collide on every key.
    merged = average_sweeps(np.concatenate([before, after]), TICK_HZ, IDS)
    assert merged.rejections["duplicate"] > len(after) // 2

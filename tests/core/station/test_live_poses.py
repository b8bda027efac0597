"""The live pose trace: every epoch resected in batches, as resect() would one by one."""

import itertools

import numpy as np
import pytest

from core.capture.epochs import EpochAssembler
from core.station.live_poses import LiveInstrument, LivePoses
from core.station.resection import resect
from tests.core.capture.test_epochs import TICK_HZ, all_epochs, scene_events

SIGMA = 1e-5


def stream(live: LivePoses, events, block_s=0.01, batch_s=0.2):
    """Feed events as a reader thread does (10 ms blocks) and process every ``batch_s``."""
    t = events["t0"] / TICK_HZ
    edges = np.searchsorted(t, np.arange(t[0], t[-1] + block_s, block_s))
    every = round(batch_s / block_s)
    for k, (a, b) in enumerate(itertools.pairwise(edges)):
        live.add(events[a:b])
        if k % every == every - 1:
            live.process()
    live.process(flush=True)


def one_by_one(model, array, epochs):
    """(times, probes) of the epochs resect() solves alone, and how many it refuses."""
    times, probes, refused = [], [], 0
    for e in range(len(epochs)):
        if epochs.receivers_seen()[e] < 3:
            refused += 1
            continue
        result = resect(model, array, epochs.angles[e], sigma=SIGMA)
        times.append(epochs.time_s[e])
        probes.append(result.translation)
    return np.array(times), np.array(probes), refused


def test_batches_give_the_poses_resect_gives_epoch_by_epoch():
    # Receivers 0-3 are blocked for a while: those epochs have 2 receivers, too few.
    blocked = {k: (1.2, 1.3) for k in range(4)}
    scene, events = scene_events(transmitters=3, receivers=6, revolutions=40, blocked=blocked)
    instruments = {s.transmitter_id: LiveInstrument(s.model, "test") for s in scene.transmitters}
    live = LivePoses(scene.array, range(6), TICK_HZ, instruments, sigma=SIGMA, window_s=60.0)
    stream(live, events)
    state = live.state()
    reference = all_epochs(EpochAssembler(range(6), TICK_HZ), events)
    assert [t.transmitter_id for t in state.traces] == [0, 1, 2]
    for trace in state.traces:
        spec = scene.transmitters[trace.transmitter_id]
        times, probes, refused = one_by_one(
            spec.model, scene.array, reference[trace.transmitter_id]
        )
        assert refused > 0
        assert trace.epochs == 40
        assert trace.failures["too_few_receivers"] == refused
        assert trace.failures["not_solved"] == 0
        assert trace.solved == len(times) == 40 - refused
        np.testing.assert_allclose(trace.time_s, times, rtol=0, atol=1e-9)
        np.testing.assert_allclose(trace.positions, probes, rtol=0, atol=1e-4)  # mm
        # The scatter of single revolutions at 9.7 m: a fraction of a millimetre.
        assert 0.005 < trace.sigma_3d_mm < 2.0


def test_a_transmitter_without_instrument_is_counted_not_resected():
    scene, events = scene_events(transmitters=2, receivers=6, revolutions=10)
    spec = scene.transmitters[0]
    live = LivePoses(scene.array, range(6), TICK_HZ, {0: LiveInstrument(spec.model, "test")})
    stream(live, events)
    other = live.state().trace(1)
    assert other.source == ""
    assert other.solved == 0
    assert len(other.positions) == 0
    assert other.failures["no_instrument"] == other.epochs == 10
    assert live.state().trace(0).solved == 10


def test_the_window_keeps_only_the_last_seconds():
    scene, events = scene_events(transmitters=1, receivers=6, revolutions=100)
    spec = scene.transmitters[0]
    live = LivePoses(
        scene.array, range(6), TICK_HZ, {0: LiveInstrument(spec.model, "t")}, window_s=0.5
    )
    stream(live, events)
    trace = live.state().trace(0)
    assert trace.solved == 100
    assert trace.time_s[-1] - trace.time_s[0] == pytest.approx(0.5, abs=0.021)

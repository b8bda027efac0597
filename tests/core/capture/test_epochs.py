"""Sweep events grouped into epochs (one revolution of one transmitter) for live poses."""

from dataclasses import replace

import numpy as np

from core.capture.epochs import EpochAssembler, Epochs, event_scan_angles
from core.simulator.device import demo_scene

TICK_HZ = 100e6


def scene_events(transmitters=2, receivers=6, revolutions=12, seed=3, **scene_options):
    scene = replace(demo_scene(transmitters, receivers), **scene_options)
    rng = np.random.default_rng(seed)
    parts = [
        scene.sweep_events(spec, rng, revolutions=revolutions, tick_hz=TICK_HZ)
        for spec in scene.transmitters
    ]
    events = np.concatenate(parts)
    return scene, events[np.argsort(events["t0"], kind="stable")]


def all_epochs(assembler, events):
    """Every epoch of ``events``, one :class:`Epochs` per transmitter (add, then flush)."""
    groups = assembler.add(events) + assembler.flush()
    out = {}
    for g in groups:
        if g.transmitter_id in out:
            a = out[g.transmitter_id]
            g = Epochs(
                g.transmitter_id,
                np.concatenate([a.revolutions, g.revolutions]),
                np.concatenate([a.time_s, g.time_s]),
                np.concatenate([a.angles, g.angles]),
            )
        out[g.transmitter_id] = g
    return out


def test_epochs_hold_each_receivers_angles_in_array_order():
    _scene, events = scene_events()
    # The array lists the receivers in another order than their IDs.
    ids = [3, 1, 0, 2, 5, 4]
    assembler = EpochAssembler(ids, TICK_HZ)
    by_tx = all_epochs(assembler, events)
    assert sorted(by_tx) == [0, 1]
    theta = event_scan_angles(events)
    for tx, epochs in by_tx.items():
        assert len(epochs) == 12
        assert np.all(np.diff(epochs.revolutions) == 1)
        for e in (0, 7, 11):
            for k, receiver in enumerate(ids):
                row = np.flatnonzero(
                    (events["transmitter"] == tx)
                    & (events["receiver"] == receiver)
                    & (events["revolution"] == epochs.revolutions[e])
                )
                assert len(row) == 1
                np.testing.assert_array_equal(epochs.angles[e, k], theta[row[0]])
        assert np.all(epochs.receivers_seen() == 6)


def test_the_newest_revolution_waits_until_a_later_one_arrives():
    _, events = scene_events(transmitters=1, revolutions=3)
    assembler = EpochAssembler(range(6), TICK_HZ)
    first = events[events["revolution"] == 0]
    # Half of revolution 0 arrives: nothing is closed yet, then the rest with revolution 1.
    assert assembler.add(first[:3]) == []
    closed = assembler.add(np.concatenate([first[3:], events[events["revolution"] == 1]]))
    assert len(closed) == 1
    assert list(closed[0].revolutions) == [0]
    assert closed[0].receivers_seen()[0] == 6  # both halves of revolution 0
    rest = assembler.add(events[events["revolution"] == 2]) + assembler.flush()
    assert [list(g.revolutions) for g in rest] == [[1], [2]]


def test_events_of_other_receivers_are_ignored():
    _, events = scene_events(transmitters=1, receivers=8, revolutions=2)
    assembler = EpochAssembler(range(6), TICK_HZ)
    epochs = all_epochs(assembler, events)
    assert all(g.angles.shape[1:] == (6, 2) for g in epochs.values())

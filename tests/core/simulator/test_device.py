"""The device simulator's scene and timing: chained revolutions, demo geometry, drift, the
FIFO that overflows, and the heartbeat."""

import time

import numpy as np
import pytest
import serial

from core.errors import InputError
from core.hardware import protocol as p
from core.hardware.transport import MessageReceived, ReceiverLink
from core.scenes.seed000 import simulate_sweep_events
from core.simulator.device import (
    SimulatedDevice,
    SimulatedScene,
    SimulatedTransmitter,
    demo_array,
    demo_scene,
)


def test_chained_revolutions_share_their_strobe_detections():
    """A receiver's t0 is its previous revolution's t0_next, across separate calls."""
    scene = demo_scene(1, 6)
    spec = scene.transmitters[0]
    points = scene.receivers_in(spec, scene.world_from_array)
    rng = np.random.default_rng(1)
    first = simulate_sweep_events(spec.model, points, rng, revolutions=1, start_s=1.0)
    second = simulate_sweep_events(
        spec.model,
        points,
        rng,
        revolutions=1,
        start_s=1.02,
        first_revolution=1,
        first_strobe_s=first["t0_next"] / 100e6,
    )
    np.testing.assert_array_equal(second["t0"], first["t0_next"])
    # Unknown detections (NaN) are drawn as before.
    partial = np.where(np.arange(6) < 3, first["t0_next"] / 100e6, np.nan)
    third = simulate_sweep_events(
        spec.model, points, rng, revolutions=1, start_s=1.02, first_strobe_s=partial
    )
    np.testing.assert_array_equal(third["t0"][:3], first["t0_next"][:3])
    assert np.all(np.abs(third["t0"][3:] - 102_000_000) < 10)  # 10 ns jitter, 1 tick = 10 ns


@pytest.mark.parametrize("transmitters", [1, 4, 8])
@pytest.mark.parametrize("receivers", [3, 6, 8, 16])
def test_every_demo_receiver_is_swept_by_every_transmitter(transmitters, receivers):
    scene = demo_scene(transmitters, receivers)
    assert len(scene.array) == receivers
    for spec in scene.transmitters:
        angles = spec.model.predict_angles(
            scene.receivers_in(spec, scene.world_from_array), unreachable="nan"
        )
        assert np.isfinite(angles).all()
        distance = spec.world_from_tx.translation - scene.world_from_array.translation
        assert 9000 < np.linalg.norm(distance) < 10500
    rates = [1 / t.period_s for t in scene.transmitters]
    assert len(set(rates)) == transmitters  # heads not in step


def test_bad_scenes_are_refused():
    with pytest.raises(InputError, match="3 to 16"):
        demo_array(17)
    with pytest.raises(InputError, match="1 to 8"):
        demo_scene(0)
    scene = demo_scene(2)
    with pytest.raises(InputError, match="distinct IDs"):
        SimulatedScene((scene.transmitters[0],) * 2, scene.array, scene.world_from_array)
    with pytest.raises(InputError, match="One receiver ID"):
        SimulatedScene(scene.transmitters, scene.array, scene.world_from_array, (1, 2))
    with pytest.raises(InputError, match="positive"):
        SimulatedDevice(scene, "tcp", speed=0)


def test_stream_continuity_drift_and_status_over_the_link():
    base = demo_scene(1, 6)
    spec = base.transmitters[0]
    drifting = SimulatedTransmitter(spec.model, 0, spec.world_from_tx, 0.02, 2000.0)
    scene = SimulatedScene((drifting,), base.array, base.world_from_array)
    with (
        SimulatedDevice(scene, "tcp", seed=4, speed=5.0) as device,
        ReceiverLink(device.url) as link,
    ):
        link.start_streaming()
        time.sleep(1.0)  # five simulated seconds
        status = link.query_status()
        link.stop_streaming()
    events = device.sent_events()
    for receiver in range(6):
        mine = events[events["receiver"] == receiver]
        assert np.all(np.diff(mine["revolution"].astype(np.int64)) == 1)
        np.testing.assert_array_equal(mine["t0"][1:], mine["t0_next"][:-1])
    # The head slows by 2000 ppm of its period per second, as the scene says.
    period = (events["t0_next"] - events["t0"]) / 100e6
    t = events["t0"] / 100e6
    slope = np.polyfit(t - t[0], period / 0.02 - 1, 1)[0]
    assert slope == pytest.approx(2000e-6, rel=0.05)
    assert status.streaming
    assert status.transmitters[0].transmitter == 0
    assert status.transmitters[0].receivers_seen == 6
    assert status.events_sent <= len(events)
    assert status.device_time > events["t0"].min()


def test_full_fifo_drops_whole_blocks_and_says_so():
    scene = demo_scene(1, 8)
    with SimulatedDevice(scene, "pty", seed=6, speed=4.0, fifo_bytes=2000) as device:
        # A host that asks for data and then does not read: the pty fills, then the FIFO.
        lazy = serial.serial_for_url(device.url)
        lazy.write(p.encode_message(p.Command(p.MessageType.START_STREAMING), 0))
        deadline = time.monotonic() + 20
        while device.statistics().events_dropped == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        lazy.close()
        with ReceiverLink(device.url) as link:
            link.start_streaming()
            errors = []
            deadline = time.monotonic() + 5
            while not errors and time.monotonic() < deadline:
                item = link.get(timeout=0.1)
                if isinstance(item, MessageReceived) and isinstance(
                    item.message, p.DeviceErrorMessage
                ):
                    errors.append(item.message)
            time.sleep(0.2)
            status = link.query_status()
            statistics = link.statistics()
        stats = device.statistics()
    assert stats.events_dropped > 0
    assert errors[0].code == p.DeviceErrorCode.FIFO_OVERFLOW
    assert errors[0].severity == p.Severity.WARNING
    assert "events dropped" in errors[0].message
    # The heartbeat tells the host, and the link shows it.
    assert status.events_dropped == stats.events_dropped
    assert statistics.device_events_dropped == stats.events_dropped
    # Whole blocks are dropped, and none of their events was also sent.
    dropped = device.dropped_events()
    assert len(dropped) == stats.events_dropped
    sent_keys = set(device.sent_events()[["revolution", "receiver"]].tolist())
    assert not sent_keys & set(dropped[["revolution", "receiver"]].tolist())

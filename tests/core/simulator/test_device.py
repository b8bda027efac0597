"""The device simulator's scene and timing: chained revolutions, demo geometry, drift, the
FIFO that overflows, and the heartbeat."""

import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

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


# ---------------------------------------------------------------- issue 21: arguments
SIMULATOR_OPTIONS = {
    # flag: (core limit, scale from the flag's unit to the core's)
    "--tcp": ("tcp_port", 1.0),
    "--transmitters": ("transmitters", 1.0),
    "--receivers": ("receivers", 1.0),
    "--rate": ("rate_hz", 1.0),
    "--tick-hz": ("tick_hz", 1.0),
    "--jitter-ns": ("timing_jitter_s", 1e-9),
    "--dropout": ("probability", 1.0),
    "--gross-errors": ("probability", 1.0),
    "--garbage": ("probability", 1.0),
    "--corrupt": ("probability", 1.0),
    "--speed": ("speed", 1.0),
}


def test_every_simulator_option_shows_its_range_in_the_help():
    from app.cli import build_parser

    sim = build_parser()._subparsers._group_actions[0].choices["simulate-device"]
    for action in sim._actions:
        if action.option_strings and action.dest != "help":
            assert " to " in action.help, action.option_strings
            assert action.help.rstrip().endswith("]"), action.option_strings


@settings(max_examples=400, deadline=None)
@given(
    st.sampled_from([*SIMULATOR_OPTIONS, "--duration", "--report-every", "--seed"]),
    st.one_of(
        st.floats(),
        st.integers(-(2**66), 2**66),
        st.sampled_from(["nan", "inf", "-inf", "1e6", "-50", "0", "", "ten", "1e400"]),
    ),
)
def test_simulator_options_outside_their_range_are_refused_by_the_command_line(flag, value):
    """Issue 21 finding 9: --rate -50/inf/1e6 and --speed 1e6 spun at 100 % CPU, --rate 0
    raised ZeroDivisionError, --tcp 99999 OverflowError, --report-every 0 flooded the
    terminal; NaN or absurd values killed the simulator thread."""
    from app.cli import build_parser
    from core.simulator.device import LIMITS

    text = str(value)
    parser = build_parser()
    try:
        args = parser.parse_args(["simulate-device", flag, text])
    except SystemExit as exit_:
        refused = exit_.code
    else:
        refused = None
    if refused is not None:
        assert refused == 2
        return
    parsed = getattr(args, flag[2:].replace("-", "_"))
    assert math.isfinite(parsed)
    if flag in SIMULATOR_OPTIONS:
        name, scale = SIMULATOR_OPTIONS[flag]
        assert LIMITS[name].check(parsed * scale, name) == pytest.approx(parsed * scale)
    elif flag == "--duration":
        assert 0 <= parsed <= 1e7
    elif flag == "--report-every":
        assert 0.1 <= parsed <= 3600
    else:
        assert 0 <= parsed < 2**32


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"rate_hz": float("nan")}, "rate_hz"),
        ({"rate_hz": -50.0}, "rate_hz"),
        ({"timing_jitter_s": 1.0}, "timing_jitter_s"),
        ({"dropout": 1.5}, "dropout"),
        ({"gross_error_rate": -0.1}, "gross_error_rate"),
    ],
)
def test_demo_scene_refuses_settings_outside_their_range(kwargs, name):
    with pytest.raises(InputError, match=name):
        demo_scene(1, 6, **kwargs)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"speed": 1e6}, "speed"),
        ({"speed": float("nan")}, "speed"),
        ({"tick_hz": 1e12}, "tick_hz"),
        ({"tcp_port": 99999}, "tcp_port"),
        ({"garbage_rate": 2.0}, "garbage_rate"),
        ({"corrupt_rate": float("nan")}, "corrupt_rate"),
        ({"status_interval_s": 0.0}, "status_interval_s"),
    ],
)
def test_simulated_device_refuses_settings_outside_their_range(kwargs, name):
    with pytest.raises(InputError, match=name):
        SimulatedDevice(demo_scene(1, 6), "tcp", **kwargs)


def test_a_failed_device_loop_is_visible_to_its_owner(monkeypatch):
    import core.simulator.device as device_module

    def broken(*args, **kwargs):
        raise RuntimeError("the scene cannot be simulated")

    monkeypatch.setattr(device_module, "simulate_sweep_events", broken)
    device = SimulatedDevice(demo_scene(1, 6), "tcp").start()
    try:
        device._thread.join(timeout=30)
        assert not device.running
        assert "cannot be simulated" in str(device.failure)
    finally:
        device.stop()


def run_simulator(*options):
    return subprocess.Popen(
        [sys.executable, "-m", "app.cli", "simulate-device", "--tcp", "0", *options],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


# The heaviest scene the options allow: the device loop then cannot keep up with its clock,
# and must still hear the deadline and SIGTERM.
HEAVIEST = ["--rate", "200", "--speed", "100", "--transmitters", "8", "--receivers", "16"]


def test_the_simulator_stops_after_its_duration_however_heavy_the_scene():
    process = run_simulator(*HEAVIEST, "--duration", "1", "--report-every", "3600")
    out, err = process.communicate(timeout=120)  # a hang guard, not a performance limit
    assert process.returncode == 0, err
    assert "device stopped" in out


def test_the_simulator_stops_on_sigterm_however_heavy_the_scene():
    process = run_simulator(*HEAVIEST)
    for line in process.stdout:
        if "Ctrl-C" in line:
            break
    time.sleep(0.5)
    process.send_signal(signal.SIGTERM)
    out, err = process.communicate(timeout=120)  # a hang guard, not a performance limit
    assert process.returncode == 0, err
    assert "device stopped" in out

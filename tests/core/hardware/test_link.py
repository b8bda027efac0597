"""Device simulator and serial link: command → reply exchanges over a real pty, the reader
thread, statistics, faults, back-pressure, reconnects and port discovery."""

import contextlib
import math
import re
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import serial
from hypothesis import strategies as st
from serial.rfc2217 import PortManager
from serial.tools.list_ports_common import ListPortInfo

from core.capture.events import MISSING_TICK
from core.geometry.rotations import rotvec_from_matrix
from core.hardware import protocol as p
from core.hardware.discovery import Match, classify, identify, list_receivers
from core.hardware.errors import CommandRejectedError, DeviceTimeoutError, PortUnavailableError
from core.hardware.parser import StreamParser
from core.hardware.transport import (
    DeviceRestarted,
    EventBatch,
    LinkGap,
    LinkState,
    MessageReceived,
    ReceiverLink,
    ReconnectPolicy,
    StateChanged,
    feed_capture,
)
from core.instruments.transmitter import scan_angle, wrap_angle
from core.scenes.seed000 import Pose, seed000_nest_postures, seed000_transmitter
from core.simulator.device import SimulatedDevice, demo_scene

FAST_RETRY = ReconnectPolicy(initial_s=0.02, factor=2.0, max_s=0.2)
IDENTITY = ["transmitter", "receiver", "revolution", "t0", "t1", "t2", "t0_next", "flags"]


def same_events(a, b):
    return np.array_equal(a[IDENTITY], b[IDENTITY])


class RawHost:
    """The host end of a line, by hand: pyserial and the parser, nothing else."""

    def __init__(self, url):
        self.port = serial.serial_for_url(url, timeout=0.02)
        self.parser = StreamParser()
        self.sequence = 0
        self.events = []
        self.messages = []

    def send(self, message):
        self.port.write(p.encode_message(message, self.sequence))
        self.sequence += 1
        return self.sequence - 1

    def read_for(self, seconds):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self._read()

    def read_until(self, predicate, timeout=3.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self._read()
            if predicate():
                return
        raise AssertionError("the device did not answer as expected")

    def _read(self):
        r = self.parser.feed(self.port.read(self.port.in_waiting or 1), time.time())
        self.events.append(r.events)
        self.messages += r.messages

    def all_events(self):
        return np.concatenate(self.events)

    def acks(self):
        return [m for m in self.messages if isinstance(m, p.Ack)]


@pytest.fixture
def pty_device():
    with SimulatedDevice(demo_scene(1, 6), "pty", seed=5, speed=2.0) as device:
        yield device


# ---------------------------------------------------------------- expected exchanges
def test_query_info_gets_device_info_then_its_ack(pty_device):
    host = RawHost(pty_device.url)
    sequence = host.send(p.Command(p.MessageType.QUERY_INFO))
    host.read_until(lambda: host.acks())
    # The hello (sent at power-on, held until the host spoke) and the answer, then the ACK.
    answers = [m for m in host.messages if not isinstance(m, p.Status)]  # not heartbeats
    assert [type(m) for m in answers] == [p.DeviceInfo, p.DeviceInfo, p.Ack]
    info = answers[1]
    assert info.is_simulator
    assert info.capabilities & p.CAPABILITY_SET_POSTURE
    assert info.tick_hz == 100e6
    assert not info.streaming
    ack = answers[2]
    assert (ack.command_sequence, ack.command_type, ack.result) == (
        sequence,
        p.MessageType.QUERY_INFO,
        p.AckResult.OK,
    )
    assert len(host.all_events()) == 0  # not streaming yet


def test_start_stream_stop_and_nothing_after_the_stop_ack(pty_device):
    host = RawHost(pty_device.url)
    host.send(p.Command(p.MessageType.START_STREAMING))
    host.read_until(lambda: len(host.acks()) == 1 and len(host.all_events()) >= 60)
    start_ack = host.acks()[0]
    host.send(p.Command(p.MessageType.STOP_STREAMING))
    host.read_until(lambda: len(host.acks()) == 2)
    stop_ack = host.acks()[1]
    assert stop_ack.ok
    assert stop_ack.device_time > start_ack.device_time
    received = len(host.all_events())
    host.read_for(0.3)
    assert len(host.all_events()) == received  # no SWEEP_BLOCK after the STOP's ACK
    events = host.all_events()
    # Every revolution completed (next strobe seen) between the two commands was sent.
    assert events["t0_next"].max() <= stop_ack.device_time + 100  # + the strobe's jitter
    assert events["t0"].min() >= start_ack.device_time - 2_000_000  # ≤ one period before
    revolutions = np.unique(events["revolution"])
    assert np.all(np.diff(revolutions) == 1)
    assert set(events["receiver"].tolist()) == set(range(6))
    # The device's own log agrees with what arrived, event for event.
    assert same_events(events, pty_device.sent_events())


def test_set_rate_decimates_and_bad_arguments_are_refused(pty_device):
    host = RawHost(pty_device.url)
    host.send(p.SetRate(10.0))
    host.send(p.SetRate(float("nan")))
    host.send(p.Command(p.MessageType.START_STREAMING))
    host.read_until(lambda: len(host.all_events()) >= 60)
    good, bad, _ = host.acks()
    assert good.ok
    assert bad.result == p.AckResult.BAD_ARGUMENT
    assert "report_hz" in bad.message
    revolutions = np.unique(host.all_events()["revolution"])
    assert np.all(np.diff(revolutions) == 5)  # 50 Hz head reported at 10 Hz
    host.send(p.Command(p.MessageType.QUERY_INFO))
    host.read_until(lambda: len(host.acks()) == 4)
    assert [m for m in host.messages if isinstance(m, p.DeviceInfo)][-1].report_hz == 10.0


def test_unknown_and_misdirected_commands_are_answered(pty_device):
    host = RawHost(pty_device.url)
    host.port.write(p.encode_frame(0x7E, b"", 0))
    host.port.write(p.encode_message(p.Status(0, False, 0, 0, 0.0), 1))
    host.read_until(lambda: len(host.acks()) == 2)
    unknown, misdirected = host.acks()
    assert (unknown.command_sequence, unknown.result) == (0, p.AckResult.UNKNOWN_COMMAND)
    assert "0x7E" in unknown.message
    assert (misdirected.command_type, misdirected.result) == (
        p.MessageType.STATUS,
        p.AckResult.UNKNOWN_COMMAND,
    )


def test_a_damaged_command_gets_no_ack(pty_device):
    host = RawHost(pty_device.url)
    frame = bytearray(p.encode_message(p.Command(p.MessageType.QUERY_STATUS), 0))
    frame[-1] ^= 0xFF
    host.port.write(bytes(frame))
    host.send(p.Command(p.MessageType.QUERY_STATUS))
    host.read_until(lambda: host.acks())
    host.read_for(0.1)
    assert [a.command_sequence for a in host.acks()] == [0]  # the intact one only (seq 0)
    assert pty_device.statistics().commands == 1


def angles_of(events):
    period = events["t0_next"] - events["t0"]
    return np.stack(
        [scan_angle(events[name], events["t0"], period) for name in ("t1", "t2")], axis=1
    )


def test_set_posture_moves_the_array_from_the_acked_device_time(pty_device):
    _, postures = seed000_nest_postures()
    tx = seed000_transmitter()
    array = pty_device.scene.array
    host = RawHost(pty_device.url)
    host.send(p.Command(p.MessageType.START_STREAMING))
    host.read_until(lambda: len(host.all_events()) >= 30)
    new = postures[2]
    host.send(p.SetPosture(tuple(rotvec_from_matrix(new.rotation)), tuple(new.translation)))
    host.read_until(lambda: len(host.acks()) == 2)
    moved_at = host.acks()[1].device_time
    host.read_until(lambda: (host.all_events()["t0"] > moved_at).sum() >= 30)
    events = host.all_events()
    events = events[(events["t1"] != MISSING_TICK) & (events["t2"] != MISSING_TICK)]
    angles = angles_of(events)
    index = events["receiver"].astype(int)
    for pose, selected in ((postures[0], events["t0"] < moved_at), (new, events["t0"] > moved_at)):
        truth = tx.predict_angles(pose.apply(array.positions))[index[selected]]
        # 10 ns jitter at 50 Hz is ≈ 3 µrad per crossing; the postures differ by ≫ that.
        assert np.abs(wrap_angle(angles[selected] - truth)).max() < 5e-5
    other = tx.predict_angles(postures[0].apply(array.positions))[index[events["t0"] > moved_at]]
    assert np.abs(wrap_angle(angles[events["t0"] > moved_at] - other)).max() > 1e-2


# ---------------------------------------------------------------- the link
def test_link_over_tcp_delivers_every_event_with_statistics():
    with SimulatedDevice(demo_scene(2, 8), "tcp", seed=7, speed=2.0) as device:
        link = ReceiverLink(device.url, rate_window_s=1.0).open()
        assert link.device_info.is_simulator
        link.start_streaming()
        received = []
        while sum(map(len, received)) < 3000:
            item = link.get(timeout=2.0)
            assert item is not None
            if isinstance(item, EventBatch):
                received.append(item.events)
        stats = link.statistics()
        link.stop_streaming()
        time.sleep(0.05)
        received += [i.events for i in link.drain() if isinstance(i, EventBatch)]
        link.close()
        events = np.concatenate(received)
        assert same_events(events, device.sent_events())
    assert stats.state is LinkState.CONNECTED
    assert (stats.reconnects, stats.frames_lost, stats.events_dropped) == (0, 0, 0)
    assert sum(stats.parse_errors.values()) == 0
    # 16 channels (2 transmitters × 8 receivers) at ≈ 50 revolutions per simulated second,
    # and the simulated clock runs at twice real time.
    assert len(stats.channel_rates) == 16
    for rate in stats.channel_rates.values():
        assert 50 < rate < 150
    assert stats.events_per_s == pytest.approx(sum(stats.channel_rates.values()))
    assert stats.commands_sent == 1  # identification on connect is not a waited command
    assert stats.device_info.serial_number == "SIM-0001"


def test_garbage_and_damaged_frames_are_counted_and_lose_only_themselves():
    with SimulatedDevice(
        demo_scene(1, 8), "pty", seed=8, speed=4.0, garbage_rate=0.3, corrupt_rate=0.1
    ) as device:
        link = ReceiverLink(device.url).open()
        link.start_streaming()
        received = []
        while device.statistics().frames_corrupted < 10:
            item = link.get(timeout=2.0)
            if isinstance(item, EventBatch):
                received.append(item.events)
        link.stop_streaming()
        time.sleep(0.05)
        received += [i.events for i in link.drain() if isinstance(i, EventBatch)]
        stats = link.statistics()
        link.close()
        device_stats = device.statistics()
        events = np.concatenate(received)
        assert same_events(events, device.sent_events())
        # A damaged block is rejected by one of its checks and its number is missing.
        assert sum(stats.parse_errors.values()) >= 1
        assert stats.frames_lost == device_stats.frames_corrupted
        assert stats.bytes_skipped >= device_stats.garbage_bytes
        # None of the damaged blocks' events slipped through.
        corrupted = device.corrupted_events()
        assert len(corrupted) > 0
        keys = {tuple(e) for e in events[["transmitter", "receiver", "revolution"]].tolist()}
        for e in corrupted[["transmitter", "receiver", "revolution"]].tolist():
            assert tuple(e) not in keys


@pytest.mark.parametrize("endpoint", ["pty", "tcp"])
def test_cable_pulled_mid_stream_reconnects_and_keeps_everything(endpoint):
    with SimulatedDevice(demo_scene(2, 8), endpoint, seed=9, speed=2.0) as device:
        link = ReceiverLink(device.url, reconnect=FAST_RETRY).open()
        link.start_streaming()
        items = []

        def collect(seconds):
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline:
                item = link.get(timeout=0.05)
                if item is not None:
                    items.append(item)

        collect(0.5)
        pulled_at = time.time()
        pulled_sim = device.now_s()
        device.pull_cable(0.4)
        collect(1.5)
        link.stop_streaming()
        collect(0.1)
        stats = link.statistics()
        link.close()
        sent = device.sent_events()
    events = np.concatenate([i.events for i in items if isinstance(i, EventBatch)])
    states = [i.state for i in items if isinstance(i, StateChanged)]
    gaps = [i for i in items if isinstance(i, LinkGap)]
    assert states == [LinkState.CONNECTED, LinkState.DISCONNECTED, LinkState.CONNECTED]
    assert stats.reconnects == 1
    assert len(gaps) == 1
    assert stats.gaps == tuple(gaps)
    assert gaps[0].start <= pulled_at + 0.05 < gaps[0].end
    assert gaps[0].end - gaps[0].start >= 0.35
    # The gap comes before the first events received after the reconnection.
    gap_index = next(k for k, i in enumerate(items) if isinstance(i, LinkGap))
    after = [i for i in items[gap_index:] if isinstance(i, EventBatch)]
    assert after
    assert after[0].host_time >= gaps[0].end
    # Streaming resumed by itself, and nothing received was lost or invented: the events
    # are the device's sent log, in order, except what was in the pty's buffer at the pull.
    assert events["host_time"].max() > gaps[0].end
    if endpoint == "tcp":  # TCP delivers what was in flight before it closes
        assert same_events(events, sent)
    else:
        sent_keys = sent[IDENTITY].tolist()
        got = events[IDENTITY].tolist()
        position = {key: k for k, key in enumerate(sent_keys)}
        indices = np.array([position[key] for key in got])
        assert np.all(np.diff(indices) > 0)  # a subsequence of the sent log, in order
        missing = np.setdiff1d(np.arange(len(sent)), indices)
        if missing.size:  # one contiguous run, handed to the pty just before the pull
            # (within 1 simulated s = 0.5 s real, however loaded the machine)
            assert np.all(np.diff(missing) == 1)
            handed = sent["host_time"][missing]
            assert np.all((handed <= pulled_sim + 0.1) & (handed > pulled_sim - 1.0))


def test_port_that_appears_later_is_picked_up_with_back_off():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    link = ReceiverLink(f"socket://127.0.0.1:{port}", reconnect=FAST_RETRY)
    link.open(wait_s=None)
    deadline = time.monotonic() + 10
    while link.statistics().connect_failures < 3 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert link.statistics().connect_failures >= 3
    assert link.state is LinkState.CONNECTING
    assert "refused" in link.statistics().detail.lower()
    with SimulatedDevice(demo_scene(1, 6), "tcp", tcp_port=port, seed=1):
        link.open(wait_s=3.0)  # already running: waits for the device to identify itself
        assert link.state is LinkState.CONNECTED
        assert link.device_info.is_simulator
        link.close()


def test_back_off_schedule():
    policy = ReconnectPolicy(initial_s=0.05, factor=2.0, max_s=2.0)
    assert [policy.delay(k) for k in range(8)] == [0.05, 0.1, 0.2, 0.4, 0.8, 1.6, 2.0, 2.0]


def test_a_port_that_cannot_be_opened_is_a_clear_error(tmp_path):
    link = ReceiverLink(str(tmp_path / "ttyNothing"), reconnect=FAST_RETRY)
    with pytest.raises(PortUnavailableError, match="Cannot open the receiver port") as info:
        link.open(wait_s=0.2)
    assert "plugged in" in info.value.hint
    assert link.state is LinkState.CLOSED


class SilentServer:
    """A TCP peer that accepts and never answers, counting the frames it gets."""

    def __init__(self):
        self.listener = socket.socket()
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen(1)
        self.url = f"socket://127.0.0.1:{self.listener.getsockname()[1]}"
        self.frames = 0
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        connection, _ = self.listener.accept()
        parser = StreamParser()
        with connection:
            while data := connection.recv(4096):
                self.frames += len(parser.feed(data).messages)

    def close(self):
        self.listener.close()


def test_a_device_that_does_not_answer_times_out_and_the_silence_is_reported():
    server = SilentServer()
    link = ReceiverLink(server.url, silence_timeout_s=0.2)
    with pytest.raises(DeviceTimeoutError, match="no receiver answered"):
        link.open(wait_s=0.3)
    server.close()

    server = SilentServer()
    link = ReceiverLink(server.url, silence_timeout_s=0.2).open(wait_s=None)
    with pytest.raises(DeviceTimeoutError, match="did not acknowledge START_STREAMING"):
        link.start_streaming(timeout=0.1, retries=1)
    time.sleep(0.5)
    stats = link.statistics()
    link.close()
    server.close()
    assert stats.state is LinkState.SILENT
    assert stats.command_timeouts == 2
    # Identification on connect, the command twice, and pokes while silent (which repeat
    # the start, since the host asked for streaming).
    assert server.frames >= 1 + 2 + 2
    assert stats.gaps == ()  # still open; closed when data flows or the link closes


def test_refused_command_raises_with_the_devices_answer(pty_device):
    with ReceiverLink(pty_device.url) as link:
        # set_rate() refuses -5 itself; the raw command reaches the device, which refuses it.
        with pytest.raises(CommandRejectedError, match="bad argument") as info:
            link.command(p.SetRate(-5.0))
        assert info.value.ack.result == p.AckResult.BAD_ARGUMENT
        assert link.query_status().streaming is False


def test_consumer_too_slow_drops_counted_events_and_reports_the_interval():
    with SimulatedDevice(demo_scene(1, 8), "tcp", seed=3, speed=4.0) as device:
        link = ReceiverLink(device.url, queue_events=100).open()
        link.start_streaming()
        time.sleep(0.6)  # nobody reads: the queue fills after 100 events
        link.stop_streaming()
        # Blocks already on the wire are still dropped after the stop: wait until the count
        # settles (on a loaded machine that takes longer than a fixed pause).
        dropped, deadline = -1, time.monotonic() + 5
        while link.statistics().events_dropped != dropped and time.monotonic() < deadline:
            dropped = link.statistics().events_dropped
            time.sleep(0.2)
        items = link.drain()
        stats = link.statistics()
        first = [i for i in items if isinstance(i, EventBatch)]
        assert sum(len(i.events) for i in first) <= 100
        assert stats.events_dropped > 0
        assert stats.queue_high_water <= 100
        # Once there is room again, the next batch is preceded by the dropped interval.
        link.start_streaming()
        deadline = time.monotonic() + 2
        later = []
        while time.monotonic() < deadline and not any(isinstance(i, LinkGap) for i in later):
            item = link.get(timeout=0.1)
            if item is not None:
                later.append(item)
        link.close()
        gap = next(i for i in later if isinstance(i, LinkGap))
        # The gap names the events dropped in the interval it closes: all of them, unless a
        # loaded machine let the queue overflow once more before the reader caught up.
        counted = re.search(r"(\d+) events dropped", gap.reason)
        assert counted is not None, gap.reason
        assert 0 < int(counted.group(1)) <= link.statistics().events_dropped
        received = sum(len(i.events) for i in first + later if isinstance(i, EventBatch))
        assert received + link.statistics().events_dropped <= len(device.sent_events())


def test_loop_url_is_read_by_the_same_reader():
    link = ReceiverLink("loop://").open(wait_s=None)
    # loop:// returns what is written: the link's own identification request comes back.
    deadline = time.monotonic() + 2
    echoed = None
    while time.monotonic() < deadline and echoed is None:
        item = link.get(timeout=0.1)
        if isinstance(item, MessageReceived):
            echoed = item.message
    link.close()
    assert echoed == p.Command(p.MessageType.QUERY_INFO)


class PtyWithoutModemLines:
    """A pty has no modem lines (their ioctls fail); RFC 2217 asks for them: fixed values."""

    cts = dsr = cd = True
    ri = False

    def __init__(self, port):
        object.__setattr__(self, "_port", port)

    def __getattr__(self, name):
        return getattr(self._port, name)

    def __setattr__(self, name, value):
        if name not in ("rts", "dtr", "break_condition"):
            setattr(self._port, name, value)


class Rfc2217Server:
    """A minimal RFC 2217 port server (as pyserial's example) in front of a device's port."""

    def __init__(self, device_url):
        self.port = serial.serial_for_url(device_url, timeout=0.01)
        self.listener = socket.socket()
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen(1)
        self.url = f"rfc2217://127.0.0.1:{self.listener.getsockname()[1]}"
        self.running = True
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self):
        connection, _ = self.listener.accept()
        self.connection = connection
        manager = PortManager(PtyWithoutModemLines(self.port), self)
        threading.Thread(target=self._to_network, args=(manager,), daemon=True).start()
        with connection, contextlib.suppress(OSError):  # OSError: closed at the end
            while self.running and (data := connection.recv(4096)):
                self.port.write(b"".join(manager.filter(data)))

    def write(self, data):  # PortManager's connection
        self.connection.sendall(data)

    def _to_network(self, manager):
        with contextlib.suppress(OSError):  # SerialException is an OSError
            while self.running:
                data = self.port.read(self.port.in_waiting or 1)
                if data:
                    self.connection.sendall(b"".join(manager.escape(data)))

    def close(self):
        self.running = False
        self.listener.close()
        with contextlib.suppress(AttributeError, OSError):
            self.connection.shutdown(socket.SHUT_RDWR)
        time.sleep(0.05)
        self.port.close()


# pyserial 3.5's RFC 2217 client still calls Thread.setDaemon / setName.
@pytest.mark.filterwarnings("ignore:set(Daemon|Name)\\(\\) is deprecated:DeprecationWarning")
def test_rfc2217_url_through_a_port_server(pty_device):
    server = Rfc2217Server(pty_device.url)
    try:
        with ReceiverLink(server.url) as link:
            assert link.device_info.is_simulator
            link.start_streaming()
            item = None
            while not isinstance(item, EventBatch):
                item = link.get(timeout=3.0)
                assert item is not None
            assert len(item.events) > 0
            assert sum(link.statistics().parse_errors.values()) == 0
    finally:
        server.close()


# ---------------------------------------------------------------- discovery
def fake_port(device, vid=None, pid=None, serial_number=None, manufacturer=None, product=None):
    port = ListPortInfo(device, skip_link_detection=True)
    port.vid, port.pid, port.serial_number = vid, pid, serial_number
    port.manufacturer, port.product = manufacturer, product
    port.description = product or "n/a"
    return port


PORTS = [
    fake_port("/dev/ttyS0"),
    fake_port("/dev/ttyUSB1", 0x0403, 0x6001, "A9XK2L"),  # somebody's FTDI cable
    fake_port("/dev/ttyUSB0", 0x0403, 0x6014, "FCR004711"),
    fake_port("/dev/ttyACM0", 0x0483, 0x5740, "3276", "FieldCal", "FieldCal receiver"),
    fake_port("/dev/ttyACM1", 0x0483, 0x5740, "1234", "STMicroelectronics", "VCP"),
    fake_port("/dev/ttyACM2", 0x2341, 0x0043, "FCR000001"),  # an Arduino, whatever its serial
]


def test_receivers_are_recognised_by_usb_ids_and_serial_number():
    found = list_receivers(ports=PORTS)
    assert [(c.device, c.match) for c in found] == [
        ("/dev/ttyACM0", Match.RECEIVER),
        ("/dev/ttyUSB0", Match.RECEIVER),
        ("/dev/ttyACM1", Match.POSSIBLE),
        ("/dev/ttyUSB1", Match.POSSIBLE),
        ("/dev/ttyACM2", Match.OTHER),
        ("/dev/ttyS0", Match.OTHER),
    ]
    assert "FCR004711" in found[1].reason
    assert [c.device for c in list_receivers(ports=PORTS, include_other=False)] == [
        "/dev/ttyACM0",
        "/dev/ttyUSB0",
        "/dev/ttyACM1",
        "/dev/ttyUSB1",
    ]


def test_discovery_uses_list_ports_by_default(monkeypatch):
    monkeypatch.setattr("serial.tools.list_ports.comports", lambda: PORTS[2:3])
    assert [c.device for c in list_receivers()] == ["/dev/ttyUSB0"]
    assert classify(PORTS[2]).vid == 0x0403


def test_identify_asks_the_device(pty_device, tmp_path):
    info = identify(pty_device.url)
    assert info.serial_number == "SIM-0001"
    with pytest.raises(PortUnavailableError):
        identify(str(tmp_path / "ttyGone"), timeout_s=0.2)


# ---------------------------------------------------------------- the command
def test_simulate_device_command_prints_a_port_a_link_can_open():
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "app.cli",
            "simulate-device",
            "--tcp",
            "0",
            "--duration",
            "20",
            "--report-every",
            "0.2",
            "--transmitters",
            "2",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        url = None
        for line in process.stdout:
            if line.strip().startswith("port:"):
                url = line.split("port:")[1].strip()
                break
        assert url is not None
        assert url.startswith("socket://127.0.0.1:")
        with ReceiverLink(url) as link:
            assert link.device_info.is_simulator
            link.start_streaming()
            batch = None
            while not isinstance(batch, EventBatch):
                batch = link.get(timeout=2.0)
                assert batch is not None
            assert set(batch.events["transmitter"].tolist()) <= {0, 1}
    finally:
        process.terminate()
        out, _ = process.communicate(timeout=10)
    assert process.returncode == 0
    assert "device stopped" in out


def test_simulate_device_command_rejects_bad_scenes():
    result = subprocess.run(
        [sys.executable, "-m", "app.cli", "simulate-device", "--transmitters", "9"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert result.returncode == 2
    assert "--transmitters: 9 is outside 1 to 8" in result.stderr


def test_scene_posture_round_trip_via_python_api(pty_device):
    _, postures = seed000_nest_postures()
    moved_at = pty_device.set_posture(postures[1])
    assert moved_at <= pty_device.now_ticks()
    assert pty_device.posture_at(moved_at / 100e6 + 1e-6) is postures[1]
    assert isinstance(pty_device.posture_at(0.0), Pose)


def test_commands_from_several_threads_each_get_their_own_ack(pty_device):
    link = ReceiverLink(pty_device.url).open()
    link.start_streaming()
    results, errors = [], []

    def worker():
        try:
            for _ in range(15):
                results.append(link.query_status())
        except Exception as error:  # reported below, with the failing thread's error
            errors.append(error)

    threads = [threading.Thread(target=worker) for _ in range(3)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    stats = link.statistics()
    link.close()
    link.close()  # closing twice is harmless
    assert errors == []
    assert len(results) == 45
    assert all(isinstance(s, p.Status) for s in results)
    assert stats.commands_sent == 46
    assert stats.command_timeouts == 0
    assert not any(t.name == "fieldcal-link" and t.is_alive() for t in threading.enumerate())
    assert link.state is LinkState.CLOSED
    with pytest.raises(PortUnavailableError):
        link.query_info(timeout=0.05, retries=0)


class RecordingCapture:
    """Stands in for a PostureCapture: records what feed_capture gives it."""

    def __init__(self, wanted):
        self.wanted = wanted
        self.chunks = []
        self.gaps = []

    def add(self, events):
        self.chunks.append(events)

    def note_gap(self, start, end):
        self.gaps.append((start, end))

    @property
    def is_complete(self):
        return sum(map(len, self.chunks)) >= self.wanted


def test_feed_capture_passes_events_after_a_posture_change_and_gaps():
    _, postures = seed000_nest_postures()
    retry = ReconnectPolicy(initial_s=0.02, factor=2.0, max_s=0.2)
    with SimulatedDevice(demo_scene(1, 6), "tcp", seed=21, speed=2.0) as device:
        link = ReceiverLink(device.url, reconnect=retry).open()
        link.start_streaming()
        time.sleep(0.2)
        pose = postures[3]
        ack = link.set_posture(rotvec_from_matrix(pose.rotation), pose.translation)
        capture = RecordingCapture(wanted=600)
        timer = threading.Timer(0.3, device.pull_cable, args=(0.3,))
        timer.start()
        others = feed_capture(link, capture, timeout_s=10.0, since_ticks=ack.device_time)
        timer.join()
        link.close()
    events = np.concatenate(capture.chunks)
    assert capture.is_complete
    assert events["t0"].min() >= ack.device_time
    gaps = [o for o in others if isinstance(o, LinkGap)]
    assert capture.gaps == [(g.start, g.end) for g in gaps]
    assert len(gaps) == 1
    assert any(isinstance(o, StateChanged) for o in others)


def test_a_port_that_opens_but_fails_every_read_is_retried_with_back_off(monkeypatch):
    """No busy loop: the reconnections follow the back-off schedule."""
    opened = []

    class BrokenPort:
        in_waiting = 0

        def read(self, size):
            raise serial.SerialException("read failed: [Errno 5] Input/output error")

        def write(self, data):
            return len(data)

        def close(self):
            pass

    def fake_open(url, **kwargs):
        opened.append(time.monotonic())
        return BrokenPort()

    monkeypatch.setattr("serial.serial_for_url", fake_open)
    policy = ReconnectPolicy(initial_s=0.05, factor=2.0, max_s=0.4)
    link = ReceiverLink("/dev/ttyBroken", reconnect=policy).open(wait_s=None)
    time.sleep(1.2)
    stats = link.statistics()
    link.close()
    # 0.05 + 0.1 + 0.2 + 0.4 + 0.4 … ≥ 1.15 s for six opens: at most six, never hundreds.
    assert 2 <= len(opened) <= 7
    assert np.all(np.diff(opened) >= 0.04)
    assert stats.state is LinkState.DISCONNECTED
    assert "Input/output error" in stats.detail


# ---------------------------------------------------------------- issue 21: restarts, identity
def collect_until(link, predicate, timeout=8.0):
    """Items from the link until ``predicate(items)`` holds (or the time is up)."""
    items = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not predicate(items):
        item = link.get(timeout=0.05)
        if item is not None:
            items.append(item)
    return items


def test_a_device_restart_is_reported_before_the_new_boots_events_and_streaming_resumes():
    """Issue 21 finding 6: after a restart revolution numbers and times repeated, and
    nothing said so."""
    with SimulatedDevice(demo_scene(1, 6), "tcp", seed=4, speed=2.0) as device:
        link = ReceiverLink(device.url, reconnect=FAST_RETRY).open()
        assert link.device_info.boot_count == 1
        link.set_rate(25.0)
        link.start_streaming()
        before = collect_until(
            link, lambda items: sum(isinstance(i, EventBatch) for i in items) > 20
        )
        device.restart()
        after = collect_until(
            link,
            lambda items: (
                any(isinstance(i, DeviceRestarted) for i in items)
                and sum(isinstance(i, EventBatch) for i in items) > 20
            ),
        )
        stats = link.statistics()
        link.close()
    restart_at = next(k for k, i in enumerate(after) if isinstance(i, DeviceRestarted))
    restart = after[restart_at]
    assert restart.boot_count == 2
    assert "boot 1 → 2" in restart.detail
    old = np.concatenate(
        [i.events for i in before + after[:restart_at] if isinstance(i, EventBatch)]
    )
    new = np.concatenate([i.events for i in after[restart_at:] if isinstance(i, EventBatch)])
    # The new boot's clock and counters began again: its events repeat the old keys' range
    # (the first boot's stream may have been read from its revolution 0 too).
    assert new["revolution"].min() < old["revolution"].max()
    assert new["t0"].max() < old["t0"].max()
    # The link asked the restarted device again for the rate and the stream.
    assert new["revolution"].min() <= 2
    assert np.all(np.diff(np.unique(new["revolution"])) == 2)
    assert stats.device_restarts == 1
    assert stats.device_info.boot_count == 2


class StrangerOnThePort:
    """What gets a dead simulator's port: a program that reads and never answers (a shell on
    a reused /dev/pts/N), counting the bytes it receives."""

    def __init__(self, port):
        self.listener = socket.socket()
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(("127.0.0.1", port))
        self.listener.listen(8)
        self.listener.settimeout(0.05)
        self.received = bytearray()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        while not self.stop.is_set():
            try:
                connection, _ = self.listener.accept()
            except OSError:
                continue
            with connection:
                connection.settimeout(0.05)
                while not self.stop.is_set():
                    try:
                        data = connection.recv(4096)
                    except TimeoutError:
                        continue
                    except OSError:
                        break
                    if not data:
                        break
                    self.received += data

    def close(self):
        self.stop.set()
        self.thread.join()
        self.listener.close()


@pytest.mark.parametrize("successor", ["stranger", "another receiver"])
def test_a_reopened_port_counts_only_when_the_same_receiver_answers(successor):
    """Issue 21 finding 6: the link reopened a dead simulator's old port, sent an unrelated
    terminal protocol frames and called itself connected."""
    with SimulatedDevice(demo_scene(1, 6), "tcp", seed=2, speed=2.0) as device:
        url, port = device.url, device.endpoint.port
        link = ReceiverLink(url, reconnect=FAST_RETRY, identify_timeout_s=0.3).open()
        link.start_streaming()
        collect_until(link, lambda items: any(isinstance(i, EventBatch) for i in items))
    if successor == "stranger":
        other = StrangerOnThePort(port)
    else:
        other = SimulatedDevice(demo_scene(1, 6), "tcp", tcp_port=port, serial_number="SIM-0002")
        other.start()
    try:
        items = collect_until(link, lambda items: link.statistics().identity_failures >= 2)
        stats = link.statistics()
    finally:
        link.close()
        (other.close if successor == "stranger" else other.stop)()
    assert stats.identity_failures >= 2
    assert not any(isinstance(i, EventBatch) for i in items[1:])
    states = [i.state for i in items if isinstance(i, StateChanged)]
    assert LinkState.CONNECTED not in states[1:]
    assert stats.state is LinkState.DISCONNECTED
    if successor == "stranger":
        assert "did not answer as the receiver" in stats.detail
        # It only ever got the question "who are you?", never a command.
        frames = StreamParser().feed(bytes(other.received)).messages
        assert frames
        assert set(frames) == {p.Command(p.MessageType.QUERY_INFO)}
    else:
        assert "another device answers" in stats.detail
        assert "SIM-0002" in stats.detail


def test_the_same_receiver_on_the_reopened_port_is_confirmed_and_streams_again():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with SimulatedDevice(demo_scene(1, 6), "tcp", tcp_port=port, seed=2) as device:
        link = ReceiverLink(device.url, reconnect=FAST_RETRY, identify_timeout_s=0.5).open()
        link.start_streaming()
        collect_until(link, lambda items: any(isinstance(i, EventBatch) for i in items))
        device.pull_cable(0.3)
        items = collect_until(
            link,
            lambda items: (
                any(isinstance(i, LinkGap) for i in items)
                and any(isinstance(i, EventBatch) for i in items)
            ),
        )
        stats = link.statistics()
        link.close()
    states = [i.state for i in items if isinstance(i, StateChanged)]
    assert states[-1] is LinkState.CONNECTED
    assert stats.identity_failures == 0
    assert stats.device_restarts == 0
    assert "receiver confirmed" in stats.detail or stats.detail == "data flowing again"


def test_feed_capture_tells_the_capture_about_a_restart():
    class Capture(RecordingCapture):
        def __init__(self):
            super().__init__(wanted=10**9)
            self.restarts = []

        def note_restart(self, host_time):
            self.restarts.append((host_time, sum(map(len, self.chunks))))

    with SimulatedDevice(demo_scene(1, 6), "tcp", seed=8, speed=2.0) as device:
        link = ReceiverLink(device.url).open()
        link.start_streaming()
        threading.Timer(0.3, device.restart).start()
        capture = Capture()
        others = feed_capture(
            link,
            capture,
            timeout_s=10.0,
            until=lambda: bool(capture.restarts) and len(capture.chunks) > 40,
        )
        link.close()
    ((restart_time, events_before),) = capture.restarts
    assert any(isinstance(o, DeviceRestarted) for o in others)
    before = np.concatenate(capture.chunks)[:events_before]
    after = np.concatenate(capture.chunks)[events_before:]
    assert before["host_time"].max() <= restart_time <= after["host_time"].min()
    assert after["t0"].max() < before["t0"].max()


# ---------------------------------------------------------------- issue 21: arguments
RATE_VALUES = st.one_of(
    st.floats(),
    st.integers(-(2**70), 2**70),
    st.text(max_size=4),
    st.binary(max_size=4),
    st.booleans(),
    st.none(),
    st.lists(st.floats(0, 10), max_size=2),
)


def test_set_rate_and_set_posture_arguments_are_checked_at_the_boundary():
    """Issue 21 finding 8: set_rate(1e40) raised OverflowError, set_rate("10") and a short
    posture struct.error. Every value is either sent and acknowledged or refused with an
    InputError that names the argument."""
    from hypothesis import given, settings
    from hypothesis import strategies as hst

    from core.errors import InputError

    with SimulatedDevice(demo_scene(1, 6), "tcp", seed=1) as device:
        link = ReceiverLink(device.url).open()

        @settings(max_examples=150, deadline=None)
        @given(RATE_VALUES)
        def rate(value):
            plausible = (
                isinstance(value, int | float)
                and not isinstance(value, bool)
                and math.isfinite(value)
                and 0 <= value <= 10_000
            )
            if plausible:
                assert link.set_rate(value).ok
            else:
                with pytest.raises(InputError, match="report_hz"):
                    link.set_rate(value)

        @settings(max_examples=150, deadline=None)
        @given(
            hst.lists(hst.one_of(hst.floats(-4, 4), hst.text(max_size=2)), max_size=4),
            hst.lists(hst.floats(), max_size=4),
        )
        def posture(rotvec, translation):
            ok = (
                len(rotvec) == len(translation) == 3
                and all(isinstance(v, float) for v in rotvec)
                and all(np.isfinite(translation))
            )
            if ok:
                assert link.set_posture(rotvec, translation).ok
            else:
                with pytest.raises(InputError, match=r"rotation_vector|translation"):
                    link.set_posture(rotvec, translation)

        try:
            rate()
            posture()
            assert link.statistics().state is LinkState.CONNECTED
        finally:
            link.close()


@pytest.mark.parametrize(
    "url",
    [
        b"socket://127.0.0.1:7777",
        "",
        None,
        "socket://127.0.0.1:99999",
        "socket://127.0.0.1",
        "socket://:7777",
        "rfc2217://localhost:0",
        "socket://127.0.0.1:port",
    ],
)
def test_a_bad_port_address_is_refused_in_the_crews_words(url):
    """Issue 21 finding 8: a bytes URL killed the reader thread (then open() said "no
    answer"); socket://…:99999 and socket://127.0.0.1 gave pyserial's internal text."""
    link = ReceiverLink(url)
    with pytest.raises(PortUnavailableError, match=r"a text such as|host and a port number"):
        link.open(wait_s=0.5)
    assert link._thread is None  # refused before any reader thread started


def test_a_reader_that_fails_unexpectedly_says_so(monkeypatch):
    def broken(url, **kwargs):
        raise AttributeError("'bytes' object has no attribute 'lower'")

    monkeypatch.setattr("serial.serial_for_url", broken)
    link = ReceiverLink("/dev/ttyWhatever", reconnect=FAST_RETRY)
    with pytest.raises(PortUnavailableError, match="has no attribute 'lower'"):
        link.open(wait_s=0.3)

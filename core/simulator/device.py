"""A simulated receiver front end that speaks the protocol over a pty or a TCP port.

The scene — transmitters, the receiver array in a posture that commands can change, timing
jitter, dropouts, gross errors — is turned into sweep events by
:func:`core.scenes.seed000.simulate_sweep_events`, one revolution at a time as the simulated
clock passes each strobe, and sent as a real front end would: SWEEP_BLOCKs every 10 ms,
STATUS every second, an ACK for every command, a bounded output FIFO that drops (and says
so) when the host does not keep up. Optional faults: garbage bytes between frames and
corrupted frames.

It runs in its own thread: ``with SimulatedDevice(demo_scene()) as device: open(device.url)``.

Output is held until the host's first command after each (re)connection: a pty cannot tell
the simulator that the host opened it (there is no DTR), and bytes written before would be
flushed by the host's open — a USB CDC device likewise holds its FIFO until the host polls.
"""

from __future__ import annotations

import math
import select
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

import core.hardware.protocol as p
from core.capture.events import MISSING_TICK, SWEEP_EVENT_DTYPE
from core.errors import InputError
from core.geometry.rotations import matrix_from_rotvec
from core.hardware.parser import StreamParser
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import Transmitter, rot_z
from core.scenes.seed000 import (
    Pose,
    seed000_array,
    seed000_nest_postures,
    seed000_transmitter,
    simulate_sweep_events,
)
from core.simulator.pty_bridge import PtyEndpoint, TcpEndpoint

SIMULATOR_VERSION = "1.1"  # 1.1: DEVICE_INFO carries the boot counter; restart()


@dataclass(frozen=True)
class Limit:
    """The accepted range of one simulator setting, shown in ``simulate-device --help``."""

    low: float
    high: float
    unit: str = ""
    why: str = ""

    def check(self, value, name: str) -> float:
        """``value`` as a float, or an InputError that names ``name`` and the range."""
        try:
            number = math.nan if isinstance(value, bool | str | bytes) else float(value)
        except (TypeError, ValueError):
            number = math.nan
        if not self.low <= number <= self.high:  # NaN fails too
            raise InputError(
                f"{name} must lie between {self.text()}; got {value!r}.",
                self.why or None,
            )
        return number

    def text(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.low:g} and {self.high:g}{unit}"


#: What the simulator accepts. Outside these it would not look like a real day (and
#: beyond some it cannot run: a period must fit the wire's 2³¹-tick offsets, a speed-up
#: must leave the thread time to listen for commands).
LIMITS = {
    "transmitters": Limit(1, 8, "", "The front end tells 8 transmitters apart."),
    "receivers": Limit(3, 16, "", "The demo array has 3 to 16 receivers."),
    "rate_hz": Limit(1.0, 200.0, "Hz", "wMPS/iGPS heads turn at about 30 to 60 Hz."),
    # Heads of a demo scene turn up to 2.1 % faster than its rate, so that they drift apart.
    "period_s": Limit(1 / 250, 1.0, "s", "wMPS/iGPS heads turn at about 30 to 60 Hz."),
    "tick_hz": Limit(1e6, 1e9, "Hz", "Front-end clocks run at 10 to 100 MHz."),
    "timing_jitter_s": Limit(0.0, 1e-4, "s", "003 Table 1 gives 10 ns."),
    "probability": Limit(0.0, 1.0),
    "speed": Limit(0.01, 100.0, "× real time", "Tests run the clock a few times faster."),
    "tcp_port": Limit(0, 65535, "", "0 picks a free port."),
    "block_interval_s": Limit(1e-3, 1.0, "s", "Real front ends send a block every 10 ms."),
    "status_interval_s": Limit(0.05, 60.0, "s", "Real front ends send STATUS every second."),
}

#: Revolutions one head may simulate per step of the device loop: the loop returns to
#: commands, stop requests and the line at least this often however far behind it is.
_MAX_REVOLUTIONS_PER_STEP = 25


@dataclass(frozen=True)
class SimulatedTransmitter:
    model: Transmitter
    transmitter_id: int = 0
    world_from_tx: Pose = field(default_factory=lambda: Pose(np.eye(3), np.zeros(3)))
    period_s: float = 0.02  # 50 Hz head
    drift_ppm_per_s: float = 0.0


@dataclass(frozen=True)
class SimulatedScene:
    """What the simulated receiver sees. ``world`` is transmitter 0's frame in the demo."""

    transmitters: tuple[SimulatedTransmitter, ...]
    array: ReceiverArray
    world_from_array: Pose
    receiver_ids: tuple[int, ...] = ()
    timing_jitter_s: float = 10e-9  # 003 Table 1
    dropout: float = 0.0
    gross_error_rate: float = 0.0
    gross_error_s: float = 2e-6
    blocked: dict | None = None  # receiver index → (from_s, to_s) of simulated time

    def __post_init__(self) -> None:
        if not self.receiver_ids:
            object.__setattr__(self, "receiver_ids", tuple(range(len(self.array))))
        if len(self.receiver_ids) != len(self.array):
            raise InputError("One receiver ID is needed per receiver of the array.")
        ids = [t.transmitter_id for t in self.transmitters]
        if not ids or len(set(ids)) != len(ids):
            raise InputError("The scene needs transmitters with distinct IDs.")

    def receivers_in(self, transmitter: SimulatedTransmitter, world_from_array: Pose):
        """Receiver positions (N, 3) in a transmitter's frame for an array posture."""
        world = world_from_array.apply(self.array.positions)
        return transmitter.world_from_tx.inverse().apply(world)

    def sweep_events(
        self,
        transmitter: SimulatedTransmitter,
        rng: np.random.Generator,
        *,
        revolutions: int,
        tick_hz: float,
        world_from_array: Pose | None = None,
        **timing,
    ) -> np.ndarray:
        """One transmitter's sweep events over ``revolutions`` consecutive revolutions, with
        the scene's receivers, timing noise, dropouts, blocking and gross errors, the array
        at ``world_from_array`` (the scene's posture by default). ``timing`` passes
        :func:`~core.scenes.seed000.simulate_sweep_events`' ``start_s``,
        ``first_revolution``, ``first_strobe_s`` and ``period_s`` (the transmitter's own by
        default) on: what the simulated device streams, and what benchmarks and tests
        generate for the same scene."""
        posture = self.world_from_array if world_from_array is None else world_from_array
        return simulate_sweep_events(
            transmitter.model,
            self.receivers_in(transmitter, posture),
            rng,
            revolutions=revolutions,
            tick_hz=tick_hz,
            transmitter_id=transmitter.transmitter_id,
            receiver_ids=np.asarray(self.receiver_ids),
            timing_jitter_s=self.timing_jitter_s,
            dropout=self.dropout,
            blocked=self.blocked,
            gross_error_rate=self.gross_error_rate,
            gross_error_s=self.gross_error_s,
            **{"period_s": transmitter.period_s, **timing},
        )


# Receivers added to the seed-000 array (000 Table 2) when a scene asks for more than six:
# spread over the same 1 m tall volume so the geometry stays well conditioned.
_EXTRA_RECEIVERS = (
    (150.0, 200.0, -600.0),
    (-250.0, 120.0, -300.0),
    (300.0, -250.0, -850.0),
    (-320.0, -60.0, -640.0),
    (90.0, 310.0, -420.0),
    (-150.0, 260.0, -880.0),
    (260.0, 120.0, -250.0),
    (-60.0, -330.0, -560.0),
    (350.0, 280.0, -700.0),
    (-340.0, 300.0, -500.0),
)


def demo_array(receivers: int = 6) -> ReceiverArray:
    """The seed-000 array (000 Table 2), cut to ``receivers`` or extended up to 16."""
    base = seed000_array()
    if not 3 <= receivers <= len(base) + len(_EXTRA_RECEIVERS):
        raise InputError(f"The demo array has 3 to 16 receivers, not {receivers}.")
    positions = np.vstack([base.positions, _EXTRA_RECEIVERS])[:receivers]
    names = (*base.names, *(f"P{k}" for k in range(6, 16)))[:receivers]
    return ReceiverArray(positions, names)


def demo_scene(
    transmitters: int = 1,
    receivers: int = 6,
    *,
    posture: int = 0,
    rate_hz: float = 50.0,
    timing_jitter_s: float = 10e-9,
    dropout: float = 0.0,
    gross_error_rate: float = 0.0,
) -> SimulatedScene:
    """The seed-000 setup: transmitter 0 is 000 Table 1, the array sits on the nest point
    9.7 m away in a Table 3 posture; further transmitters (same internal parameters) stand
    on a circle around the nest point at the same distance, heads at slightly different
    rates so their sweeps do not stay in step."""
    if not 1 <= transmitters <= 8:
        raise InputError(f"The demo scene has 1 to 8 transmitters, not {transmitters}.")
    rate_hz = LIMITS["rate_hz"].check(rate_hz, "rate_hz")
    timing_jitter_s = LIMITS["timing_jitter_s"].check(timing_jitter_s, "timing_jitter_s")
    dropout = LIMITS["probability"].check(dropout, "dropout")
    gross_error_rate = LIMITS["probability"].check(gross_error_rate, "gross_error_rate")
    nest, postures = seed000_nest_postures()
    model = seed000_transmitter()
    towards_tx0 = -nest
    placed = []
    for k in range(transmitters):
        turn = rot_z(2 * np.pi * k / transmitters)
        position = nest + turn @ towards_tx0
        placed.append(
            SimulatedTransmitter(
                model,
                transmitter_id=k,
                world_from_tx=Pose(turn, position),
                period_s=1.0 / (rate_hz * (1.0 + 0.003 * k)),
            )
        )
    return SimulatedScene(
        tuple(placed),
        demo_array(receivers),
        postures[posture],
        timing_jitter_s=timing_jitter_s,
        dropout=dropout,
        gross_error_rate=gross_error_rate,
    )


@dataclass
class _Head:
    """Where one transmitter's head is: revolution ``revolution`` starts at ``start_s``."""

    spec: SimulatedTransmitter
    revolution: int
    start_s: float
    detected_strobe_s: np.ndarray  # (N,) each receiver's detection of that strobe, NaN unseen
    receivers_seen: int = 0


@dataclass(frozen=True)
class DeviceStatistics:
    events_generated: int
    events_sent: int  # completely handed to the line
    events_dropped: int  # lost in the FIFO (host too slow or not connected)
    frames_corrupted: int
    garbage_bytes: int
    commands: int
    host_attached: bool
    plugged: bool


class SimulatedDevice:
    """A front end on a pty (``endpoint="pty"``) or ``socket://127.0.0.1`` (``"tcp"``).

    Args:
        scene: what the receivers see (:func:`demo_scene`).
        endpoint: "pty", "tcp", or an endpoint object from :mod:`core.simulator.pty_bridge`.
        seed: seeds the scene's noise; faults draw from a separate stream, so switching
            them on does not change the events.
        speed: simulated seconds per real second (tests run the clock faster).
        garbage_rate: probability that random bytes precede a block.
        corrupt_rate: probability that a block has one bit flipped on the way.
        fifo_bytes: the output FIFO; beyond it blocks are dropped and counted.
        keep_log: keep every event sent, dropped or corrupted, for tests to compare with
            (about 60 bytes per event: switch it off for long runs, as the CLI does).
        boot_count: the front end's boot counter at start (DEVICE_INFO, protocol 1.1);
            :meth:`restart` adds one.
    """

    def __init__(
        self,
        scene: SimulatedScene,
        endpoint="pty",
        *,
        tcp_port: int = 0,
        seed: int = 0,
        tick_hz: float = 100e6,
        block_interval_s: float = 0.01,
        status_interval_s: float = 1.0,
        speed: float = 1.0,
        garbage_rate: float = 0.0,
        corrupt_rate: float = 0.0,
        fifo_bytes: int = 64 * 1024,
        serial_number: str = "SIM-0001",
        keep_log: bool = True,
        start_s: float = 1.0,
        boot_count: int = 1,
    ):
        """One attribute per piece of the front end's state, which is why this is long;
        the settings are checked by :func:`_checked_settings`."""
        if not (speed > 0 and tick_hz > 0 and block_interval_s > 0):
            raise InputError("speed, tick_hz and block_interval_s must be positive.")
        checked = _checked_settings(
            scene,
            speed=speed,
            tick_hz=tick_hz,
            block_interval_s=block_interval_s,
            status_interval_s=status_interval_s,
            garbage_rate=garbage_rate,
            corrupt_rate=corrupt_rate,
        )
        if endpoint == "pty":
            endpoint = PtyEndpoint()
        elif endpoint == "tcp":
            endpoint = TcpEndpoint(int(LIMITS["tcp_port"].check(tcp_port, "tcp_port")))
        self.endpoint = endpoint
        self.scene = scene
        self.tick_hz = checked["tick_hz"]
        self.block_interval_s = checked["block_interval_s"]
        self.status_interval_s = checked["status_interval_s"]
        self.speed = checked["speed"]
        self.garbage_rate = checked["garbage_rate"]
        self.corrupt_rate = checked["corrupt_rate"]
        self.fifo_bytes = fifo_bytes
        self.keep_log = keep_log
        self.info = p.DeviceInfo(
            model="FieldCal simulated receiver",
            firmware=f"sim-{SIMULATOR_VERSION}",
            serial_number=serial_number,
            tick_hz=self.tick_hz,
            channels=max(16, len(scene.array)),
            max_transmitters=8,
            capabilities=p.CAPABILITY_SIMULATOR | p.CAPABILITY_SET_POSTURE,
            boot_count=int(boot_count),
        )
        scene_rng, fault_rng = np.random.default_rng(seed).spawn(2)
        self._rng = scene_rng
        self._faults = fault_rng
        self._start_s = start_s
        n = len(scene.array)
        self._id_order = np.argsort(np.asarray(scene.receiver_ids))
        self._sorted_ids = np.asarray(scene.receiver_ids)[self._id_order]
        self._heads = [_Head(t, 0, start_s, np.full(n, np.nan)) for t in scene.transmitters]
        self._postures: list[tuple[float, Pose]] = [(-math.inf, scene.world_from_array)]
        self._lock = threading.RLock()
        self._parser = StreamParser()
        self._streaming = False
        self._report_hz = 0.0
        self._sequence = 0
        self._out = bytearray()
        self._in_flight: deque = deque()  # (end offset in the output stream, events | None)
        self._written = 0  # bytes handed to the line since boot
        self._queued = 0  # bytes put in the FIFO since boot
        self._pending: list[np.ndarray] = []
        self._host_attached = False
        self._attached_connection = -1
        self._silent = False  # the line is dead behind an open port (go_silent)
        self._overflowed = False
        self._events_generated = 0
        self._events_sent = 0
        self._events_dropped = 0
        self._frames_corrupted = 0
        self._garbage_bytes = 0
        self._commands = 0
        self._log_sent: list[np.ndarray] = []
        self._log_dropped: list[np.ndarray] = []
        self._log_corrupted: list[np.ndarray] = []
        self._next_block_s = start_s
        self._next_status_s = start_s
        self._replug_at: float | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.failure: BaseException | None = None  # why the device loop stopped, if it did
        self._t_boot = time.monotonic()
        self._queue_message(self.info)  # the hello, held until a host attaches

    # ------------------------------------------------------------------ lifecycle
    @property
    def url(self) -> str:
        return self.endpoint.url

    def start(self) -> SimulatedDevice:
        if self._thread is None:
            self._t_boot = time.monotonic()
            self._thread = threading.Thread(target=self._run, name="fieldcal-sim", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self.endpoint.close()

    def __enter__(self) -> SimulatedDevice:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ Python API
    def now_s(self) -> float:
        """The simulated clock, seconds since power-on plus ``start_s``."""
        return self._start_s + (time.monotonic() - self._t_boot) * self.speed

    def now_ticks(self) -> int:
        return round(self.now_s() * self.tick_hz)

    def set_posture(self, world_from_array: Pose) -> int:
        """Move the array now; returns the device time (ticks) from which events see it."""
        with self._lock:
            now = self.now_s()
            self._postures.append((now, world_from_array))
            return round(now * self.tick_hz)

    def posture_at(self, t_s: float) -> Pose:
        with self._lock:
            return next(pose for since, pose in reversed(self._postures) if since <= t_s)

    def unplug(self) -> None:
        """Pull the cable: the port disappears; the device runs on, its FIFO fills."""
        with self._lock:
            self._replug_at = None
            self.endpoint.unplug()
            self._host_attached = False

    def plug(self) -> None:
        with self._lock:
            self._replug_at = None
            self.endpoint.plug()

    def go_silent(self) -> None:
        """The line goes dead behind a port that stays open (an RS-422 cable pulled behind
        a USB adapter, a front end that hangs): no byte reaches the host and what the host
        sends is lost; the device runs on, its FIFO fills. :meth:`speak_again` ends it."""
        with self._lock:
            self._silent = True

    def speak_again(self) -> None:
        with self._lock:
            self._silent = False

    def pull_cable(self, seconds: float) -> None:
        """Unplug now and plug back in after ``seconds`` of real time (non-blocking)."""
        with self._lock:
            self.unplug()
            self._replug_at = time.monotonic() + seconds

    def restart(self) -> None:
        """Power-cycle the front end on the same line: its clock starts again at
        ``start_s``, every head's revolution counter at 0 and its frame numbering at 0; it
        stops streaming, forgets the report rate, empties its FIFO, counts one more boot
        and sends its hello. The scene and the array's posture stay as they are."""
        with self._lock:
            self.info = replace(self.info, boot_count=(self.info.boot_count or 0) + 1)
            self._t_boot = time.monotonic()
            n = len(self.scene.array)
            self._heads = [
                _Head(t, 0, self._start_s, np.full(n, np.nan)) for t in self.scene.transmitters
            ]
            posture = self.posture_at(math.inf)
            self._postures = [(-math.inf, posture)]
            self._streaming = False
            self._report_hz = 0.0
            self._sequence = 0
            self._out.clear()
            self._in_flight.clear()
            self._written = self._queued = 0
            self._pending.clear()
            self._parser = StreamParser()
            self._next_block_s = self._next_status_s = self._start_s
            self._queue_message(self.info)

    @property
    def boot_count(self) -> int:
        return self.info.boot_count

    def statistics(self) -> DeviceStatistics:
        with self._lock:
            return DeviceStatistics(
                self._events_generated,
                self._events_sent,
                self._events_dropped,
                self._frames_corrupted,
                self._garbage_bytes,
                self._commands,
                self._host_attached,
                self.endpoint.plugged,
            )

    def sent_events(self) -> np.ndarray:
        """Every event completely handed to the line (host_time: simulated time of hand-off)."""
        with self._lock:
            return _concatenate(self._log_sent)

    def dropped_events(self) -> np.ndarray:
        with self._lock:
            return _concatenate(self._log_dropped)

    def corrupted_events(self) -> np.ndarray:
        with self._lock:
            return _concatenate(self._log_corrupted)

    # ------------------------------------------------------------------ the loop
    @property
    def running(self) -> bool:
        """True while the device loop runs (False after stop() or a failure)."""
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        try:
            self._loop()
        except Exception as error:  # kept for the owner to report (see ``running``)
            self.failure = error

    def _loop(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                self._step()
                until_block = (self._next_block_s - self.now_s()) / self.speed
                line_full = bool(self._out) and self._host_attached and not self._silent
            wait_s = 0.001 if line_full else min(max(until_block, 0.0), 0.005)
            fd = self.endpoint.fileno()
            if fd is None or line_full:
                self._stop.wait(wait_s)
                continue
            try:  # wake up at once when a command arrives
                select.select([fd], [], [], wait_s)
            except (OSError, ValueError):  # unplugged under our feet
                self._stop.wait(0.001)

    def _step(self) -> None:
        if self._replug_at is not None and time.monotonic() >= self._replug_at:
            self.plug()
        endpoint = self.endpoint
        endpoint.poll()
        if endpoint.connections != self._attached_connection:
            self._host_attached = False
        now = self.now_s()
        self._advance_heads(now)
        data = endpoint.read()
        if data and not self._silent:  # a dead line loses what the host sends
            result = self._parser.feed(data)
            if result.messages:
                self._host_attached = True
                self._attached_connection = endpoint.connections
            for message, sequence in zip(result.messages, result.sequences, strict=True):
                self._handle(message, sequence, now)
        if now >= self._next_block_s:
            self._emit_block()
            self._next_block_s = now + self.block_interval_s
        if now >= self._next_status_s:
            if self._host_attached:
                self._queue_message(self._status(now))
            self._next_status_s = now + self.status_interval_s
        self._write()

    def _advance_heads(self, now: float) -> None:
        scene = self.scene
        for head in self._heads:
            spec = head.spec
            for _ in range(_MAX_REVOLUTIONS_PER_STEP):
                elapsed = head.start_s - self._start_s
                period = spec.period_s * (1.0 + spec.drift_ppm_per_s * 1e-6 * elapsed)
                if head.start_s + period > now:
                    break
                events = scene.sweep_events(
                    spec,
                    self._rng,
                    revolutions=1,
                    tick_hz=self.tick_hz,
                    world_from_array=self.posture_at(head.start_s),
                    period_s=period,
                    start_s=head.start_s,
                    first_revolution=head.revolution,
                    first_strobe_s=head.detected_strobe_s,
                )
                index = self._id_order[np.searchsorted(self._sorted_ids, events["receiver"])]
                head.detected_strobe_s = np.full(len(scene.array), np.nan)
                head.detected_strobe_s[index] = events["t0_next"] / self.tick_hz
                missing = (events["t1"] == MISSING_TICK) & (events["t2"] == MISSING_TICK)
                head.receivers_seen = int(np.count_nonzero(~missing))
                self._events_generated += len(events)
                if self._streaming and head.revolution % self._divider(period) == 0:
                    self._pending.append(events)
                head.revolution += 1
                head.start_s += period

    def _divider(self, period_s: float) -> int:
        if self._report_hz <= 0:
            return 1
        return max(1, math.ceil(1.0 / (period_s * self._report_hz)))

    # ------------------------------------------------------------------ commands
    def _handle(self, message, sequence: int, now: float) -> None:
        self._commands += 1
        result, text = p.AckResult.OK, ""
        match message:
            case p.Command(type=p.MessageType.QUERY_INFO):
                info = replace(self.info, streaming=self._streaming, report_hz=self._report_hz)
                self._queue_message(info)
            case p.Command(type=p.MessageType.QUERY_STATUS):
                self._queue_message(self._status(now))
            case p.Command(type=p.MessageType.START_STREAMING):
                self._streaming = True
            case p.Command(type=p.MessageType.STOP_STREAMING):
                self._emit_block()  # what completed before the command still goes out
                self._streaming = False
            case p.SetRate(report_hz=rate):
                if math.isfinite(rate) and rate >= 0:
                    self._report_hz = float(rate)
                else:
                    result, text = p.AckResult.BAD_ARGUMENT, "report_hz must be 0 or positive"
            case p.SetPosture(rotation_vector=rotvec, translation=translation):
                if all(math.isfinite(v) for v in (*rotvec, *translation)):
                    pose = Pose(matrix_from_rotvec(np.array(rotvec)), np.array(translation))
                    self._postures.append((now, pose))
                else:
                    result, text = p.AckResult.BAD_ARGUMENT, "the posture must be finite"
            case p.UnknownMessage(type=kind):
                result, text = p.AckResult.UNKNOWN_COMMAND, f"unknown command 0x{kind:02X}"
            case _:  # a device → host message sent to the device
                result, text = p.AckResult.UNKNOWN_COMMAND, "not a command"
        kind = message.type if isinstance(message, p.Command | p.UnknownMessage) else None
        if kind is None:
            kind = p.encode_payload(message)[0]
        ack = p.Ack(sequence, int(kind), result, round(now * self.tick_hz), text)
        self._queue_message(ack)

    def _status(self, now: float) -> p.Status:
        rows = tuple(
            p.TransmitterStatus(
                h.spec.transmitter_id, round(h.spec.period_s * self.tick_hz), h.receivers_seen
            )
            for h in self._heads
        )
        return p.Status(
            round(now * self.tick_hz),
            self._streaming,
            self._events_sent,
            self._events_dropped,
            self._report_hz,
            rows,
        )

    # ------------------------------------------------------------------ output
    def _queue_message(self, message) -> None:
        # Control frames bypass the FIFO limit: they are few and the host waits for them.
        frame = p.encode_message(message, self._sequence)
        self._sequence = (self._sequence + 1) % p.SEQUENCE_MODULUS
        self._enqueue(frame, None)

    def _enqueue(self, frame: bytes, events: np.ndarray | None) -> None:
        self._out += frame
        self._queued += len(frame)
        self._in_flight.append((self._queued, events))

    def _emit_block(self) -> None:
        if not self._pending:
            return
        events = np.concatenate(self._pending)
        self._pending.clear()
        for start in range(0, len(events), p.MAX_RECORDS_PER_BLOCK):
            chunk = events[start : start + p.MAX_RECORDS_PER_BLOCK]
            frame, _ = p.encode_sweep_blocks(chunk, self._sequence)
            if len(self._out) + len(frame) > self.fifo_bytes:
                self._events_dropped += len(chunk)
                self._log(self._log_dropped, chunk)
                self._overflowed = True
                continue  # dropped before framing: the sequence number is not used
            self._sequence = (self._sequence + 1) % p.SEQUENCE_MODULUS
            if self._overflowed:
                self._overflowed = False
                self._queue_message(
                    p.DeviceErrorMessage(
                        p.DeviceErrorCode.FIFO_OVERFLOW,
                        p.Severity.WARNING,
                        f"output FIFO overflowed; {self._events_dropped} events dropped so far",
                    )
                )
            if self.garbage_rate and self._faults.random() < self.garbage_rate:
                junk = self._faults.integers(0, 256, self._faults.integers(1, 65), np.uint8)
                self._garbage_bytes += len(junk)
                self._enqueue(junk.tobytes(), None)
            if self.corrupt_rate and self._faults.random() < self.corrupt_rate:
                damaged = bytearray(frame)
                bit = int(self._faults.integers(0, len(frame) * 8))
                damaged[bit // 8] ^= 1 << (bit % 8)
                frame = bytes(damaged)
                self._frames_corrupted += 1
                self._log(self._log_corrupted, chunk)
                self._enqueue(frame, None)
                continue
            self._enqueue(frame, chunk)

    def _write(self) -> None:
        if not (self._out and self._host_attached) or self._silent:
            return
        written = self.endpoint.write(self._out)
        if not written:
            return
        del self._out[:written]
        self._written += written
        now = self.now_s()
        while self._in_flight and self._in_flight[0][0] <= self._written:
            _, events = self._in_flight.popleft()
            if events is not None:
                self._events_sent += len(events)
                if self.keep_log:
                    sent = events.copy()
                    sent["host_time"] = now
                    self._log_sent.append(sent)

    def _log(self, log: list, events: np.ndarray) -> None:
        if self.keep_log:
            log.append(events.copy())


def _checked_settings(scene: SimulatedScene, **settings) -> dict:
    """The device's settings as floats, each within its :data:`LIMITS` (InputError naming
    the setting otherwise), and the scene's heads and jitter within theirs."""
    limit_of = {"garbage_rate": "probability", "corrupt_rate": "probability"}
    checked = {
        name: LIMITS[limit_of.get(name, name)].check(value, name)
        for name, value in settings.items()
    }
    for spec in scene.transmitters:
        LIMITS["period_s"].check(spec.period_s, f"transmitter {spec.transmitter_id}'s period")
    LIMITS["timing_jitter_s"].check(scene.timing_jitter_s, "timing_jitter_s")
    return checked


def _concatenate(parts: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(parts) if parts else np.zeros(0, SWEEP_EVENT_DTYPE)

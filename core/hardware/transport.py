"""The serial link to a receiver: a reader thread, a bounded queue, statistics, reconnects.

:class:`ReceiverLink` opens any pyserial URL (``/dev/ttyACM0``, ``COM3``,
``socket://127.0.0.1:7777``, ``rfc2217://…``, ``loop://``) with ``serial_for_url`` and
reads it in a thread of its own. What it reads goes, in order, into a queue the caller
drains with :meth:`ReceiverLink.get` — :class:`EventBatch` (sweep events as one
``SWEEP_EVENT_DTYPE`` array), :class:`MessageReceived`, :class:`StateChanged` and
:class:`LinkGap`. Commands (:meth:`ReceiverLink.command` and its wrappers) may be sent from
any thread; each waits for the device's ACK.

When the port vanishes (cable pulled) or goes silent, the link says so at once
(:class:`StateChanged`), retries with exponential back-off, restores what the host had
asked for (streaming, report rate) when the port is back, and when data flows again puts a
:class:`LinkGap` (host times) in the queue before the first new events — so a capture
keeps everything received and knows where the hole is.

Back-pressure: the queue is bounded in *events*. The reader never blocks on a slow
consumer (the serial port would overflow, invisibly); it drops the newest batch instead,
counts the events, and reports the dropped interval as a :class:`LinkGap` once the queue
has room. :meth:`ReceiverLink.statistics` is a cheap snapshot for a GUI to poll.
"""

from __future__ import annotations

import contextlib
import enum
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from urllib.parse import urlsplit

import numpy as np
import serial

import core.hardware.protocol as p
from core.errors import InputError
from core.hardware.errors import CommandRejectedError, DeviceTimeoutError, PortUnavailableError
from core.hardware.parser import StreamParser

#: Highest report rate the host asks for, Hz: far above any head (wMPS heads turn at 30–60
#: Hz); SET_RATE only ever decimates.
MAX_REPORT_HZ = 10_000.0

#: URL schemes whose address must be ``HOST:PORT``.
_NETWORK_SCHEMES = ("socket", "rfc2217")


class LinkState(enum.Enum):
    CONNECTING = "connecting"  # opening the port for the first time
    CONNECTED = "connected"  # port open, data flowing
    SILENT = "silent"  # port open, but nothing received for silence_timeout_s
    DISCONNECTED = "disconnected"  # port gone; retrying with back-off
    CLOSED = "closed"


@dataclass(frozen=True)
class EventBatch:
    events: np.ndarray  # SWEEP_EVENT_DTYPE
    host_time: float


@dataclass(frozen=True)
class MessageReceived:
    message: object  # a core.hardware.protocol message
    host_time: float


@dataclass(frozen=True)
class StateChanged:
    state: LinkState
    detail: str
    host_time: float


@dataclass(frozen=True)
class LinkGap:
    """No events were received between these host times (``time.time()`` seconds)."""

    start: float
    end: float
    reason: str


@dataclass(frozen=True)
class DeviceRestarted:
    """The receiver restarted (its boot counter changed, or its frame numbering began
    again): its clock and revolution counters start over, so events before and after this
    item must never be averaged together. Queued before the first events of the new boot."""

    host_time: float
    detail: str
    boot_count: int | None = None


@dataclass(frozen=True)
class ReconnectPolicy:
    """Exponential back-off between attempts to reopen a port.

    No random jitter: one host retries one port, so there is no crowd of clients to
    spread out, and a deterministic schedule is easier to reason about in the field.
    """

    initial_s: float = 0.05
    factor: float = 2.0
    max_s: float = 2.0

    def delay(self, attempt: int) -> float:
        return min(self.max_s, self.initial_s * self.factor**attempt)


@dataclass(frozen=True)
class LinkStatistics:
    url: str
    state: LinkState
    detail: str  # why the state is what it is (the last error, for people)
    connects: int  # successful opens of the port
    reconnects: int  # opens after a loss
    connect_failures: int
    bytes_received: int
    frames: int
    events: int
    events_per_s: float  # over the last rate window
    channel_rates: dict  # (transmitter, receiver) → events per second, same window
    parse_errors: dict  # rejection reason → count (core.hardware.parser)
    bytes_skipped: int
    frames_lost: int  # gaps in the device's frame numbering
    queue_events: int  # events waiting in the queue now
    queue_high_water: int
    events_dropped: int  # dropped here because the consumer was too slow
    device_events_dropped: int  # the device's own FIFO overflows (from its STATUS)
    gaps: tuple  # every LinkGap so far
    seconds_since_data: float
    commands_sent: int
    command_timeouts: int
    device_info: p.DeviceInfo | None = None
    device_restarts: int = 0  # restarts seen (boot counter or frame numbering)
    identity_failures: int = 0  # reopened ports on which the same receiver did not answer
    last_status: p.Status | None = None


@dataclass
class _Waiter:
    event: threading.Event = field(default_factory=threading.Event)
    ack: p.Ack | None = None
    error: Exception | None = None


class ReceiverLink:
    """A receiver on a serial port, read in a background thread. Thread-safe.

    Args:
        url: anything ``serial.serial_for_url`` opens.
        baudrate: ignored by USB CDC and sockets; see docs/receiver-protocol.md for sizing.
        queue_events: capacity of the queue, in events (default: 100 s of 4 × 8 × 50 Hz).
        reconnect: back-off between attempts to reopen the port.
        read_timeout: how long one read waits; bounds shutdown time and latency when idle.
        silence_timeout_s: no byte for this long (the device sends STATUS every second)
            means the line is dead even though the port is open (an RS-422 cable pulled
            behind a USB adapter): the link reports SILENT and pokes the device.
        identify_timeout_s: after reopening a lost port, how long the device has to
            answer QUERY_INFO as the receiver it was (model and serial number) before the
            port is closed again. Until it has, nothing read from the port is passed on and
            no command but QUERY_INFO is written: a pty number can be reused by an
            unrelated terminal, a COM port by another device.
        rate_window_s: window of the events-per-second statistics.
        clock: host clock for ``host_time`` stamps (UNIX seconds).
    """

    def __init__(
        self,
        url: str,
        *,
        baudrate: int = 921_600,
        queue_events: int = 160_000,
        reconnect: ReconnectPolicy = ReconnectPolicy(),
        read_timeout: float = 0.05,
        silence_timeout_s: float = 3.0,
        identify_timeout_s: float = 1.0,
        rate_window_s: float = 2.0,
        clock=time.time,
        serial_options: dict | None = None,
    ):
        self.url = url
        self.baudrate = baudrate
        self.queue_capacity = queue_events
        self.reconnect_policy = reconnect
        self.read_timeout = read_timeout
        self.silence_timeout_s = silence_timeout_s
        self.identify_timeout_s = identify_timeout_s
        self.rate_window_s = rate_window_s
        self._clock = clock
        self._serial_options = dict(serial_options or {})
        self._parser = StreamParser()
        self._port = None
        self._socket_like = False
        self._state = LinkState.CONNECTING
        self._detail = ""
        self._lock = threading.Lock()  # statistics, state, waiters
        self._write_lock = threading.Lock()
        self._queue: deque = deque()
        self._queue_events = 0
        self._queue_high_water = 0
        self._not_empty = threading.Condition(threading.Lock())
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._waiters: dict[int, _Waiter] = {}
        self._sequence = 0
        self._want_streaming = False
        self._want_rate: float | None = None
        self._device_info: p.DeviceInfo | None = None
        self._info_event = threading.Event()
        self._connected = threading.Event()
        self._last_status: p.Status | None = None
        self._connects = 0
        self._reconnects = 0
        self._connect_failures = 0
        self._commands_sent = 0
        self._command_timeouts = 0
        self._events_dropped = 0
        self._gaps: list[LinkGap] = []
        self._gap_start: float | None = None  # the link has been down since
        self._gap_reason = ""
        self._overflow: list | None = None  # [start, end, events] dropped for the consumer
        self._last_rx = self._clock()
        self._rates: deque = deque()  # (host_time, channel keys, counts)
        # A reopened port is on probation until the same receiver answers: the deadline,
        # and what was read meanwhile (held back, passed on only if it is that receiver).
        self._identify_deadline: float | None = None
        self._held: list = []
        self._identity_failures = 0
        self._refused = False
        self._device_restarts = 0
        self._sequence_restarts_seen = 0

    # ------------------------------------------------------------------ lifecycle
    def open(self, *, wait_s: float | None = 3.0) -> ReceiverLink:
        """Start the reader thread; with ``wait_s``, wait until the device has identified
        itself (DEVICE_INFO) and raise if it does not within that time."""
        if self._thread is None:
            _check_url(self.url)
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="fieldcal-link", daemon=True)
            self._thread.start()
        if wait_s is not None and not self._info_event.wait(wait_s):
            detail = self._detail
            self.close()
            if self._connects == 0:
                raise PortUnavailableError(
                    f"Cannot open the receiver port {self.url}: {detail or 'no answer'}.",
                    "Check that the receiver is plugged in and that no other program has the "
                    "port open; pick the port again from the list.",
                )
            raise DeviceTimeoutError(
                f"The port {self.url} opened, but no receiver answered within {wait_s:g} s.",
                "Check that the receiver is switched on and that the baud rate matches.",
            )
        return self

    def close(self) -> None:
        self._stop.set()
        port = self._port
        if port is not None:
            with contextlib.suppress(Exception):
                port.cancel_read()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._close_port()
        now = self._clock()
        with self._lock:
            if self._gap_start is not None:
                self._record_gap(LinkGap(self._gap_start, now, self._gap_reason))
                self._gap_start = None
            self._set_state(LinkState.CLOSED, "closed by the host", now)
            for waiter in self._waiters.values():
                waiter.error = PortUnavailableError("The receiver link was closed.")
                waiter.event.set()
            self._waiters.clear()

    def __enter__(self) -> ReceiverLink:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ consumer side
    def get(self, timeout: float | None = None):
        """The next item (EventBatch, MessageReceived, StateChanged, LinkGap), or None."""
        with self._not_empty:
            if not self._queue and not self._not_empty.wait_for(
                lambda: self._queue, timeout=timeout
            ):
                return None
            item = self._queue.popleft()
            if isinstance(item, EventBatch):
                self._queue_events -= len(item.events)
            return item

    def drain(self) -> list:
        """Everything queued now, without waiting."""
        with self._not_empty:
            items = list(self._queue)
            self._queue.clear()
            self._queue_events = 0
            return items

    @property
    def device_info(self) -> p.DeviceInfo | None:
        return self._device_info

    @property
    def state(self) -> LinkState:
        return self._state

    # ------------------------------------------------------------------ commands
    def command(self, message, *, timeout: float = 1.0, retries: int = 2) -> p.Ack:
        """Send a command and wait for its ACK; repeat on timeout (commands are idempotent).

        Raises PortUnavailableError (port gone), DeviceTimeoutError (no ACK), or
        CommandRejectedError (the device refused it; ``error.ack`` has the answer).
        """
        mtype, payload = p.encode_payload(message)
        for _ in range(retries + 1):
            waiter = _Waiter()
            self._connected.wait(timeout)  # a port being (re)opened gets a moment
            with self._write_lock:
                port = self._port
                if port is None:
                    raise PortUnavailableError(
                        f"The receiver port {self.url} is not connected ({self._detail}).",
                        "Reconnect the receiver; the link retries by itself.",
                    )
                sequence = self._sequence
                self._sequence = (self._sequence + 1) % p.SEQUENCE_MODULUS
                with self._lock:
                    self._waiters[sequence] = waiter
                    self._commands_sent += 1
                try:
                    port.write(p.encode_frame(mtype, payload, sequence))
                except (serial.SerialException, OSError) as error:
                    with self._lock:
                        self._waiters.pop(sequence, None)
                    raise PortUnavailableError(
                        f"Writing to the receiver port failed: {error}.",
                        "Check the cable; the link reconnects by itself when it is back.",
                    ) from error
            if waiter.event.wait(timeout):
                if waiter.error is not None:
                    raise waiter.error
                ack = waiter.ack
                if not ack.ok:
                    raise CommandRejectedError(
                        f"The receiver refused {p.MessageType(mtype).name}: "
                        f"{ack.result.name.lower().replace('_', ' ')}"
                        + (f" ({ack.message})" if ack.message else "")
                        + ".",
                        "Check the command's arguments and the receiver's firmware version.",
                        ack=ack,
                    )
                return ack
            with self._lock:
                self._waiters.pop(sequence, None)
                self._command_timeouts += 1
        raise DeviceTimeoutError(
            f"The receiver did not acknowledge {p.MessageType(mtype).name} "
            f"({retries + 1} attempts, {timeout:g} s each).",
            "Check that the receiver is switched on and the cable is sound.",
        )

    def query_info(self, **kwargs) -> p.DeviceInfo:
        self.command(p.Command(p.MessageType.QUERY_INFO), **kwargs)
        return self._device_info  # the device sends DEVICE_INFO before the ACK

    def query_status(self, **kwargs) -> p.Status:
        self.command(p.Command(p.MessageType.QUERY_STATUS), **kwargs)
        return self._last_status

    def start_streaming(self, **kwargs) -> p.Ack:
        self._want_streaming = True
        return self.command(p.Command(p.MessageType.START_STREAMING), **kwargs)

    def stop_streaming(self, **kwargs) -> p.Ack:
        self._want_streaming = False
        return self.command(p.Command(p.MessageType.STOP_STREAMING), **kwargs)

    def set_rate(self, report_hz: float, **kwargs) -> p.Ack:
        """Report at most ``report_hz`` revolutions per second per transmitter (0: all)."""
        rate = _real(report_hz, "report_hz")
        if not 0.0 <= rate <= MAX_REPORT_HZ:
            raise InputError(
                f"report_hz must lie between 0 and {MAX_REPORT_HZ:g} Hz; got {report_hz!r}.",
                "0 reports every revolution; a positive rate decimates by whole revolutions.",
            )
        ack = self.command(p.SetRate(rate), **kwargs)
        self._want_rate = rate
        return ack

    def set_posture(self, rotation_vector, translation, **kwargs) -> p.Ack:
        """Simulator only: move the simulated array (world_from_array, rad and mm)."""
        rotvec = _vector3(rotation_vector, "rotation_vector")
        shift = _vector3(translation, "translation")
        return self.command(p.SetPosture(rotvec, shift), **kwargs)

    # ------------------------------------------------------------------ statistics
    def statistics(self) -> LinkStatistics:
        now = self._clock()
        parsed = self._parser.statistics()
        with self._lock:
            while self._rates and self._rates[0][0] < now - self.rate_window_s:
                self._rates.popleft()
            channel_rates: dict = {}
            total = 0
            if self._rates:
                keys = np.concatenate([k for _, k, _ in self._rates])
                counts = np.concatenate([c for _, _, c in self._rates])
                unique, index = np.unique(keys, return_inverse=True)
                sums = np.bincount(index, weights=counts)
                total = float(sums.sum())
                for key, count in zip(unique.tolist(), sums.tolist(), strict=True):
                    channel_rates[(key >> 16, key & 0xFFFF)] = count / self.rate_window_s
            status = self._last_status
            return LinkStatistics(
                url=self.url,
                state=self._state,
                detail=self._detail,
                connects=self._connects,
                reconnects=self._reconnects,
                connect_failures=self._connect_failures,
                bytes_received=parsed.bytes_received,
                frames=parsed.frames,
                events=parsed.events,
                events_per_s=total / self.rate_window_s,
                channel_rates=channel_rates,
                parse_errors=parsed.rejections,
                bytes_skipped=parsed.bytes_skipped,
                frames_lost=parsed.frames_lost,
                queue_events=self._queue_events,
                queue_high_water=self._queue_high_water,
                events_dropped=self._events_dropped,
                device_events_dropped=status.events_dropped if status else 0,
                gaps=tuple(self._gaps),
                seconds_since_data=now - self._last_rx,
                commands_sent=self._commands_sent,
                command_timeouts=self._command_timeouts,
                device_info=self._device_info,
                last_status=status,
                device_restarts=self._device_restarts,
                identity_failures=self._identity_failures,
            )

    # ------------------------------------------------------------------ reader thread
    def _run(self) -> None:
        try:
            self._read_until_stopped()
        except Exception as error:  # a bug must not leave a link that looks alive
            self._close_port()
            with self._lock:
                self._set_state(
                    LinkState.DISCONNECTED, f"the link's reader stopped: {error!r}", self._clock()
                )
            raise

    def _read_until_stopped(self) -> None:
        attempt = 0
        while not self._stop.is_set():
            if self._port is None:
                if not self._connect():
                    self._stop.wait(self.reconnect_policy.delay(attempt))
                    attempt += 1
                continue
            try:
                data = self._read(self._port)
            except (serial.SerialException, OSError) as error:
                if self._stop.is_set():
                    break
                self._lost(f"the port went away ({error})")
                # Back off here too: a port that opens but fails every read must not spin.
                self._stop.wait(self.reconnect_policy.delay(attempt))
                attempt += 1
                continue
            now = self._clock()
            if data:
                if self._identify_deadline is None:
                    attempt = 0  # only data from the known receiver proves the connection good
                self._received(data, now)
            elif self._identify_deadline is None and now - self._last_rx > self.silence_timeout_s:
                self._silent(now)
            if self._identify_deadline is not None and now > self._identify_deadline:
                self._refuse_port(
                    f"the reopened port {self.url} did not answer as the receiver "
                    f"{self._identity_text(self._device_info)} within "
                    f"{self.identify_timeout_s:g} s"
                )
            if self._port is None and self._refused:  # back off before the next reopen
                self._refused = False
                self._stop.wait(self.reconnect_policy.delay(attempt))
                attempt += 1

    def _connect(self) -> bool:
        try:
            port = serial.serial_for_url(
                self.url,
                baudrate=self.baudrate,
                timeout=self.read_timeout,
                **self._serial_options,
            )
        except Exception as error:  # pyserial raises many types for a bad URL or port
            with self._lock:
                self._connect_failures += 1
                state = LinkState.CONNECTING if self._connects == 0 else LinkState.DISCONNECTED
                self._set_state(state, str(error), self._clock())
            return False
        self._socket_like = type(port).__module__.endswith("protocol_socket")
        now = self._clock()
        with self._write_lock:
            self._port = port
        with self._lock:
            if self._connects:
                self._reconnects += 1
            self._connects += 1
            self._last_rx = now
            if self._device_info is None:
                self._set_state(LinkState.CONNECTED, f"port {self.url} open", now)
            else:  # a reopened port: the same receiver must answer before anything counts
                self._identify_deadline = now + self.identify_timeout_s
                self._held = []
                self._detail = f"port {self.url} reopened; checking which device answers"
        if self._identify_deadline is None:
            self._connected.set()
            self._restore(port)
        else:
            self._write_frames(port, [p.Command(p.MessageType.QUERY_INFO)])
        return True

    @staticmethod
    def _identity_text(info: p.DeviceInfo | None) -> str:
        return "?" if info is None else f"{info.model!r}, serial number {info.serial_number!r}"

    def _refuse_port(self, reason: str) -> None:
        """Close a reopened port on which the known receiver did not answer; retry later."""
        self._identify_deadline = None
        self._held = []
        self._refused = True
        self._close_port()
        self._parser.reset()
        with self._lock:
            self._identity_failures += 1
            self._set_state(LinkState.DISCONNECTED, reason, self._clock())

    def _confirm_identity(self, info: p.DeviceInfo, now: float) -> bool:
        """A DEVICE_INFO arrived on a reopened port: is it the receiver we had?"""
        known = self._device_info
        if (info.model, info.serial_number) != (known.model, known.serial_number):
            self._refuse_port(
                f"another device answers on {self.url} ({self._identity_text(info)}; the "
                f"receiver was {self._identity_text(known)}): pick its port again"
            )
            return False
        self._identify_deadline = None
        self._connected.set()
        with self._lock:
            self._set_state(LinkState.CONNECTED, f"port {self.url} open, receiver confirmed", now)
        self._restore(self._port, query=False)
        return True

    def _restore(self, port, *, query: bool = True) -> None:
        """Identify the device and re-apply what the host asked for; ACKs are not awaited
        here (the reader thread is the one that would receive them)."""
        frames = [p.Command(p.MessageType.QUERY_INFO)] if query else []
        if self._want_rate is not None:
            frames.append(p.SetRate(self._want_rate))
        if self._want_streaming:
            frames.append(p.Command(p.MessageType.START_STREAMING))
        self._write_frames(port, frames)

    def _write_frames(self, port, frames) -> None:
        if port is None:
            return
        with self._write_lock:
            try:
                for message in frames:
                    port.write(p.encode_message(message, self._sequence))
                    self._sequence = (self._sequence + 1) % p.SEQUENCE_MODULUS
            except (serial.SerialException, OSError):
                pass  # the next read fails too and reports the loss

    def _read(self, port) -> bytes:
        if self._socket_like:
            # pyserial's socket:// in_waiting only says "readable" (0 or 1), so wait for one
            # byte, then take whatever else has arrived without waiting.
            port.timeout = self.read_timeout
            first = port.read(1)
            if not first:
                return first
            port.timeout = 0
            return first + port.read(1 << 16)
        data = port.read(port.in_waiting or 1)
        if data:
            waiting = port.in_waiting
            if waiting:
                data += port.read(waiting)
        return data

    def _close_port(self) -> None:
        self._connected.clear()
        with self._write_lock:
            port, self._port = self._port, None
        if port is not None:
            with contextlib.suppress(Exception):
                port.close()

    def _lost(self, reason: str) -> None:
        self._close_port()
        now = self._clock()
        # A frame cut by the loss is counted as truncated; complete frames queued behind
        # its start still count, received when the last bytes were.
        rescued = self._parser.reset(self._last_rx)
        if rescued:
            self._deliver(rescued, self._last_rx)
        with self._lock:
            if self._gap_start is None:
                self._gap_start = self._last_rx
                self._gap_reason = reason
            self._set_state(LinkState.DISCONNECTED, reason, now)
            for waiter in self._waiters.values():
                waiter.error = PortUnavailableError(
                    f"The receiver port went away while waiting for an answer: {reason}.",
                    "Reconnect the receiver; the link retries by itself.",
                )
                waiter.event.set()
            self._waiters.clear()

    def _silent(self, now: float) -> None:
        with self._lock:
            if self._state is not LinkState.SILENT:
                self._gap_start = self._last_rx if self._gap_start is None else self._gap_start
                self._gap_reason = f"no data for more than {self.silence_timeout_s:g} s"
                self._set_state(LinkState.SILENT, self._gap_reason, now)
            self._last_rx = now  # poke again one silence period later (back-off by period)
        self._restore(self._port)

    def _received(self, data: bytes, now: float) -> None:
        result = self._parser.feed(data, host_time=now)
        if self._identify_deadline is not None:
            self._last_rx = now
            self._held.append(result)
            info = next((m for m in result.messages if isinstance(m, p.DeviceInfo)), None)
            if info is None or not self._confirm_identity(info, now):
                return
            held, self._held = self._held, []
            for each in held:
                self._pass_on(each, now)
            return
        self._pass_on(result, now)

    def _pass_on(self, result, now: float) -> None:
        with self._lock:
            self._last_rx = now
            if self._state is not LinkState.CONNECTED:
                self._set_state(LinkState.CONNECTED, "data flowing again", now)
            if result and self._gap_start is not None:
                self._record_gap(LinkGap(self._gap_start, now, self._gap_reason))
                self._gap_start = None
        self._deliver(result, now)

    def _deliver(self, result, now: float) -> None:
        """Queue what one parse yielded, in order, and act on restarts it shows."""
        restarts = self._parser.sequence_restarts
        numbering_restarted = restarts != self._sequence_restarts_seen
        self._sequence_restarts_seen = restarts
        # Events first: an ACK then guarantees that everything the device sent before it is
        # already in the queue (the parser returns one chunk's events together).
        if len(result.events):
            self._put_events(result.events, now)
        info = next((m for m in result.messages if isinstance(m, p.DeviceInfo)), None)
        if numbering_restarted and info is None:
            if self._device_info is not None and self._device_info.boot_count is not None:
                # The boot counter decides: ask for it (a lost hello, or a duplicate frame).
                self._write_frames(self._port, [p.Command(p.MessageType.QUERY_INFO)])
            elif self._device_info is not None:
                self._restarted(now, "the receiver's frame numbering began again", None)
        for message in result.messages:
            self._dispatch(message, now, numbering_restarted)

    def _restarted(self, now: float, detail: str, boot_count: int | None) -> None:
        """Report a restart, then ask the receiver again for what the host had asked for
        (a restarted front end is not streaming)."""
        with self._lock:
            self._device_restarts += 1
        self._put(DeviceRestarted(now, detail, boot_count))
        self._restore(self._port, query=False)

    def _dispatch(self, message, now: float, numbering_restarted: bool = False) -> None:
        if isinstance(message, p.DeviceInfo):
            known = self._device_info
            if known is not None:
                if known.boot_count is not None and message.boot_count is not None:
                    if message.boot_count != known.boot_count:
                        self._restarted(
                            now,
                            f"the receiver restarted (boot {known.boot_count} → "
                            f"{message.boot_count})",
                            message.boot_count,
                        )
                elif numbering_restarted:
                    self._restarted(now, "the receiver's frame numbering began again", None)
            self._device_info = message
            self._info_event.set()
        elif isinstance(message, p.Status):
            self._last_status = message
        elif isinstance(message, p.Ack):
            with self._lock:
                waiter = self._waiters.pop(message.command_sequence, None)
            if waiter is not None:
                waiter.ack = message
                waiter.event.set()
        self._put(MessageReceived(message, now))

    def _put_events(self, events: np.ndarray, now: float) -> None:
        keys = (events["transmitter"].astype(np.int64) << 16) | events["receiver"]
        unique, counts = np.unique(keys, return_counts=True)
        with self._lock:
            self._rates.append((now, unique, counts))
            while self._rates[0][0] < now - self.rate_window_s:  # bounded without polling
                self._rates.popleft()
        with self._not_empty:
            if self._queue_events + len(events) > self.queue_capacity:
                self._events_dropped += len(events)
                if self._overflow is None:
                    self._overflow = [now, now, 0]
                self._overflow[1] = now
                self._overflow[2] += len(events)
                return
            if self._overflow is not None:
                start, end, count = self._overflow
                self._overflow = None
                gap = LinkGap(start, end, f"{count} events dropped: the consumer was too slow")
                self._gaps.append(gap)  # a list append is atomic; statistics() copies it
                self._queue.append(gap)
            self._queue.append(EventBatch(events, now))
            self._queue_events += len(events)
            self._queue_high_water = max(self._queue_high_water, self._queue_events)
            self._not_empty.notify_all()

    def _put(self, item) -> None:
        # Lock order: self._lock may be held here, never the other way round.
        with self._not_empty:
            self._queue.append(item)
            self._not_empty.notify_all()

    def _record_gap(self, gap: LinkGap) -> None:
        # Called with self._lock held.
        self._gaps.append(gap)
        self._put(gap)

    def _set_state(self, state: LinkState, detail: str, now: float) -> None:
        # Called with self._lock held.
        changed = state is not self._state
        self._state = state
        self._detail = detail
        if changed:
            self._put(StateChanged(state, detail, now))


def _check_url(url) -> None:
    """Refuse, in the crew's words, a port address pyserial would refuse in its own."""
    if not isinstance(url, str) or not url.strip():
        raise PortUnavailableError(
            f"The receiver port must be a text such as COM3, /dev/ttyACM0 or "
            f"socket://127.0.0.1:7777; got {url!r}.",
            "Pick the port from the list of receivers.",
        )
    scheme = url.split("://", 1)[0].lower() if "://" in url else ""
    if scheme not in _NETWORK_SCHEMES:
        return
    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        port = -1
    else:
        if port is None:
            port = 0
    if not parts.hostname or not 1 <= port <= 65535:
        raise PortUnavailableError(
            f"The receiver address {url} needs a host and a port number from 1 to 65535, "
            f"as in {scheme}://127.0.0.1:7777.",
            "Copy the address the simulator or the network adapter prints.",
        )


def _real(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise InputError(f"{name} must be a number; got {value!r}.")
    number = float(value)
    if not math.isfinite(number):
        raise InputError(f"{name} must be finite; got {value!r}.")
    return number


def _vector3(values, name: str) -> tuple[float, float, float]:
    try:
        items = list(values)
    except TypeError:
        items = None
    if items is None or len(items) != 3:
        raise InputError(f"{name} must be three numbers; got {values!r}.")
    return tuple(_real(v, f"{name}[{k}]") for k, v in enumerate(items))


def feed_capture(
    link: ReceiverLink,
    capture,
    *,
    timeout_s: float,
    since_ticks: int | None = None,
    until=None,
) -> list:
    """Move what the link receives into a posture capture until it is complete.

    ``capture`` is a :class:`core.capture.PostureCapture` (anything with ``add``,
    ``note_gap``, ``note_restart`` and ``is_complete``): events go to ``add``, gaps to
    ``note_gap``, device restarts to ``note_restart`` (the capture then never averages
    events from before and after the restart together). Events
    whose strobe is before ``since_ticks`` (e.g. an ACK's ``device_time`` after the array
    was moved) belong to the previous posture and are left out. Stops when ``until()``
    (default: ``capture.is_complete``) is true or after ``timeout_s``; returns the other
    items (messages, state changes, gaps) in order. ``until()`` is checked once the queue
    is empty after events were added: after each batch while the capture keeps up, after
    each run of waiting batches when it does not, so that it can never fall behind.
    """
    done = until or (lambda: capture.is_complete)
    others = []
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        item = link.get(timeout=min(left, 0.1))
        added = False
        while item is not None:  # this item, then whatever else is already waiting, in order
            added |= _feed_one(item, capture, since_ticks, others)
            item = link.get(timeout=0) if time.monotonic() < deadline else None
        if added and done():
            break
    return others


def _feed_one(item, capture, since_ticks, others: list) -> bool:
    """Give one queue item to the capture; True when events were added."""
    if isinstance(item, EventBatch):
        events = item.events
        if since_ticks is not None:
            events = events[events["t0"] >= since_ticks]
        if len(events):
            capture.add(events)
            return True
    elif isinstance(item, LinkGap):
        capture.note_gap(item.start, item.end)
        others.append(item)
    elif isinstance(item, DeviceRestarted):
        capture.note_restart(item.host_time)
        others.append(item)
    else:
        others.append(item)
    return False

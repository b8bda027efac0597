"""The receiver link protocol, version 1: framing, checksums and messages.

This module is the executable form of ``docs/receiver-protocol.md``; where the two disagree,
the document is wrong and a test says so. It only *builds* and *decodes* bytes; finding
frames in a byte stream that may be cut anywhere or contain garbage is
:mod:`core.hardware.parser`'s job.

Frame (all integers little-endian)::

    offset  size  field
    0       2     sync                A5 5A
    2       1     protocol version    1
    3       1     message type        MessageType
    4       2     sequence number     u16, per direction, +1 per frame, wraps
    6       2     payload length      u16, at most MAX_PAYLOAD
    8       2     header check        CRC-16/XMODEM of bytes 0–7
    10      n     payload
    10 + n  4     frame check         CRC-32/ISO-HDLC of bytes 0 .. 9 + n

The header has its own check so that a corrupted length is recognised at once, instead of
making the receiver wait for up to 2 KiB of following bytes before the frame check fails.
"""

from __future__ import annotations

import enum
import math
import struct
import zlib
from binascii import crc_hqx
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import as_strided

from core.capture.events import (
    FLAG_PLANE1_MISSING,
    FLAG_PLANE2_MISSING,
    MISSING_TICK,
    SWEEP_EVENT_DTYPE,
)
from core.errors import InputError

PROTOCOL_VERSION = 1  # the major version, in every frame header
PROTOCOL_MINOR = 1  # in DEVICE_INFO; a minor version only adds types and trailing fields
#: The first minor version whose DEVICE_INFO carries the boot counter.
BOOT_COUNT_MINOR = 1

SYNC = b"\xa5\x5a"
HEADER = struct.Struct("<2sBBHH")  # sync, version, type, sequence, length
HEADER_SIZE = HEADER.size + 2  # + header check
TRAILER_SIZE = 4
FRAME_OVERHEAD = HEADER_SIZE + TRAILER_SIZE
MAX_PAYLOAD = 2048
SEQUENCE_MODULUS = 1 << 16


def crc16(data) -> int:
    """CRC-16/XMODEM (poly 0x1021, init 0, not reflected); check value 0x31C3."""
    return crc_hqx(data, 0)


def crc32(data) -> int:
    """CRC-32/ISO-HDLC, as zlib and Ethernet compute it; check value 0xCBF43926."""
    return zlib.crc32(data)


class MessageType(enum.IntEnum):
    # device → host
    DEVICE_INFO = 0x01
    STATUS = 0x02
    DEVICE_ERROR = 0x03
    ACK = 0x04
    SWEEP_BLOCK = 0x10
    # host → device
    QUERY_INFO = 0x81
    QUERY_STATUS = 0x82
    START_STREAMING = 0x83
    STOP_STREAMING = 0x84
    SET_RATE = 0x85
    SIM_SET_POSTURE = 0xC0  # the simulator only; a real front end answers UNSUPPORTED


class AckResult(enum.IntEnum):
    OK = 0
    UNKNOWN_COMMAND = 1
    BAD_ARGUMENT = 2
    UNSUPPORTED = 3
    BUSY = 4


class Severity(enum.IntEnum):
    INFO = 0
    WARNING = 1
    ERROR = 2


class DeviceErrorCode(enum.IntEnum):
    FIFO_OVERFLOW = 1  # events were produced faster than the link carried them
    OPTICAL_SATURATION = 2
    TRANSMITTER_LOST = 3  # no strobe from a transmitter for more than 0.5 s
    COMMAND_REJECTED = 4  # a host frame failed its checks


#: Capability bits of DeviceInfo.capabilities.
CAPABILITY_SIMULATOR = 1 << 0
CAPABILITY_SET_POSTURE = 1 << 1


class ProtocolError(InputError):
    """Values that the protocol cannot carry (e.g. a string over 255 bytes)."""


# ---------------------------------------------------------------------------- messages
@dataclass(frozen=True)
class DeviceInfo:
    """Hello / device information: what the front end is and how it counts time.

    ``boot_count`` (protocol 1.1) counts the front end's power-ons and restarts; a host that
    sees it change knows that the device's clock, revolution counters and frame numbers
    started again. None from a 1.0 front end, which does not send it.
    """

    model: str
    firmware: str
    serial_number: str
    tick_hz: float
    channels: int  # receiver (photodiode) inputs
    max_transmitters: int
    streaming: bool = False
    report_hz: float = 0.0  # 0: every revolution is reported
    capabilities: int = 0
    protocol_major: int = PROTOCOL_VERSION
    protocol_minor: int = PROTOCOL_MINOR
    boot_count: int | None = None

    @property
    def is_simulator(self) -> bool:
        return bool(self.capabilities & CAPABILITY_SIMULATOR)


@dataclass(frozen=True)
class TransmitterStatus:
    transmitter: int
    period_ticks: int  # 0 when the head's period is not known
    receivers_seen: int


@dataclass(frozen=True)
class Status:
    """Periodic heartbeat (1 Hz while the link is up) and the answer to QUERY_STATUS."""

    device_time: int  # ticks
    streaming: bool
    events_sent: int  # since power-on, wraps at 2³²
    events_dropped: int  # lost in the front end's FIFO since power-on, wraps at 2³²
    report_hz: float
    transmitters: tuple[TransmitterStatus, ...] = ()


@dataclass(frozen=True)
class DeviceErrorMessage:
    code: int
    severity: Severity
    message: str


@dataclass(frozen=True)
class Ack:
    """The answer to every host command, sent after any data the command produced."""

    command_sequence: int
    command_type: int
    result: AckResult
    device_time: int  # ticks at which the command took effect
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.result == AckResult.OK


@dataclass(frozen=True)
class Command:
    """A host command without arguments (QUERY_INFO, QUERY_STATUS, START/STOP_STREAMING)."""

    type: MessageType


@dataclass(frozen=True)
class SetRate:
    """Report at most ``report_hz`` revolutions per second per transmitter (0: all)."""

    report_hz: float


@dataclass(frozen=True)
class SetPosture:
    """Simulator only: place the array at ``world_from_array`` = (rotation vector, mm)."""

    rotation_vector: tuple[float, float, float]
    translation: tuple[float, float, float]


@dataclass(frozen=True)
class UnknownMessage:
    """An intact frame of a type this version does not know (a newer minor version)."""

    type: int


Message = DeviceInfo | Status | DeviceErrorMessage | Ack | Command | SetRate | SetPosture


# ---------------------------------------------------------------------------- framing
def encode_frame(message_type: int, payload: bytes, sequence: int) -> bytes:
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f"A payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}.")
    head = HEADER.pack(
        SYNC, PROTOCOL_VERSION, message_type, sequence % SEQUENCE_MODULUS, len(payload)
    )
    head += crc16(head).to_bytes(2, "little")
    body = head + payload
    return body + crc32(body).to_bytes(4, "little")


def _pack_string(text: str) -> bytes:
    raw = text.encode("utf-8")
    if len(raw) > 255:
        raise ProtocolError(f"A protocol string is limited to 255 bytes; got {len(raw)}.")
    return bytes([len(raw)]) + raw


def _unpack_string(payload: bytes, offset: int) -> tuple[str, int]:
    length = payload[offset]
    end = offset + 1 + length
    if end > len(payload):
        raise ValueError("string runs past the payload")
    return payload[offset + 1 : end].decode("utf-8"), end


_INFO = struct.Struct("<BBdHBBBf")
_STATUS = struct.Struct("<qBIIfB")
_TX_STATUS = struct.Struct("<BIB")
_ERROR = struct.Struct("<HB")
_ACK = struct.Struct("<HBBq")
_RATE = struct.Struct("<f")
_POSTURE = struct.Struct("<6d")
_BOOT_COUNT = struct.Struct("<I")


def encode_payload(message: Message) -> tuple[int, bytes]:
    """(type, payload) of a message other than sweep events.

    Raises :class:`ProtocolError` for a value its field cannot carry (a text where a
    number belongs, a rate beyond the f32 range, a posture of other than 3 + 3 numbers);
    NaN and negative values are carried, for the device to refuse.
    """
    try:
        return _encode_payload(message)
    except (struct.error, OverflowError, TypeError) as error:
        if isinstance(message, SetRate):
            what = f"SET_RATE report_hz={message.report_hz!r}"
        elif isinstance(message, SetPosture):
            what = (
                f"SIM_SET_POSTURE rotation_vector={message.rotation_vector!r}, "
                f"translation={message.translation!r}"
            )
        else:
            what = type(message).__name__
        raise ProtocolError(
            f"{what} cannot be sent: {error}.",
            "Rates are one number in Hz; a posture is three rotation-vector components (rad) "
            "and three translations (mm).",
        ) from None


def _encode_payload(message: Message) -> tuple[int, bytes]:
    match message:
        case DeviceInfo():
            head = _INFO.pack(
                message.protocol_major,
                message.protocol_minor,
                message.tick_hz,
                message.channels,
                message.max_transmitters,
                message.capabilities,
                int(message.streaming),
                message.report_hz,
            )
            tail = b"".join(
                _pack_string(s) for s in (message.model, message.firmware, message.serial_number)
            )
            if message.boot_count is not None:  # protocol 1.1: appended after the strings
                tail += _BOOT_COUNT.pack(message.boot_count % 2**32)
            return MessageType.DEVICE_INFO, head + tail
        case Status():
            head = _STATUS.pack(
                message.device_time,
                int(message.streaming),
                message.events_sent % 2**32,
                message.events_dropped % 2**32,
                message.report_hz,
                len(message.transmitters),
            )
            rows = b"".join(
                _TX_STATUS.pack(t.transmitter, t.period_ticks, t.receivers_seen)
                for t in message.transmitters
            )
            return MessageType.STATUS, head + rows
        case DeviceErrorMessage():
            payload = _ERROR.pack(message.code, message.severity) + _pack_string(message.message)
            return MessageType.DEVICE_ERROR, payload
        case Ack():
            payload = _ACK.pack(
                message.command_sequence,
                message.command_type,
                message.result,
                message.device_time,
            ) + _pack_string(message.message)
            return MessageType.ACK, payload
        case Command():
            return message.type, b""
        case SetRate():
            if isinstance(message.report_hz, bool | str | bytes):
                raise TypeError(f"report_hz must be a number, not {type(message.report_hz)}")
            return MessageType.SET_RATE, _RATE.pack(message.report_hz)
        case SetPosture():
            if len(message.rotation_vector) != 3 or len(message.translation) != 3:
                raise TypeError("a posture takes 3 rotation-vector and 3 translation values")
            return MessageType.SIM_SET_POSTURE, _POSTURE.pack(
                *message.rotation_vector, *message.translation
            )
    raise TypeError(f"not a protocol message: {message!r}")


def encode_message(message: Message, sequence: int) -> bytes:
    return encode_frame(*encode_payload(message), sequence)


_COMMANDS_WITHOUT_ARGUMENTS = frozenset(
    {
        MessageType.QUERY_INFO,
        MessageType.QUERY_STATUS,
        MessageType.START_STREAMING,
        MessageType.STOP_STREAMING,
    }
)


def decode_payload(message_type: int, payload: bytes) -> Message:
    """Decode a checked frame's payload (not SWEEP_BLOCK, see :func:`decode_sweep_records`).

    Raises ``KeyError`` for an unknown type and ``ValueError`` (or ``struct.error``) for a
    payload that does not decode; the parser counts both. Trailing bytes past the known
    fields are ignored: a later minor version may append fields.
    """
    if message_type == MessageType.DEVICE_INFO:
        major, minor, tick_hz, channels, max_tx, caps, streaming, report_hz = _INFO.unpack_from(
            payload
        )
        model, at = _unpack_string(payload, _INFO.size)
        firmware, at = _unpack_string(payload, at)
        serial, at = _unpack_string(payload, at)
        if not (math.isfinite(tick_hz) and tick_hz > 0):
            raise ValueError("tick rate must be positive")
        boot_count = None
        if (major, minor) >= (PROTOCOL_VERSION, BOOT_COUNT_MINOR) and len(payload) >= at + 4:
            (boot_count,) = _BOOT_COUNT.unpack_from(payload, at)
        return DeviceInfo(
            model,
            firmware,
            serial,
            tick_hz,
            channels,
            max_tx,
            bool(streaming),
            report_hz,
            caps,
            major,
            minor,
            boot_count,
        )
    if message_type == MessageType.STATUS:
        device_time, streaming, sent, dropped, report_hz, count = _STATUS.unpack_from(payload)
        rows = tuple(
            TransmitterStatus(*_TX_STATUS.unpack_from(payload, _STATUS.size + k * _TX_STATUS.size))
            for k in range(count)
        )
        return Status(device_time, bool(streaming), sent, dropped, report_hz, rows)
    if message_type == MessageType.DEVICE_ERROR:
        code, severity = _ERROR.unpack_from(payload)
        text, _ = _unpack_string(payload, _ERROR.size)
        return DeviceErrorMessage(code, Severity(severity), text)
    if message_type == MessageType.ACK:
        seq, command, result, device_time = _ACK.unpack_from(payload)
        text, _ = _unpack_string(payload, _ACK.size)
        return Ack(seq, command, AckResult(result), device_time, text)
    if message_type in _COMMANDS_WITHOUT_ARGUMENTS:
        return Command(MessageType(message_type))
    if message_type == MessageType.SET_RATE:
        (report_hz,) = _RATE.unpack_from(payload)
        return SetRate(report_hz)
    if message_type == MessageType.SIM_SET_POSTURE:
        values = _POSTURE.unpack_from(payload)
        return SetPosture(tuple(values[:3]), tuple(values[3:]))
    raise KeyError(message_type)


# ---------------------------------------------------------------------------- sweep events
#: SWEEP_BLOCK payload header: time base (ticks), record size, record count.
BLOCK_HEADER = struct.Struct("<qBH")
#: One event on the wire. Times are offsets so that 25 bytes carry what the 55-byte host
#: record holds: t0 from the block's time base, the others from the event's own t0.
WIRE_RECORD_DTYPE = np.dtype(
    [
        ("transmitter", "u1"),
        ("flags", "u1"),
        ("receiver", "<u2"),
        ("revolution", "<u4"),
        ("t0", "<i4"),
        ("t1", "<i4"),
        ("t2", "<i4"),
        ("t0_next", "<i4"),
        ("quality", "u1"),
    ]
)
WIRE_RECORD_SIZE = WIRE_RECORD_DTYPE.itemsize  # 25
WIRE_MISSING = np.iinfo(np.int32).min
MAX_RECORDS_PER_BLOCK = (MAX_PAYLOAD - BLOCK_HEADER.size) // WIRE_RECORD_SIZE  # 81
_I32 = np.iinfo(np.int32)


def wire_dtype(record_size: int) -> np.dtype:
    """The v1 record fields in a record of ``record_size`` ≥ 25 bytes (later fields ignored)."""
    if record_size == WIRE_RECORD_SIZE:
        return WIRE_RECORD_DTYPE
    fields = WIRE_RECORD_DTYPE.fields
    return np.dtype(
        {
            "names": list(fields),
            "formats": [fields[n][0] for n in fields],
            "offsets": [fields[n][1] for n in fields],
            "itemsize": record_size,
        }
    )


def _too_far(name: str) -> ProtocolError:
    return ProtocolError(
        f"Event times ({name}) lie more than 2³¹ ticks from their strobe or block; the wire "
        "format cannot carry them."
    )


def encode_sweep_blocks(
    events: np.ndarray, first_sequence: int, *, max_records: int = MAX_RECORDS_PER_BLOCK
) -> tuple[bytes, int]:
    """SWEEP_BLOCK frames carrying ``events`` in order; returns (bytes, next sequence).

    Raises :class:`ProtocolError` for events the wire format cannot carry: a crossing more
    than 2³¹ ticks from its strobe (21 s at 100 MHz: no real head turns that slowly), or a
    missing strobe time.
    """
    if events.dtype != SWEEP_EVENT_DTYPE:
        raise InputError("Events must use SWEEP_EVENT_DTYPE.")
    if not 1 <= max_records <= MAX_RECORDS_PER_BLOCK:
        raise ProtocolError(f"A block holds 1 to {MAX_RECORDS_PER_BLOCK} records.")
    if np.any(events["t0"] == MISSING_TICK):
        raise ProtocolError("An event without a strobe time cannot be sent.")
    frames = []
    sequence = first_sequence
    for start in range(0, len(events), max_records):
        chunk = events[start : start + max_records]
        t0 = chunk["t0"]
        base = int(t0.min())
        wire = np.empty(len(chunk), WIRE_RECORD_DTYPE)
        for name in ("transmitter", "flags", "receiver", "revolution", "quality"):
            wire[name] = chunk[name]
        offsets = {"t0": t0 - base}
        for name in ("t1", "t2", "t0_next"):
            value = chunk[name]
            present = value != MISSING_TICK
            offset = np.zeros(len(chunk), dtype=np.int64)
            offset[present] = value[present] - t0[present]
            offsets[name] = offset
            if offset.min() <= _I32.min:  # the most negative i32 is the missing marker
                raise _too_far(name)
        for name, offset in offsets.items():
            if offset.max() > _I32.max:
                raise _too_far(name)
            wire[name] = offset
            if name != "t0":
                wire[name][chunk[name] == MISSING_TICK] = WIRE_MISSING
        payload = BLOCK_HEADER.pack(base, WIRE_RECORD_SIZE, len(chunk)) + wire.tobytes()
        frames.append(encode_frame(MessageType.SWEEP_BLOCK, payload, sequence))
        sequence += 1
    return b"".join(frames), sequence % SEQUENCE_MODULUS


def decode_sweep_records(records: np.ndarray, bases, host_time: float) -> np.ndarray:
    """Host events from wire records (a 1-D array of any ``wire_dtype``) and each record's
    block time base (an array, or one number for all).

    The four times are adjacent in both layouts, so they are converted as one (n, 4) block
    through strided views: a feed often carries a single block of a dozen events, and then
    the number of numpy calls, not the number of events, is the cost.
    """
    n = len(records)
    events = np.empty(n, SWEEP_EVENT_DTYPE)
    if n == 0:
        return events
    times = _four_times(records, "<i4").astype(np.int64)
    missing = times[:, 1:] == _WIRE_MISSING_64
    times[:, 0] += bases
    times[:, 1:] += times[:, :1]
    if missing.any():
        times[:, 1:][missing] = MISSING_TICK
    _four_times(events, "<i8")[...] = times
    events["transmitter"] = records["transmitter"]
    events["receiver"] = records["receiver"]
    events["revolution"] = records["revolution"]
    events["quality"] = records["quality"]
    events["flags"] = records["flags"] | np.dot(missing[:, :2], _PLANE_BITS)
    events["host_time"] = host_time
    return events


_WIRE_MISSING_64 = np.int64(WIRE_MISSING)
_PLANE_BITS = np.array([FLAG_PLANE1_MISSING, FLAG_PLANE2_MISSING], dtype=np.uint8)


def _four_times(records: np.ndarray, dtype: str) -> np.ndarray:
    """(n, 4) view of the adjacent fields t0, t1, t2, t0_next of a 1-D record array."""
    n = len(records)
    offset = records.dtype.fields["t0"][1]
    stride = records.strides[0] if n > 1 else records.dtype.itemsize
    step = np.dtype(dtype).itemsize
    if records.flags.c_contiguous:  # np.ndarray on the buffer is ~3× cheaper than as_strided
        return np.ndarray((n, 4), dtype, buffer=records, offset=offset, strides=(stride, step))
    return as_strided(records["t0"], shape=(n, 4), strides=(stride, step))


# ---------------------------------------------------------------------------- link budget
@dataclass(frozen=True)
class LinkBudget:
    """What a stream of sweep events needs from the serial line."""

    events_per_s: float
    bytes_per_s: float
    baud_needed: float  # 8N1: 10 bits on the line per byte
    block_interval_s: float

    def utilization(self, baud: float) -> float:
        return self.baud_needed / baud


#: STATUS once per second with this many transmitters listed: negligible but counted.
_STATUS_BYTES = FRAME_OVERHEAD + _STATUS.size


def link_budget(
    transmitters: int, receivers: int, rate_hz: float, *, block_interval_s: float = 0.01
) -> LinkBudget:
    """Bytes per second of ``transmitters × receivers`` at ``rate_hz`` revolutions each.

    The front end sends one SWEEP_BLOCK per ``block_interval_s`` (more when a block would
    exceed MAX_RECORDS_PER_BLOCK), and a STATUS every second.
    """
    events_per_s = transmitters * receivers * rate_hz
    per_block = events_per_s * block_interval_s
    # A block goes out only when it has events, and is split when it would overflow.
    blocks_per_s = min(
        events_per_s, math.ceil(per_block / MAX_RECORDS_PER_BLOCK) / block_interval_s
    )
    block_overhead = FRAME_OVERHEAD + BLOCK_HEADER.size
    bytes_per_s = (
        events_per_s * WIRE_RECORD_SIZE
        + blocks_per_s * block_overhead
        + _STATUS_BYTES
        + transmitters * _TX_STATUS.size
    )
    return LinkBudget(events_per_s, bytes_per_s, bytes_per_s * 10.0, block_interval_s)

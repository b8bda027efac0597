"""Incremental frame parser: arbitrary byte chunks in, checked events and messages out.

The parser never raises on bad bytes. Every byte it is fed ends up in exactly one of three
places — an accepted frame, the skipped count, or the buffer of a frame not yet complete —
and every rejected candidate frame is counted by reason (:data:`REJECTION_REASONS`).

Resynchronisation: a rejected candidate advances the search by one byte only, never by its
claimed length, so a valid frame hidden behind garbage or behind a cut-off frame is still
found. An event reaches the caller only from a frame that passed both checks and whose
payload decoded completely; a frame's events are yielded whole or not at all.

Sweep events are batched: the records of all frames in one :meth:`StreamParser.feed` are
converted to one :data:`~core.capture.events.SWEEP_EVENT_DTYPE` array with a few numpy
operations, which is what makes hundreds of thousands of events per second possible.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

import core.hardware.protocol as p
from core.capture.events import SWEEP_EVENT_DTYPE

#: Why a candidate frame was rejected.
REJECTION_REASONS = (
    "bad_header_check",  # sync found, header check wrong: garbage or a corrupted header
    "bad_version",  # header intact, but a protocol major version we do not speak
    "oversized",  # header intact, payload length above the limit
    "bad_crc",  # frame check wrong
    "truncated",  # frame cut short: another frame starts inside it, or the stream ended
    "unknown_type",  # intact frame of a message type this version does not know (skipped)
    "malformed_payload",  # intact frame whose payload does not decode
)

_HEADER_CHECKED = struct.Struct("<2sBBHHH")
_SYNC0 = p.SYNC[0]


@dataclass(frozen=True)
class ParseResult:
    """What one chunk of bytes yielded."""

    events: np.ndarray  # SWEEP_EVENT_DTYPE, in stream order
    messages: tuple  # decoded non-event messages, in stream order
    sequences: tuple = ()  # the frame sequence number of each message (a device ACKs it)

    def __bool__(self) -> bool:
        return bool(len(self.events) or self.messages)


@dataclass(frozen=True)
class ParserStatistics:
    bytes_received: int
    bytes_in_frames: int  # bytes of accepted frames
    bytes_skipped: int  # bytes in no accepted frame
    bytes_pending: int  # waiting for the rest of a frame
    frames: int  # accepted frames
    events: int
    frames_lost: int  # gaps in the sender's sequence numbers
    sequence_restarts: int  # the sender's numbering jumped back (it restarted)
    rejections: dict  # reason → count

    @property
    def rejected(self) -> int:
        return sum(self.rejections.values())


_EMPTY_EVENTS = np.zeros(0, SWEEP_EVENT_DTYPE)
_EMPTY_EVENTS.flags.writeable = False
_NOTHING = ParseResult(_EMPTY_EVENTS, ())


class StreamParser:
    """Finds, checks and decodes protocol frames in a byte stream.

    Not thread-safe: one reader feeds it (the transport's reader thread holds one per port).
    """

    def __init__(self, *, max_payload: int = p.MAX_PAYLOAD):
        self.max_payload = max_payload
        self._buffer = bytearray()
        # Length the buffer must reach before the frame at its start (header already
        # checked) can be complete: small reads then cost almost nothing until it is.
        self._awaiting = 0
        self._bytes_received = 0
        self._bytes_skipped = 0
        self._bytes_in_frames = 0
        self._frames = 0
        self._events = 0
        self._frames_lost = 0
        self._sequence_restarts = 0
        self._last_sequence: int | None = None
        self._rejections = dict.fromkeys(REJECTION_REASONS, 0)

    # ------------------------------------------------------------------ public
    def feed(self, data, host_time: float = 0.0) -> ParseResult:
        """Parse ``data`` (any bytes-like, any length); ``host_time`` stamps its events."""
        self._bytes_received += len(data)
        self._buffer += data
        if len(self._buffer) < self._awaiting:
            return _NOTHING
        return self._scan(host_time, final=False)

    def flush(self, host_time: float = 0.0) -> ParseResult:
        """The stream has ended: a frame still incomplete is counted as truncated, and the
        bytes after its start are searched again for complete frames."""
        return self._scan(host_time, final=True)

    def reset(self, host_time: float = 0.0) -> ParseResult:
        """The port was closed: what is buffered will never be completed. As in
        :meth:`flush`, a frame still incomplete is counted as truncated and the complete
        frames queued behind its start are returned (``host_time`` stamps their events);
        the buffer is then empty. Counters are kept, and so is the last sequence number, so
        that a sender that restarted while the port was closed is still counted as a
        restart when its frames arrive on the reopened port."""
        result = self._scan(host_time, final=True)
        self._awaiting = 0
        return result

    @property
    def sequence_restarts(self) -> int:
        """How often the sender's numbering jumped back (cheaper than :meth:`statistics`)."""
        return self._sequence_restarts

    def statistics(self) -> ParserStatistics:
        return ParserStatistics(
            self._bytes_received,
            self._bytes_in_frames,
            self._bytes_skipped,
            len(self._buffer),
            self._frames,
            self._events,
            self._frames_lost,
            self._sequence_restarts,
            dict(self._rejections),
        )

    # ------------------------------------------------------------------ scanning
    def _valid_header_at(self, buf, i: int) -> bool:
        if len(buf) - i < p.HEADER_SIZE or buf[i : i + 2] != p.SYNC:
            return False
        return p.crc16(buf[i : i + 8]) == int.from_bytes(buf[i + 8 : i + 10], "little")

    def _frame_starts_within(self, buf, start: int, end: int) -> bool:
        i = buf.find(p.SYNC, start, end)
        while i >= 0:
            if self._valid_header_at(buf, i):
                return True
            i = buf.find(p.SYNC, i + 1, end)
        return False

    def _scan(self, host_time: float, final: bool) -> ParseResult:
        """Find, check and decode every frame in the buffer (``final``: the stream ended).

        One loop over the candidates, longer than usual on purpose: it is the parser's hot
        path (hundreds of thousands of events a second), its methods are bound to locals
        once, and each check advances by one byte in its own way, which helper functions
        would obscure as much as they would cost per frame.
        """
        buf = self._buffer
        n = len(buf)
        pos = 0
        self._awaiting = 0
        rejections = self._rejections
        blocks: list[tuple[int, int, int, int]] = []  # (records start, count, size, base)
        messages: list = []
        sequences: list[int] = []
        find = buf.find
        unpack_header = _HEADER_CHECKED.unpack_from
        crc16 = p.crc16
        crc32 = p.crc32
        header_size = p.HEADER_SIZE
        overhead = p.FRAME_OVERHEAD
        with memoryview(buf) as view:
            while True:
                i = find(p.SYNC, pos)
                if i < 0:
                    # Keep a last byte that may be the first half of the sync.
                    keep = 1 if n > pos and buf[n - 1] == _SYNC0 and not final else 0
                    self._bytes_skipped += n - keep - pos
                    pos = n - keep
                    break
                self._bytes_skipped += i - pos
                pos = i
                if n - i < header_size:
                    if final:
                        rejections["truncated"] += 1
                        self._bytes_skipped += n - i
                        pos = n
                    break
                _, version, mtype, sequence, length, check = unpack_header(buf, i)
                if crc16(view[i : i + 8]) != check:
                    rejections["bad_header_check"] += 1
                    pos = i + 1
                    self._bytes_skipped += 1
                    continue
                if version != p.PROTOCOL_VERSION:
                    rejections["bad_version"] += 1
                    pos = i + 1
                    self._bytes_skipped += 1
                    continue
                if length > self.max_payload:
                    rejections["oversized"] += 1
                    pos = i + 1
                    self._bytes_skipped += 1
                    continue
                end = i + overhead + length
                if end > n:
                    if not final:
                        self._awaiting = end - i
                        break
                    # The stream ended inside this frame: look for frames within it.
                    rejections["truncated"] += 1
                    pos = i + 1
                    self._bytes_skipped += 1
                    continue
                body_end = end - p.TRAILER_SIZE
                if crc32(view[i:body_end]) != int.from_bytes(view[body_end:end], "little"):
                    cut = self._frame_starts_within(buf, i + 1, body_end)
                    rejections["truncated" if cut else "bad_crc"] += 1
                    pos = i + 1
                    self._bytes_skipped += 1
                    continue
                # An intact frame: whatever happens to its payload, its bytes are consumed.
                payload_start = i + header_size
                pos = end
                self._frames += 1
                self._bytes_in_frames += end - i
                self._note_sequence(sequence)
                if mtype == p.MessageType.SWEEP_BLOCK:
                    block = self._block(buf, payload_start, length)
                    if block is None:
                        rejections["malformed_payload"] += 1
                    elif block[1]:
                        blocks.append(block)
                    continue
                try:
                    messages.append(p.decode_payload(mtype, bytes(view[payload_start:body_end])))
                    sequences.append(sequence)
                except KeyError:
                    # Counted, and passed on so that a device can answer "unknown command".
                    rejections["unknown_type"] += 1
                    messages.append(p.UnknownMessage(mtype))
                    sequences.append(sequence)
                except (ValueError, struct.error, UnicodeDecodeError, IndexError):
                    rejections["malformed_payload"] += 1
            events = self._events_from_blocks(view, blocks, host_time) if blocks else _EMPTY_EVENTS
        del buf[:pos]
        return ParseResult(events, tuple(messages), tuple(sequences))

    def _block(self, buf, start: int, length: int):
        if length < p.BLOCK_HEADER.size:
            return None
        base, record_size, count = p.BLOCK_HEADER.unpack_from(buf, start)
        if record_size < p.WIRE_RECORD_SIZE:
            return None
        if p.BLOCK_HEADER.size + count * record_size != length:
            return None
        return (start + p.BLOCK_HEADER.size, count, record_size, base)

    def _events_from_blocks(self, view, blocks, host_time: float) -> np.ndarray:
        if len(blocks) == 1:  # the common case of a live link: one block per read
            start, count, size, base = blocks[0]
            records = np.frombuffer(bytes(view[start : start + count * size]), p.wire_dtype(size))
            events = p.decode_sweep_records(records, base, host_time)
            self._events += len(events)
            return events
        record_size = blocks[0][2]
        # A sender mixing record sizes is rare: then decode block by block, in stream order.
        uniform = all(b[2] == record_size for b in blocks)
        runs = [blocks] if uniform else [[b] for b in blocks]
        parts = []
        for run in runs:
            size = run[0][2]
            raw = b"".join(view[s : s + c * size] for s, c, _, _ in run)
            records = np.frombuffer(raw, dtype=p.wire_dtype(size))
            counts = np.fromiter((b[1] for b in run), dtype=np.int64, count=len(run))
            bases = np.fromiter((b[3] for b in run), dtype=np.int64, count=len(run))
            parts.append(p.decode_sweep_records(records, np.repeat(bases, counts), host_time))
        events = parts[0] if len(parts) == 1 else np.concatenate(parts)
        self._events += len(events)
        return events

    def _note_sequence(self, sequence: int) -> None:
        last = self._last_sequence
        self._last_sequence = sequence
        if last is None:
            return
        step = (sequence - last) % p.SEQUENCE_MODULUS
        if step == 1:
            return
        if 1 < step < p.SEQUENCE_MODULUS // 2:
            self._frames_lost += step - 1
        else:  # zero or backwards: the sender restarted its numbering
            self._sequence_restarts += 1

"""The event spool: an append-only journal of raw sweep events, written while capturing.

An hour of 4 transmitters × 8 receivers × 50 Hz is 5.8 million events (≈ 280 MB); they must
not live in RAM. The I/O thread appends each arriving chunk here, and a posture only keeps a
:class:`~core.project.rawevents.RawEvents` handle listing where its chunks are. Saving streams
them from here into the project file; the autosave refers to them here, so that after a
crash nothing captured is lost.

Why not HDF5: an HDF5 file that is being written when the process dies is often unreadable
(its metadata cache was not flushed), and SWMR mode cannot create new datasets. A journal of
self-checking records survives any crash by construction: on reopening, every record whose
CRC-32 matches is kept and a torn tail is ignored. The layout (little-endian):

* file header, 16 bytes: ``b"FCSPOOL1"``, format version (u32), reserved (u32);
* records, each a 32-byte header — ``b"FCR1"``, kind (u8), 3 pad bytes, payload length
  (u32), block id (16-byte UUID), CRC-32 of the header's first 28 bytes and the payload
  (u32) — followed by the payload:
  BEGIN (JSON: tick_hz, source, metadata, started_utc), DATA (events packed as
  :data:`~core.capture.events.SWEEP_EVENT_DTYPE`, little-endian), END (JSON: count),
  DISCARD (empty: the crew threw the block away).
"""

from __future__ import annotations

import json
import os
import struct
import threading
import uuid
import zlib
from array import array
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.capture.events import SWEEP_EVENT_DTYPE
from core.project.errors import RecoveryError

MAGIC = b"FCSPOOL1"
FORMAT_VERSION = 1
_FILE_HEADER = struct.Struct("<8sII")
_RECORD = struct.Struct("<4sB3xI16sI")
_RECORD_MAGIC = b"FCR1"
BEGIN, DATA, END, DISCARD = 1, 2, 3, 4
#: Events as laid out on disk: the sweep-event record in little-endian byte order.
DISK_DTYPE = SWEEP_EVENT_DTYPE.newbyteorder("<")
_MAX_PAYLOAD = 2**31


def _crc(header_head: bytes, payload: bytes) -> int:
    return zlib.crc32(payload, zlib.crc32(header_head)) & 0xFFFFFFFF


@dataclass
class SpoolBlock:
    """What the spool holds for one block: its settings and where its chunks are."""

    block_id: str
    tick_hz: float
    source: str
    metadata: dict
    started_utc: str
    offsets: array = field(default_factory=lambda: array("q"))  # record offsets of DATA
    counts: array = field(default_factory=lambda: array("q"))
    finished: bool = False
    discarded: bool = False

    @property
    def count(self) -> int:
        return int(sum(self.counts))

    def segments(self) -> np.ndarray:
        """(n, 2) int64: record offset and event count of each DATA record, in order."""
        out = np.empty((len(self.offsets), 2), dtype=np.int64)
        out[:, 0] = self.offsets
        out[:, 1] = self.counts
        out.flags.writeable = False
        return out


class EventSpool:
    """One spool file, opened for appending by one process (its I/O thread)."""

    def __init__(self, path, file, blocks: dict[str, SpoolBlock], end: int):
        self.path = Path(path)
        self._file = file
        self._blocks = blocks
        self._end = end
        self._lock = threading.Lock()

    # ------------------------------------------------------------ opening
    @classmethod
    def create(cls, path) -> EventSpool:
        path = Path(path)
        file = open(path, "x+b")  # noqa: SIM115 — kept open for the spool's lifetime
        file.write(_FILE_HEADER.pack(MAGIC, FORMAT_VERSION, 0))
        file.flush()
        os.fsync(file.fileno())
        return cls(path, file, {}, _FILE_HEADER.size)

    @classmethod
    def open(cls, path) -> EventSpool:
        """Reopen a spool (after a crash) to go on appending; a torn tail is cut off."""
        path = Path(path)
        blocks, end = scan(path)
        file = open(path, "r+b")  # noqa: SIM115
        file.truncate(end)
        file.seek(end)
        return cls(path, file, blocks, end)

    def close(self) -> None:
        with self._lock:
            if not self._file.closed:
                self._file.flush()
                os.fsync(self._file.fileno())
                self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------ writing
    def begin(
        self, tick_hz: float, source: str = "", metadata: dict | None = None, *, started_utc=""
    ):
        """Start a block of events (one posture's capture); returns its writer."""
        block_id = uuid.uuid4().hex
        meta = dict(metadata or {})
        payload = json.dumps(
            {
                "tick_hz": float(tick_hz),
                "source": source,
                "metadata": meta,
                "started_utc": started_utc,
            }
        ).encode()
        with self._lock:
            self._append(BEGIN, block_id, payload)
            self._blocks[block_id] = SpoolBlock(block_id, float(tick_hz), source, meta, started_utc)
        return SpoolBlockWriter(self, block_id)

    def _append(self, kind: int, block_id: str, payload: bytes) -> int:
        if len(payload) >= _MAX_PAYLOAD:
            raise ValueError("spool records are limited to 2 GiB; append in smaller chunks")
        head = _RECORD.pack(_RECORD_MAGIC, kind, len(payload), bytes.fromhex(block_id), 0)[:28]
        record = head + struct.pack("<I", _crc(head, payload)) + payload
        offset = self._end
        self._file.write(record)
        self._end += len(record)
        return offset

    def _append_events(self, block_id: str, events: np.ndarray) -> None:
        if events.dtype != SWEEP_EVENT_DTYPE:
            raise TypeError("spooled events must be SWEEP_EVENT_DTYPE")
        if len(events) == 0:
            return
        payload = np.ascontiguousarray(events, dtype=DISK_DTYPE).tobytes()
        with self._lock:
            block = self._blocks[block_id]
            if block.finished or block.discarded:
                raise ValueError("this spool block is already finished")
            offset = self._append(DATA, block_id, payload)
            block.offsets.append(offset)
            block.counts.append(len(events))
            # Let the OS have it now: a crash of the process then loses nothing; a power
            # cut loses at most what was not yet synced (see sync()).
            self._file.flush()

    def _finish(self, block_id: str, *, discard: bool = False) -> SpoolBlock:
        with self._lock:
            block = self._blocks[block_id]
            if discard:
                self._append(DISCARD, block_id, b"")
                block.discarded = True
            else:
                self._append(END, block_id, json.dumps({"count": block.count}).encode())
                block.finished = True
            self._file.flush()
            os.fsync(self._file.fileno())
            return block

    def sync(self) -> None:
        """Force everything appended so far onto the disk (call every few seconds)."""
        with self._lock:
            self._file.flush()
            os.fsync(self._file.fileno())

    # ------------------------------------------------------------ reading
    def blocks(self) -> dict[str, SpoolBlock]:
        with self._lock:
            return dict(self._blocks)

    @property
    def size(self) -> int:
        return self._end


class SpoolBlockWriter:
    """Appends one block's events as they arrive; ``finish()`` gives its handle."""

    def __init__(self, spool: EventSpool, block_id: str):
        self.spool = spool
        self.block_id = block_id

    def append(self, events: np.ndarray) -> None:
        self.spool._append_events(self.block_id, events)

    @property
    def count(self) -> int:
        return self.spool._blocks[self.block_id].count

    def finish(self) -> SpoolBlock:
        """Seal the block and return where it lies in the spool (a project's posture holds
        it as :meth:`core.project.rawevents.RawEvents.from_spool`)."""
        return self.spool._finish(self.block_id)

    def discard(self) -> None:
        self.spool._finish(self.block_id, discard=True)


# ---------------------------------------------------------------------------- reading files
def scan(path) -> tuple[dict[str, SpoolBlock], int]:
    """Index a spool file: its blocks, and the offset where its last intact record ends."""
    path = Path(path)
    try:
        file = open(path, "rb")  # noqa: SIM115
    except FileNotFoundError:
        raise RecoveryError(path, f"The event spool {path.name} does not exist.") from None
    with file:
        head = file.read(_FILE_HEADER.size)
        if len(head) < _FILE_HEADER.size or _FILE_HEADER.unpack(head)[0] != MAGIC:
            raise RecoveryError(
                path,
                f"{path.name} is not a FieldCal event spool.",
                "Choose the recovery folder FieldCal made, or discard it.",
            )
        version = _FILE_HEADER.unpack(head)[1]
        if version > FORMAT_VERSION:
            raise RecoveryError(
                path,
                f"{path.name} was written by a newer FieldCal (spool format {version}).",
                "Recover it with the FieldCal version that wrote it.",
            )
        blocks: dict[str, SpoolBlock] = {}
        offset = _FILE_HEADER.size
        while True:
            header = file.read(_RECORD.size)
            if len(header) < _RECORD.size:
                break
            magic, kind, length, raw_id, crc = _RECORD.unpack(header)
            if magic != _RECORD_MAGIC or kind not in (BEGIN, DATA, END, DISCARD):
                break
            payload = file.read(length)
            if len(payload) < length or _crc(header[:28], payload) != crc:
                break
            block_id = raw_id.hex()
            block = blocks.get(block_id)
            if kind == BEGIN:
                info = json.loads(payload)
                blocks[block_id] = SpoolBlock(
                    block_id,
                    float(info["tick_hz"]),
                    info.get("source", ""),
                    dict(info.get("metadata", {})),
                    info.get("started_utc", ""),
                )
            elif block is not None and kind == DATA:
                block.offsets.append(offset)
                block.counts.append(length // DISK_DTYPE.itemsize)
            elif block is not None and kind == END:
                block.finished = True
            elif block is not None and kind == DISCARD:
                block.discarded = True
            offset += _RECORD.size + length
    return blocks, offset


def read_segments(path, block_id: str, segments: np.ndarray, *, chunk: int | None = None):
    """Yield the events of a block's DATA records, each checked against its CRC.

    With ``chunk``, consecutive records are regrouped into arrays of ``chunk`` events (the
    last one shorter), which is what a chunked HDF5 dataset wants to be written in.
    """
    path = Path(path)
    raw_id = bytes.fromhex(block_id)
    pending: list[np.ndarray] = []
    pending_count = 0
    with open(path, "rb") as file:
        for offset, count in np.asarray(segments).tolist():
            file.seek(offset)
            header = file.read(_RECORD.size)
            if len(header) < _RECORD.size:
                raise _damaged(path)
            magic, kind, length, rid, crc = _RECORD.unpack(header)
            payload = file.read(length)
            if (
                magic != _RECORD_MAGIC
                or kind != DATA
                or rid != raw_id
                or length != count * DISK_DTYPE.itemsize
                or len(payload) != length
                or _crc(header[:28], payload) != crc
            ):
                raise _damaged(path)
            events = np.frombuffer(payload, dtype=DISK_DTYPE)
            if DISK_DTYPE != SWEEP_EVENT_DTYPE:  # a big-endian machine
                events = events.astype(SWEEP_EVENT_DTYPE)
            if chunk is None:
                yield events
                continue
            pending.append(events)
            pending_count += len(events)
            while pending_count >= chunk:
                joined = np.concatenate(pending)
                yield joined[:chunk]
                rest = joined[chunk:]
                pending = [rest] if len(rest) else []
                pending_count = len(rest)
    if pending_count:
        yield np.concatenate(pending)


def _damaged(path: Path) -> RecoveryError:
    return RecoveryError(
        path,
        f"The event spool {path.name} is damaged where a posture's raw events were stored.",
        "The posture's averaged angles and results are kept; capture it again to have its "
        "raw events.",
    )

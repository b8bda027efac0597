"""A posture's raw sweep events, wherever they are: in memory, in the spool, in a file.

A :class:`RawEvents` is a small immutable handle (block id, count, clock, source, and a
location). Project records hold these, never the events themselves, so a project of hours
of capture costs kilobytes of RAM; :meth:`RawEvents.load` reads one block when it is needed
and :meth:`RawEvents.chunks` streams it when saving.

In a project file the events of a block are the dataset ``/events/<block_id>`` (chunked,
compressed, Fletcher-32), and the posture's group links to it as ``events``. Block ids are
random UUIDs, so a handle that points into a project file stays valid when the file is saved
again: the block is rewritten under the same name.
"""

from __future__ import annotations

import os
import uuid
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import h5py
import numpy as np

from core.capture.events import SWEEP_EVENT_DTYPE, EventBlock
from core.errors import InputError
from core.project import spool as spool_file
from core.project.chunks import ChunkFilters, ParallelEncoder
from core.project.codecs import (
    H5_READ_ERRORS,
    DecodeError,
    Reader,
    Writer,
    is_scalar,
    register,
)
from core.project.errors import CorruptProjectError, Problem, ProjectFileError

EVENTS_GROUP = "events"
TYPE_NAME = "fieldcal.RawEvents"


@dataclass(frozen=True, eq=False)
class InMemory:
    events: np.ndarray


@dataclass(frozen=True, eq=False)
class InSpool:
    path: str
    segments: np.ndarray  # (n, 2) int64: DATA record offset, event count


@dataclass(frozen=True)
class InFile:
    path: str
    dataset: str


@dataclass(frozen=True, eq=False)
class RawEvents:
    """Handle on one block of sweep events (one posture's capture).

    Attributes:
        block_id: 32 hex digits, unique for ever; names the block in every file.
        count: number of events.
        tick_hz: the front end's clock rate.
        source: where the events came from (port, file, "simulator").
        metadata: simple values (str, numbers, bools) describing the capture.
        location: :class:`InMemory`, :class:`InSpool` or :class:`InFile`.
    """

    block_id: str
    count: int
    tick_hz: float
    source: str = ""
    metadata: Mapping = field(default_factory=dict)
    location: InMemory | InSpool | InFile | None = None

    def __post_init__(self) -> None:
        if len(self.block_id) != 32 or any(c not in "0123456789abcdef" for c in self.block_id):
            raise InputError(f"Invalid raw-event block id {self.block_id!r}.")
        if self.count < 0:
            raise InputError("An event count cannot be negative.")
        if not np.isfinite(self.tick_hz) or self.tick_hz <= 0:
            raise InputError(f"The tick rate must be a positive frequency; got {self.tick_hz}.")
        if not is_scalar(dict(self.metadata)):
            raise InputError("Capture metadata may only hold text, numbers, booleans and None.")
        object.__setattr__(self, "metadata", dict(self.metadata))

    # ------------------------------------------------------------ constructors
    @classmethod
    def from_block(cls, block: EventBlock, block_id: str | None = None) -> RawEvents:
        """Keep an in-memory :class:`EventBlock` (small captures, scripts, tests)."""
        events = np.array(block.events, copy=True)
        events.flags.writeable = False
        return cls(
            block_id or uuid.uuid4().hex,
            len(events),
            float(block.tick_hz),
            block.source,
            dict(block.metadata),
            InMemory(events),
        )

    @classmethod
    def from_spool(cls, path, block: spool_file.SpoolBlock) -> RawEvents:
        return cls(
            block.block_id,
            block.count,
            block.tick_hz,
            block.source,
            dict(block.metadata),
            InSpool(str(Path(path).resolve()), block.segments()),
        )

    def in_file(self, path, dataset: str | None = None) -> RawEvents:
        """The same block, read from ``dataset`` (default ``/events/<id>``) of file ``path``."""
        dataset = dataset or f"/{EVENTS_GROUP}/{self.block_id}"
        return replace(self, location=InFile(str(Path(path).resolve()), dataset))

    # ------------------------------------------------------------ reading
    def load(self) -> EventBlock:
        """All events of the block, as an :class:`EventBlock`."""
        if isinstance(self.location, InMemory):
            events = self.location.events
        else:
            parts = list(self.chunks(None))
            if len(parts) == 1:  # a block in a file comes whole: no copy
                events = parts[0]
            else:
                events = np.concatenate(parts) if parts else np.zeros(0, SWEEP_EVENT_DTYPE)
        if len(events) != self.count:
            raise CorruptProjectError(
                self._path(),
                f"Block {self.block_id} should hold {self.count} events but holds {len(events)}.",
                "Restore the file from its backup.",
            )
        return EventBlock(events, self.tick_hz, self.source, dict(self.metadata))

    def chunks(self, size: int | None = 32768) -> Iterator[np.ndarray]:
        """The events in pieces of ``size`` (the last may be shorter), for streaming."""
        loc = self.location
        if isinstance(loc, InMemory):
            step = size or max(len(loc.events), 1)
            for start in range(0, len(loc.events), step):
                yield loc.events[start : start + step]
        elif isinstance(loc, InSpool):
            yield from spool_file.read_segments(loc.path, self.block_id, loc.segments, chunk=size)
        elif isinstance(loc, InFile):
            yield from _file_chunks(loc, size, self.count)
        else:
            raise ProjectFileError(None, f"Block {self.block_id} has no stored events.")

    def _path(self):
        return getattr(self.location, "path", None)


def _file_chunks(loc: InFile, size: int | None, count: int) -> Iterator[np.ndarray]:
    if not os.path.exists(loc.path):
        raise ProjectFileError(
            loc.path,
            f"The raw events are stored in {Path(loc.path).name}, which no longer exists.",
            "Put the project file back where it was, or open its backup.",
        )
    try:
        with h5py.File(loc.path, "r", locking=False) as f:
            dataset = f[loc.dataset]
            whole = _decoded_here(dataset.id) if size is None else None
            if whole is not None:
                yield whole
                return
            n = dataset.shape[0]
            step = size or max(n, 1)
            for start in range(0, n, step):
                yield dataset[start : start + step]
    except H5_READ_ERRORS as error:
        raise CorruptProjectError(
            loc.path,
            f"The raw events {loc.dataset} in {Path(loc.path).name} cannot be read: {error}.",
            "The file is damaged there; open its backup.",
        ) from None


def _decoded_here(dsid: h5py.h5d.DatasetID) -> np.ndarray | None:
    """A whole block read as stored and decoded by :mod:`core.project.chunks` — zlib-ng's
    inflate is twice as fast as the zlib HDF5 uses —, or None where that does not apply (a
    pipeline or datatype of another kind, a chunk that does not decode here: HDF5 then reads
    it and reports what is wrong)."""
    filters = ChunkFilters.of(dsid)
    if filters is None or dsid.get_type() != _event_type():
        return None
    count = dsid.shape[0]
    rows = filters.chunk_bytes // SWEEP_EVENT_DTYPE.itemsize
    out = np.empty(count, SWEEP_EVENT_DTYPE)
    octets = out.view(np.uint8)
    width = SWEEP_EVENT_DTYPE.itemsize
    for start in range(0, count, rows):
        if dsid.get_chunk_info_by_coord((start,)).byte_offset is None:
            return None  # never written: HDF5 gives its fill value
        mask, stored = dsid.read_direct_chunk((start,))
        decoded = filters.decode(stored) if mask == 0 else None
        if decoded is None:
            return None
        end = min(start + rows, count)
        octets[start * width : end * width] = decoded[: (end - start) * width]
    return out


_EVENT_TYPE: list = []  # the HDF5 type of SWEEP_EVENT_DTYPE, made once


def _event_type():
    if not _EVENT_TYPE:
        _EVENT_TYPE.append(h5py.h5t.py_create(SWEEP_EVENT_DTYPE, logical=True))
    return _EVENT_TYPE[0]


# ---------------------------------------------------------------------------- storage
@dataclass(frozen=True)
class WrittenChunk:
    """A chunk this save wrote itself, and the checksums that verify it."""

    offset: int  # its first row
    crc: int  # CRC-32 of the stored (filtered) bytes; 0 when HDF5 filtered it
    source_crc: int  # CRC-32 of its rows as they came from memory or the spool


class BlockWriter:
    """The raw-event blocks of one save: ``/events/<block id>`` datasets and their links.

    :meth:`begin` creates the dataset of every block that is new to the file (from memory
    or the spool) and starts encoding its chunks in worker threads (:mod:`core.project.
    chunks`) while the records are written; :meth:`finish` then writes the encoded chunks.
    Blocks already in a project file are copied with ``H5Ocopy`` (their compressed chunks
    and checksums move as they are). In an autosave (``mode="reference"``) blocks already on
    disk are referred to instead. :meth:`verify` checks the blocks in the file read back.
    """

    def __init__(self, writer: Writer, mode: str = "embed"):
        if mode not in ("embed", "reference"):
            raise ValueError(f"unknown raw-events mode {mode!r}")
        self.writer = writer
        self.file = writer.file
        self.mode = mode
        #: Blocks in the file: block id → dataset path, or None for a reference.
        self.blocks: dict[str, str | None] = {}
        #: Blocks written from memory or the spool: block id → their chunks.
        self.written: dict[str, list[WrittenChunk]] = {}
        self._encoded: set[str] = set()  # written by write_direct_chunk, not by HDF5
        self._pending: list[tuple[RawEvents, h5py.h5d.DatasetID, ChunkFilters | None]] = []
        self._sources: dict[str, h5py.File] = {}
        self._encoder: ParallelEncoder | None = None

    # ------------------------------------------------------------ writing
    def begin(self, blocks) -> None:
        """Make the datasets of ``blocks`` (those not referred to) and start encoding."""
        jobs = []
        for raw in blocks:
            if raw.block_id in self.blocks or self._refers(raw):
                continue
            filters = self._embed(raw)
            if filters is not None:
                rows = filters.chunk_bytes // SWEEP_EVENT_DTYPE.itemsize
                jobs.append((raw.block_id, filters, _pieces(raw, rows)))
        if jobs:
            self._encoder = ParallelEncoder()
            self._encoder.feed(jobs)

    def link(self, parent: h5py.Group, name: str, raw: RawEvents) -> None:
        """``parent[name]``: a hard link to the block's dataset, or a reference to it."""
        if self._refers(raw):
            self._write_reference(parent, name, raw)
            return
        if raw.block_id not in self.blocks:
            self._embed(raw)
        # The low-level call: h5py's ``parent[name] = dataset`` opens the dataset by path
        # first, which costs more than the link (a save makes one per posture).
        parent.id.links.create_hard(name.encode(), self.file.id, self.blocks[raw.block_id].encode())

    def finish(self) -> None:
        """Write every new block's chunks (waiting for their encoding as needed)."""
        for raw, dsid, filters in self._pending:
            chunks = []
            if filters is None:  # a pipeline HDF5 must run itself (lzf)
                rows = dsid.get_create_plist().get_chunk()[0] if raw.count else 1
                for index, piece in enumerate(_pieces(raw, rows)):
                    self.writer.write_rows(dsid, index * rows, piece.view(SWEEP_EVENT_DTYPE))
                    chunks.append(WrittenChunk(index * rows, 0, zlib.crc32(piece)))
            else:
                rows = filters.chunk_bytes // SWEEP_EVENT_DTYPE.itemsize
                for index, chunk in enumerate(self._encoder.chunks(raw.block_id)):
                    dsid.write_direct_chunk((index * rows,), chunk.data)
                    chunks.append(WrittenChunk(index * rows, chunk.crc, chunk.source_crc))
                self._encoded.add(raw.block_id)
            self.written[raw.block_id] = chunks
        self._pending.clear()

    def close(self) -> None:
        """Stop the encoding threads and close the files blocks were copied from."""
        if self._encoder is not None:
            self._encoder.close()
            self._encoder = None
        for source in self._sources.values():
            source.close()
        self._sources.clear()

    def _refers(self, raw: RawEvents) -> bool:
        return self.mode == "reference" and not isinstance(raw.location, InMemory)

    def _embed(self, raw: RawEvents) -> ChunkFilters | None:
        group = self.file.require_group(EVENTS_GROUP)
        loc = raw.location
        filters = None
        if isinstance(loc, InFile) and raw.count:
            source = self._source(loc.path)
            # H5Ocopy moves the compressed chunks as they are: no decompression, no
            # re-encoding, and their Fletcher-32 checksums travel with them.
            source.copy(source[loc.dataset], group, raw.block_id)
            dataset = group[raw.block_id]
            if dataset.shape != (raw.count,):
                raise ProjectFileError(
                    loc.path, f"Block {raw.block_id} in {loc.path} has {dataset.shape} events."
                )
        else:
            rows = self.writer.options.event_chunk
            dsid = self.writer.chunked_dataset(
                group, raw.block_id, SWEEP_EVENT_DTYPE, raw.count, rows
            )
            dataset = h5py.Dataset(dsid)
            # Only blocks in memory or the spool go to the encoding threads: their rows are
            # read without h5py. Every HDF5 call of a save stays on the saving thread (an
            # empty block in a file gets here, and is written by ``finish``).
            if raw.count and not isinstance(loc, InFile):
                filters = ChunkFilters.of(dsid)
            self._pending.append((raw, dsid, filters))
        _event_tag(self.writer, dataset, raw)
        self.blocks[raw.block_id] = dataset.name
        return filters

    def _source(self, path: str) -> h5py.File:
        source = self._sources.get(path)
        if source is None:
            # locking=False: we never write these files in place (see core.project.store).
            source = h5py.File(path, "r", locking=False)
            self._sources[path] = source
        return source

    def _write_reference(self, parent, name: str, raw: RawEvents) -> None:
        group = self.writer.group(parent, name)
        loc = raw.location
        if isinstance(loc, InSpool):
            group.create_dataset("segments", data=np.asarray(loc.segments, dtype=np.int64))
            where = {"location_kind": "spool", "location_path": loc.path}
        else:
            where = {
                "location_kind": "file",
                "location_path": loc.path,
                "location_dataset": loc.dataset,
            }
        _event_tag(self.writer, group, raw, count=raw.count, **where)
        self.blocks.setdefault(raw.block_id, None)

    # ------------------------------------------------------------ verifying
    def verify(self, file: h5py.File, counts: Mapping[str, int], level: str) -> list[Problem]:
        """Check the blocks in ``file`` (this save's file, reopened from the disk).

        Every block: its event count. ``level`` "new" and "full": every chunk this save
        encoded is read back as stored and compared with the CRC-32 of what was written —
        the bytes were checked to decompress to the events before they were written, so
        equal bytes are equal events —, and a block that HDF5 filtered itself is decoded
        and compared with the events it came from. "full" also decodes every block through
        HDF5's filters (checking every Fletcher-32), copied blocks included.
        """
        problems = []
        for block_id, where in self.blocks.items():
            if where is None:
                continue
            dataset = file[where]
            if dataset.shape != (counts[block_id],):
                problems.append(
                    Problem(where, f"holds {dataset.shape} events, not {counts[block_id]}")
                )
                continue
            chunks = self.written.get(block_id)
            if chunks is None:
                if level == "full":
                    problems += _decode_problems(dataset, None)
                continue
            encoded = block_id in self._encoded
            if encoded and level in ("new", "full"):
                for chunk in chunks:
                    mask, stored = dataset.id.read_direct_chunk((chunk.offset,))
                    if mask != 0 or zlib.crc32(stored) != chunk.crc:
                        problems.append(Problem(where, "raw events read back differ"))
                        break
            if level == "full" or (level == "new" and not encoded):
                problems += _decode_problems(dataset, chunks)
        return problems


def _decode_problems(dataset: h5py.Dataset, chunks: list[WrittenChunk] | None) -> list[Problem]:
    """Read a block through HDF5's filters (which check each chunk's Fletcher-32) and, when
    the rows it came from are known, compare them."""
    count = dataset.shape[0]
    step = dataset.chunks[0] if dataset.chunks else max(count, 1)
    for index, start in enumerate(range(0, count, step)):
        rows = dataset[start : start + step]
        if chunks is not None and zlib.crc32(rows) != chunks[index].source_crc:
            return [Problem(dataset.name, "raw events read back differ")]
    return []


def _pieces(raw: RawEvents, rows: int) -> Iterator[np.ndarray]:
    """The block's events as one chunk's rows at a time (bytes), checked against its count."""
    seen = 0
    for piece in raw.chunks(rows):
        if seen % rows or seen + len(piece) > raw.count:
            raise ProjectFileError(
                raw._path(), f"Block {raw.block_id} holds more events than counted."
            )
        seen += len(piece)
        yield np.ascontiguousarray(piece, dtype=SWEEP_EVENT_DTYPE).view(np.uint8)
    if seen != raw.count:
        raise ProjectFileError(
            raw._path(), f"Block {raw.block_id} holds {seen} events, not {raw.count}."
        )


def _event_tag(writer: Writer, target, raw: RawEvents, **extra) -> None:
    fields = {
        "block_id": raw.block_id,
        "tick_hz": float(raw.tick_hz),
        "source": raw.source,
        "metadata": dict(raw.metadata),
        **extra,
    }
    writer.tag(target, {"type": TYPE_NAME, "version": 1, "fields": fields})


def write_raw_events(writer: Writer, parent: h5py.Group, name: str, raw: RawEvents) -> None:
    """Embed the block as ``/events/<id>`` and link it from ``parent[name]`` — or, in an
    autosave, refer to where it already is on disk (see :class:`BlockWriter`)."""
    if not isinstance(writer.raw_events, BlockWriter):
        raise TypeError("raw events are written by a project save (core.project.store)")
    writer.raw_events.link(parent, name, raw)


_EVENTS_TYPE = h5py.h5t.py_create(SWEEP_EVENT_DTYPE)


def read_raw_events(reader: Reader, oid, location: str, version: int, fields: dict) -> RawEvents:
    try:
        block_id = str(fields["block_id"])
        tick_hz = float(fields["tick_hz"])
        source = str(fields["source"])
        metadata = dict(fields["metadata"])
    except (KeyError, ValueError, TypeError):
        reader.problem(location, "raw events without readable block id, clock or source")
        raise DecodeError from None
    if isinstance(oid, h5py.h5d.DatasetID):
        if not oid.get_type().equal(_EVENTS_TYPE) and oid.get_type().dtype != SWEEP_EVENT_DTYPE:
            reader.problem(location, f"raw events of an unknown layout ({oid.get_type().dtype})")
            raise DecodeError
        shape = oid.shape
        count = shape[0] if len(shape) == 1 else -1
        # The canonical name, whichever link (the posture's "events") led here.
        dataset = f"/{EVENTS_GROUP}/{block_id}"
        root = h5py.h5g.open(h5py.h5i.get_file_id(oid), b"/")
        if not root.links.exists(dataset.encode()):
            dataset = h5py.h5i.get_name(oid).decode("utf-8")
        where = InFile(reader.file_path(oid), dataset)
    else:
        try:
            count = int(fields["count"])
            kind = str(fields["location_kind"])
            path = str(fields["location_path"])
        except (KeyError, ValueError, TypeError):
            reader.problem(location, "a raw-event reference without its location")
            raise DecodeError from None
        if not os.path.exists(path):
            reader.problem(location, f"raw events refer to {path}, which does not exist")
            raise DecodeError
        if kind == "spool":
            segments = reader.read_node(h5py.Group(oid)["segments"]).astype(np.int64)
            segments = segments.reshape(-1, 2)
            segments.flags.writeable = False
            if int(segments[:, 1].sum()) != count:
                reader.problem(location, "raw-event segments do not add up to the count")
                raise DecodeError
            where = InSpool(path, segments)
        else:
            where = InFile(path, str(fields.get("location_dataset", "")))
    try:
        return RawEvents(block_id, count, tick_hz, source, metadata, where)
    except InputError as error:
        reader.problem(location, f"invalid raw events: {error.message}")
        raise DecodeError from None


register(RawEvents, TYPE_NAME, 1, write=write_raw_events, read=read_raw_events)

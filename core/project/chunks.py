"""HDF5's chunk filters — shuffle, deflate, Fletcher-32 — done in Python, in worker threads.

Why: HDF5 filters a dataset's chunks on the calling thread, one after another, and h5py
holds one lock around every HDF5 call, so compressing a save's raw events (most of a first
save's work) used one core however many the computer has. The compressors (ISA-L, zlib,
zlib-ng) and numpy's copies release the GIL, so the same filters run here in a pool of
threads, and the finished chunks go into the file with ``H5Dwrite_chunk`` (h5py's
``write_direct_chunk``). The file is the one HDF5
would have written: the filter pipeline stays declared on the dataset and every HDF5 reader
decodes the chunks with it (the tests check it against HDF5's own filters, both ways).

The filters, as HDF5 applies them when writing (``H5Zshuffle.c``, ``H5Zdeflate.c``,
``H5Zfletcher32.c``):

* **shuffle** (element size: the datatype's size): byte 0 of every element, then byte 1 of
  every element, …;
* **deflate**: a zlib stream (RFC 1950) of the chunk at the dataset's level; any deflate
  encoder may write it, for HDF5 only inflates it. Levels 1–3 are ISA-L's deflate when the
  optional ``isal`` package is installed (about four times zlib's speed at level 1, for
  10–15 % more bytes), higher levels and computers without it zlib's own. A chunk is read
  back with zlib-ng when installed (faster), else with zlib;
* **Fletcher-32** (``H5_checksum_fletcher32``) of the bytes so far, appended as four
  little-endian bytes.

A chunk at the end of a dataset is filtered at its full size, the rows past the end being
zeros (the fill value), exactly as HDF5 does.
"""

from __future__ import annotations

import os
import threading
import zlib
from collections import deque
from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import h5py
import numpy as np

try:  # optional: ISA-L's deflate, about four times zlib's speed at the levels saves use
    from isal import isal_zlib
except ImportError:  # pragma: no cover - exercised where isal is not installed
    isal_zlib = None
try:  # optional: zlib-ng's inflate, about 0.4 s per million events faster than zlib's
    from zlib_ng import zlib_ng
except ImportError:  # pragma: no cover - exercised where zlib-ng is not installed
    zlib_ng = None

#: The deflate and inflate this computer uses, for the benchmark and the logs.
DEFLATE_LIBRARY = "isal" if isal_zlib is not None else "zlib"
INFLATE_LIBRARY = "zlib-ng" if zlib_ng is not None else "zlib"
_INFLATE_ERRORS = (zlib.error,) if zlib_ng is None else (zlib.error, zlib_ng.error)

FLETCHER_BYTES = 4
_MOD = 65535


def fletcher32(data) -> int:
    """HDF5's Fletcher-32 checksum of ``data`` (bytes-like), as ``H5_checksum_fletcher32``.

    HDF5 sums the data as big-endian 16-bit words w₀ … wₙ₋₁ (an odd last byte is the high
    byte of a last word) into sum1 = Σ wᵢ and sum2 = Σ (n − i) wᵢ, folding both into 16 bits
    as it goes (``(x & 0xffff) + (x >> 16)`` keeps x mod 65535, and a positive x positive)
    and never overflowing (at most 360 words between folds). So each final sum is the
    residue of the exact sum in 1 … 65535 — 65535, not 0, for a nonzero multiple of 65535 —
    and 0 only when every word is 0. That closed form is what is computed here, vectorised.
    """
    octets = np.frombuffer(data, dtype=np.uint8)
    if len(octets) % 2:
        octets = np.concatenate([octets, np.zeros(1, np.uint8)])
    words = octets.view(">u2").astype(np.uint64)
    n = len(words)
    if n == 0:
        return 0
    # (n − i) mod 65535 keeps every product below 2³² and the sum of up to 2³¹ of them in
    # 64 bits: no overflow for any chunk HDF5 allows (< 4 GiB).
    weights = np.arange(n, 0, -1, dtype=np.uint64) % _MOD
    sum1 = _fold(int(words.sum()))
    sum2 = _fold(int(np.dot(words, weights)))
    return (sum2 << 16) | sum1


def _fold(total: int) -> int:
    return 0 if total == 0 else (total - 1) % _MOD + 1


def shuffle(data, element_size: int) -> bytes:
    """HDF5's shuffle filter: the bytes of ``data`` (whole elements) regrouped by their place
    in an element — byte 0 of every element, then byte 1 of every element, …"""
    octets = np.frombuffer(data, dtype=np.uint8)
    if len(octets) % element_size:
        raise ValueError(f"{len(octets)} bytes are not whole elements of {element_size}")
    return np.ascontiguousarray(octets.reshape(-1, element_size).T).tobytes()


def deflate(data, level: int) -> bytes:
    """A zlib stream of ``data`` at ``level`` (1–9; 0 stores it uncompressed, as zlib does)."""
    if isal_zlib is not None and 1 <= level <= isal_zlib.ISAL_BEST_COMPRESSION:
        return isal_zlib.compress(data, level)
    return zlib.compress(data, level)


def inflate(data) -> bytes:
    """What a zlib stream holds, decoded by zlib-ng where installed, else by zlib — of
    zlib's family, which every HDF5 reader uses to decode, and (with ISA-L encoding) another
    implementation than the one that encoded it."""
    if zlib_ng is not None:
        return zlib_ng.decompress(data)
    return zlib.decompress(data)


class ChunkEncodingError(RuntimeError):
    """A chunk did not decode back to what was encoded (a fault of this computer's memory
    or of the compression library): nothing of it may reach a file."""


@dataclass(frozen=True)
class EncodedChunk:
    """One chunk ready for ``write_direct_chunk``, with the checksums that verify it."""

    data: bytes  # the filtered bytes, Fletcher-32 included: what the file holds
    crc: int  # CRC-32 of ``data``, to compare with what the file gives back
    source_crc: int  # CRC-32 of the unfiltered rows (without the padding)


@dataclass(frozen=True)
class ChunkFilters:
    """The filter pipeline of one chunked dataset, when it is one this module reproduces:
    [shuffle] [deflate] Fletcher-32, in that order (see :meth:`of`)."""

    chunk_bytes: int  # a chunk's size before filtering: rows per chunk × element size
    shuffle_size: int  # the shuffle's element size; 0: no shuffle
    deflate_level: int | None  # None: no deflate

    @classmethod
    def of(cls, dsid: h5py.h5d.DatasetID) -> ChunkFilters | None:
        """The pipeline of a 1-D chunked dataset as HDF5 declared it (with the values its
        filters set for the datatype), or None when it holds a filter not reproduced here,
        lacks Fletcher-32, or has them in another order."""
        dcpl = dsid.get_create_plist()
        if dcpl.get_layout() != h5py.h5d.CHUNKED or len(dsid.shape) != 1:
            return None
        filters = [dcpl.get_filter(i)[:3] for i in range(dcpl.get_nfilters())]
        if not filters or filters[-1][0] != h5py.h5z.FILTER_FLETCHER32:
            return None
        shuffle_size, level = 0, None
        for position, (code, _flags, values) in enumerate(filters[:-1]):
            if code == h5py.h5z.FILTER_SHUFFLE and position == 0 and len(values) >= 1:
                shuffle_size = int(values[0])
            elif code == h5py.h5z.FILTER_DEFLATE and level is None and len(values) >= 1:
                level = int(values[0])
            else:
                return None
        (rows,) = dcpl.get_chunk()
        return cls(int(rows) * dsid.get_type().get_size(), shuffle_size, level)

    def encode(self, rows) -> EncodedChunk:
        """Filter one chunk's rows (a contiguous buffer of at most one chunk) as HDF5 would,
        checking that the compressed bytes decompress to exactly what was compressed."""
        octets = np.frombuffer(rows, dtype=np.uint8)
        if len(octets) > self.chunk_bytes:
            raise ValueError(f"{len(octets)} bytes do not fit a chunk of {self.chunk_bytes}")
        source_crc = zlib.crc32(octets)
        if len(octets) < self.chunk_bytes:
            padded = np.zeros(self.chunk_bytes, np.uint8)
            padded[: len(octets)] = octets
            octets = padded
        data = shuffle(octets, self.shuffle_size) if self.shuffle_size > 1 else octets.tobytes()
        if self.deflate_level is not None:
            packed = deflate(data, self.deflate_level)
            if inflate(packed) != data:
                raise ChunkEncodingError("a compressed chunk did not decompress to its data")
            data = packed
        stored = data + fletcher32(data).to_bytes(FLETCHER_BYTES, "little")
        return EncodedChunk(stored, zlib.crc32(stored), source_crc)

    def decode(self, stored) -> np.ndarray | None:
        """One stored chunk back to its rows' bytes (the whole chunk, padding included), or
        None when it does not decode here: a Fletcher-32 that does not match, a damaged
        stream, a wrong size. The caller then reads it through HDF5's own filters, which
        also know the byte-swapped checksums of HDF5 1.6 files and give the error."""
        view = memoryview(stored)
        if view.nbytes < FLETCHER_BYTES:
            return None
        body = view[:-FLETCHER_BYTES]
        if fletcher32(body) != int.from_bytes(view[-FLETCHER_BYTES:], "little"):
            return None
        if self.deflate_level is not None:
            try:
                body = inflate(body)
            except _INFLATE_ERRORS:
                return None
        octets = np.frombuffer(body, dtype=np.uint8)
        if len(octets) != self.chunk_bytes:
            return None
        if self.shuffle_size > 1:
            octets = np.ascontiguousarray(octets.reshape(self.shuffle_size, -1).T).reshape(-1)
        return octets


def worker_count() -> int:
    """Threads for encoding: one per core the process may use (at least one, at most 8)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # Windows, macOS
        cores = os.cpu_count() or 1
    return max(1, min(cores, 8))


class ParallelEncoder:
    """Encodes chunks in a pool of threads, in order, ahead of the writer.

    ``feed(jobs)`` starts a thread that walks ``jobs`` — ``(key, filters, rows_iterable)`` —
    reading each one's rows (from a spool file, memory, …) and handing chunks to the pool;
    ``chunks(key)`` gives a job's encoded chunks in order, waiting as needed. At most
    ``window`` bytes of rows are in flight (read but not yet taken), so memory stays bounded
    however large the save. Keys must be taken in the order they were fed.
    """

    def __init__(self, *, workers: int | None = None, window: int = 64 * 2**20):
        self._pool = ThreadPoolExecutor(workers or worker_count(), "fieldcal-encode")
        self._window = window
        self._in_flight = 0
        self._lock = threading.Condition()
        self._queues: dict = {}
        self._order: deque = deque()
        self._closed = False
        self._feeder: threading.Thread | None = None

    def feed(self, jobs: Iterable) -> None:
        """Start reading and encoding ``jobs``: ``(key, filters, pieces)`` with ``pieces``
        an iterable of contiguous buffers, one chunk's rows each."""
        queued = []
        with self._lock:
            for key, filters, pieces in jobs:
                queue: deque = deque()
                self._queues[key] = queue
                self._order.append(key)
                queued.append((filters, pieces, queue))
        self._feeder = threading.Thread(
            target=self._read_all, args=(queued,), name="fieldcal-read", daemon=True
        )
        self._feeder.start()

    def _read_all(self, queued) -> None:
        for filters, pieces, queue in queued:
            try:
                for piece in pieces:
                    size = memoryview(piece).nbytes
                    with self._lock:
                        while self._in_flight and self._in_flight + size > self._window:
                            if self._closed:
                                return
                            self._lock.wait()
                        if self._closed:
                            return
                        self._in_flight += size
                        queue.append((size, self._pool.submit(filters.encode, piece)))
                        self._lock.notify_all()
            except BaseException as error:  # handed to the writer, which raises it
                with self._lock:
                    queue.append((0, _failed(error)))
            with self._lock:
                queue.append(None)  # the end of this job
                self._lock.notify_all()

    def chunks(self, key) -> Iterator[EncodedChunk]:
        """The encoded chunks of job ``key``, in order; re-raises what reading it raised."""
        with self._lock:
            if not self._order or self._order[0] != key:
                raise RuntimeError(f"chunks of {key!r} taken out of order")
            self._order.popleft()
            queue = self._queues.pop(key)
        while True:
            with self._lock:
                while not queue:
                    self._lock.wait()
                item = queue.popleft()
            if item is None:
                return
            size, future = item
            try:
                yield future.result()
            finally:
                with self._lock:
                    self._in_flight -= size
                    self._lock.notify_all()

    def close(self) -> None:
        """Stop reading and encoding (what is still queued is dropped)."""
        with self._lock:
            self._closed = True
            self._lock.notify_all()
        if self._feeder is not None:
            self._feeder.join()
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _failed(error: BaseException) -> Future:
    future: Future = Future()
    future.set_exception(error)
    return future

"""HDF5's chunk filters done in Python: checked against HDF5's own filters, both ways.

HDF5 is the reference: what it stores for a chunk (``read_direct_chunk`` of a dataset it
filtered itself) must equal what :mod:`core.project.chunks` computes, and what this module
encodes and writes with ``write_direct_chunk`` must read back through HDF5's filters as the
rows that went in. Fletcher-32 is also checked against a literal transcription of HDF5's C
loop, folds and all, which is a different computation from the closed form in the module.
"""

from __future__ import annotations

import threading
import time
import uuid
import zlib

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from isal import isal_zlib

from core.capture.events import SWEEP_EVENT_DTYPE
from core.project import chunks
from core.project.chunks import ChunkEncodingError, ChunkFilters, ParallelEncoder, shuffle
from core.project.codecs import WriteOptions, Writer
from core.project.rawevents import _decoded_here


def memory_file() -> h5py.File:
    return h5py.File(
        f"{uuid.uuid4().hex}.h5", "w", driver="core", backing_store=False, libver="v110"
    )


def hdf5_fletcher32(data: bytes) -> int:
    """The checksum HDF5's own Fletcher-32 filter stores after ``data`` (one chunk, no
    other filter)."""
    with memory_file() as f:
        octets = np.frombuffer(data, np.uint8)
        f.create_dataset("c", data=octets, chunks=(len(data),), fletcher32=True)
        _, stored = f["c"].id.read_direct_chunk((0,))
    assert stored[:-4] == data
    return int.from_bytes(stored[-4:], "little")


def transcribed_fletcher32(data: bytes) -> int:
    """H5_checksum_fletcher32 (H5checksum.c) line by line, in 32-bit arithmetic."""
    length = len(data) // 2
    sum1 = sum2 = 0
    position = 0
    while length:
        block = min(length, 360)
        length -= block
        for _ in range(block):
            sum1 = (sum1 + ((data[position] << 8) | data[position + 1])) & 0xFFFFFFFF
            position += 2
            sum2 = (sum2 + sum1) & 0xFFFFFFFF
        sum1 = (sum1 & 0xFFFF) + (sum1 >> 16)
        sum2 = (sum2 & 0xFFFF) + (sum2 >> 16)
    if len(data) % 2:
        sum1 += data[position] << 8
        sum2 += sum1
        sum1 = (sum1 & 0xFFFF) + (sum1 >> 16)
        sum2 = (sum2 & 0xFFFF) + (sum2 >> 16)
    sum1 = (sum1 & 0xFFFF) + (sum1 >> 16)
    sum2 = (sum2 & 0xFFFF) + (sum2 >> 16)
    return (sum2 << 16) | sum1


# The patterns where folding matters: all ones (sums that are multiples of 65535), zeros,
# lengths at and around HDF5's 360-word blocks, odd lengths, a lone byte at the end.
EDGE_CASES = (
    [b"\xff" * n for n in (1, 2, 3, 719, 720, 721, 1440, 1441, 65535 * 2, 65535 * 2 + 1)]
    + [bytes(n) for n in (1, 2, 720, 1441)]
    + [bytes(719) + b"\x01", bytes(720) + b"\x80\x00", b"\x00\xff" * 1000, b"\xff\x00" * 1001]
)


@pytest.mark.parametrize("data", EDGE_CASES, ids=lambda d: f"{len(d)}B-{d[:1].hex()}")
def test_fletcher32_equals_hdf5_s_on_the_folding_edge_cases(data):
    assert chunks.fletcher32(data) == hdf5_fletcher32(data)
    assert chunks.fletcher32(data) == transcribed_fletcher32(data)


def test_fletcher32_of_nothing_is_zero_as_in_hdf5():
    assert chunks.fletcher32(b"") == transcribed_fletcher32(b"") == 0


@settings(max_examples=150, deadline=None)
@given(st.binary(min_size=1, max_size=4000))
def test_fletcher32_equals_hdf5_s_for_any_bytes(data):
    assert chunks.fletcher32(data) == hdf5_fletcher32(data)


@settings(max_examples=60, deadline=None)
@given(st.binary(min_size=0, max_size=3000), st.integers(1, 255))
def test_fletcher32_equals_the_transcribed_c_loop(data, fill):
    # Long runs of one byte value push the sums through many folds.
    data = data + bytes([fill]) * 1500
    assert chunks.fletcher32(data) == transcribed_fletcher32(data)


def test_fletcher32_of_large_chunks_has_no_overflow():
    # The largest words, 8 MiB of them and an odd byte: every 0xffff word is 0 mod 65535,
    # so both sums come down to the last word's 0xff00.
    assert chunks.fletcher32(b"\xff" * (8 * 2**20 + 1)) == (0xFF00 << 16) | 0xFF00
    # Large random chunks of large bytes, against HDF5.
    rng = np.random.default_rng(12)
    for size in (2**20, 6 * 2**20 + 3):
        data = rng.integers(0xF0, 0x100, size, dtype=np.uint8).tobytes()
        assert chunks.fletcher32(data) == hdf5_fletcher32(data)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 300), st.sampled_from([2, 3, 8, 49]), st.randoms(use_true_random=False))
def test_shuffle_equals_hdf5_s(count, size, random):
    data = bytes(random.getrandbits(8) for _ in range(count * size))
    dtype = np.dtype((np.void, size))
    with memory_file() as f:
        f.create_dataset(
            "s", data=np.frombuffer(data, dtype), chunks=(count,), shuffle=True, fletcher32=True
        )
        _, stored = f["s"].id.read_direct_chunk((0,))
    assert chunks.shuffle(data, size) == stored[:-4]


def test_shuffle_refuses_a_partial_element():
    with pytest.raises(ValueError, match="whole elements"):
        chunks.shuffle(b"abc", 2)


def events(rng: np.random.Generator, n: int) -> np.ndarray:
    out = np.zeros(n, SWEEP_EVENT_DTYPE)
    for name in out.dtype.names:
        info = np.iinfo(out[name].dtype) if out[name].dtype.kind in "iu" else None
        if info is None:
            out[name] = rng.normal(1.7e9, 1e3, n)
        else:
            out[name] = rng.integers(max(info.min, -(2**40)), min(info.max, 2**40), n)
    return out


@pytest.mark.parametrize(
    "options",
    [
        WriteOptions(),
        WriteOptions(compression_level=6),
        WriteOptions(compression_level=9, shuffle=False),
        WriteOptions(compression=None),
        WriteOptions(compression=None, shuffle=False),
    ],
    ids=["gzip1+shuffle", "gzip6+shuffle", "gzip9", "shuffle only", "fletcher only"],
)
@pytest.mark.parametrize("count", [1, 999, 1000, 1001, 3500])
def test_chunks_encoded_here_read_back_through_hdf5_s_filters(options, count):
    rows = np.random.default_rng(count).permutation(events(np.random.default_rng(1), count))
    with memory_file() as f:
        writer = Writer(f, options=WriteOptions(**{**options.__dict__, "event_chunk": 1000}))
        dsid = writer.chunked_dataset(f, "e", SWEEP_EVENT_DTYPE, count, 1000)
        filters = ChunkFilters.of(dsid)
        assert filters is not None
        for start in range(0, count, 1000):
            piece = rows[start : start + 1000]
            encoded = filters.encode(piece.view(np.uint8))
            assert encoded.crc == zlib.crc32(encoded.data)
            assert encoded.source_crc == zlib.crc32(piece.tobytes())
            dsid.write_direct_chunk((start,), encoded.data)
        back = f["e"][...]
        decoded_here = _decoded_here(dsid)
    assert back.tobytes() == rows.tobytes()
    assert decoded_here.tobytes() == rows.tobytes()


@pytest.mark.parametrize("compression", [None, "gzip"])
@pytest.mark.parametrize("count", [1, 1000, 2500])
def test_chunks_hdf5_filtered_decode_here_as_hdf5_reads_them(compression, count):
    rows = events(np.random.default_rng(count), count)
    with memory_file() as f:
        writer = Writer(f, options=WriteOptions(compression=compression, event_chunk=1000))
        dsid = writer.chunked_dataset(f, "e", SWEEP_EVENT_DTYPE, count, 1000)
        writer.write_rows(dsid, 0, rows)  # filtered by HDF5 itself
        f.flush()  # out of HDF5's chunk cache, into the file
        assert _decoded_here(dsid).tobytes() == f["e"][...].tobytes() == rows.tobytes()


def test_a_block_with_a_chunk_never_written_is_left_to_hdf5():
    with memory_file() as f:
        dsid = Writer(f).chunked_dataset(f, "e", SWEEP_EVENT_DTYPE, 10, 1000)
        assert _decoded_here(dsid) is None
        assert f["e"][...].tobytes() == bytes(10 * 49)  # HDF5's fill value


def test_a_chunk_that_does_not_decode_here_is_left_to_hdf5():
    rows = events(np.random.default_rng(4), 1000)
    filters = ChunkFilters(1000 * 49, 49, 1)
    stored = bytearray(filters.encode(rows.view(np.uint8)).data)
    assert filters.decode(bytes(stored)).tobytes() == rows.tobytes()
    for damage in (10, len(stored) - 2):  # in the stream, in the checksum
        broken = bytearray(stored)
        broken[damage] ^= 0x40
        assert filters.decode(bytes(broken)) is None
    assert filters.decode(b"\x00") is None
    # A damaged stream under a checksum that matches it (damage before the checksum was
    # made): zlib-ng refuses the stream.
    body = bytearray(stored[:-4])
    body[2] ^= 0xFF
    resealed = bytes(body) + chunks.fletcher32(bytes(body)).to_bytes(4, "little")
    assert filters.decode(resealed) is None
    with memory_file() as f:  # lzf: not a pipeline decoded here
        f.create_dataset("l", data=rows, chunks=(500,), compression="lzf", fletcher32=True)
        assert _decoded_here(f["l"].id) is None


def test_encoded_chunks_equal_what_hdf5_would_store():
    """Byte for byte where the compressor allows it: shuffle and Fletcher-32 only (deflate's
    bytes depend on the zlib build), and for deflate what HDF5 stores decompresses to what
    this module compresses."""
    rows = events(np.random.default_rng(2), 2500)
    for compression in (None, "gzip"):
        with memory_file() as f:
            writer = Writer(f, options=WriteOptions(compression=compression, event_chunk=1000))
            dsid = writer.chunked_dataset(f, "e", SWEEP_EVENT_DTYPE, len(rows), 1000)
            writer.write_rows(dsid, 0, rows)  # filtered by HDF5 itself
            filters = ChunkFilters.of(dsid)
            for start in range(0, len(rows), 1000):
                mask, theirs = dsid.read_direct_chunk((start,))
                ours = filters.encode(rows[start : start + 1000].view(np.uint8)).data
                assert mask == 0
                if compression is None:
                    assert ours == theirs
                else:
                    assert zlib.decompress(ours[:-4]) == zlib.decompress(theirs[:-4])
                    assert chunks.fletcher32(theirs[:-4]) == int.from_bytes(theirs[-4:], "little")


def test_the_pipeline_is_read_from_the_dataset():
    with memory_file() as f:
        writer = Writer(f, options=WriteOptions(compression_level=4))
        dsid = writer.chunked_dataset(f, "e", SWEEP_EVENT_DTYPE, 100000, 32768)
        assert ChunkFilters.of(dsid) == ChunkFilters(32768 * SWEEP_EVENT_DTYPE.itemsize, 49, 4)
        lzf = Writer(f, options=WriteOptions(compression="lzf"))
        assert ChunkFilters.of(lzf.chunked_dataset(f, "l", SWEEP_EVENT_DTYPE, 10, 10)) is None
        plain = f.create_dataset("p", shape=(10,), dtype="u1", chunks=(5,), compression="gzip")
        assert ChunkFilters.of(plain.id) is None  # no Fletcher-32: not reproduced
        contiguous = f.create_dataset("c", shape=(10,), dtype="u1")
        assert ChunkFilters.of(contiguous.id) is None


@settings(max_examples=60, deadline=None)
@given(st.binary(max_size=5000), st.integers(0, 9), st.integers(1, 40))
def test_every_deflate_level_gives_a_stream_zlib_itself_inflates(data, level, repeat):
    data = data * repeat  # repetitive as events are, and random
    stream = chunks.deflate(data, level)
    assert zlib.decompress(stream) == data  # what HDF5's deflate filter does
    assert chunks.inflate(stream) == data
    if level == 0 or level > 3:
        assert stream == zlib.compress(data, level)  # zlib's own above ISA-L's levels


def test_the_fast_deflate_is_isa_l_s_at_about_zlib_s_size():
    rows = shuffle(events(np.random.default_rng(5), 8000).tobytes(), 49)
    stream = chunks.deflate(rows, 1)
    assert stream == isal_zlib.compress(rows, 1)
    assert len(stream) < 1.25 * len(zlib.compress(rows, 1))


def test_a_chunk_that_does_not_decompress_to_its_data_is_refused(monkeypatch):
    filters = ChunkFilters(49 * 10, 49, 1)
    monkeypatch.setattr(chunks, "inflate", lambda data: b"something else")
    with pytest.raises(ChunkEncodingError):
        filters.encode(events(np.random.default_rng(3), 10).view(np.uint8))


def test_rows_beyond_a_chunk_are_refused():
    with pytest.raises(ValueError, match="do not fit"):
        ChunkFilters(49, 49, 1).encode(bytes(98))


# ---------------------------------------------------------------------------- the encoder
def pieces(rng, sizes):
    return [rng.integers(0, 4, n, dtype=np.uint8) for n in sizes]


def test_the_encoder_keeps_every_job_s_chunks_in_order():
    rng = np.random.default_rng(4)
    filters = ChunkFilters(4000, 8, 1)
    jobs = {f"b{k}": pieces(rng, [4000] * k + [8 * k]) for k in range(1, 6)}
    with ParallelEncoder(workers=3) as encoder:
        encoder.feed((key, filters, iter(p)) for key, p in jobs.items())
        for key, expected in jobs.items():
            got = list(encoder.chunks(key))
            assert [c.source_crc for c in got] == [zlib.crc32(p) for p in expected]
            assert [c.data for c in got] == [filters.encode(p).data for p in expected]


def test_the_encoder_hands_a_reading_error_to_the_writer():
    def failing():
        yield np.zeros(16, np.uint8)
        raise OSError("the spool is gone")

    filters = ChunkFilters(16, 0, 1)
    with ParallelEncoder(workers=2) as encoder:
        encoder.feed([("a", filters, failing()), ("b", filters, iter([np.zeros(16, np.uint8)]))])
        taken = encoder.chunks("a")
        next(taken)
        with pytest.raises(OSError, match="spool is gone"):
            next(taken)
        assert len(list(encoder.chunks("b"))) == 1


def test_jobs_must_be_taken_in_the_order_they_were_fed():
    filters = ChunkFilters(16, 0, None)
    with ParallelEncoder(workers=1) as encoder:
        encoder.feed([("a", filters, iter([])), ("b", filters, iter([]))])
        with pytest.raises(RuntimeError, match="out of order"):
            next(encoder.chunks("b"))


def test_the_encoder_reads_no_further_ahead_than_its_window():
    read = []

    def source(n):
        for k in range(n):
            read.append(k)
            yield np.full(1000, k % 251, np.uint8)

    filters = ChunkFilters(1000, 0, 1)
    with ParallelEncoder(workers=2, window=5000) as encoder:
        encoder.feed([("a", filters, source(50))])
        time.sleep(0.3)
        assert len(read) <= 6  # five in flight, and the one waiting for room
        assert len(list(encoder.chunks("a"))) == 50
    assert len(read) == 50


def test_closing_stops_a_reader_that_waits_for_room():
    filters = ChunkFilters(1000, 0, 1)
    encoder = ParallelEncoder(workers=1, window=1000)
    endless = (np.zeros(1000, np.uint8) for _ in iter(int, 1))
    encoder.feed([("a", filters, endless)])
    time.sleep(0.1)
    encoder.close()
    assert not any(t.name == "fieldcal-read" and t.is_alive() for t in threading.enumerate())


def test_without_the_optional_compressors_zlib_encodes_and_decodes(monkeypatch):
    rows = shuffle(events(np.random.default_rng(6), 4000).tobytes(), 49)
    monkeypatch.setattr(chunks, "isal_zlib", None)
    monkeypatch.setattr(chunks, "zlib_ng", None)
    monkeypatch.setattr(chunks, "_INFLATE_ERRORS", (zlib.error,))
    stream = chunks.deflate(rows, 1)
    assert stream == zlib.compress(rows, 1)
    assert chunks.inflate(stream) == rows
    filters = ChunkFilters(len(rows), 49, 1)
    stored = filters.encode(rows).data
    assert filters.decode(stored).tobytes() == rows
    damaged = bytearray(stored)
    damaged[10] ^= 0xFF
    assert filters.decode(bytes(damaged)) is None

"""The event spool: what was appended comes back; a torn or damaged tail never costs more."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.capture.events import SWEEP_EVENT_DTYPE
from core.project.errors import RecoveryError
from core.project.rawevents import InSpool, RawEvents
from core.project.spool import DISK_DTYPE, EventSpool, scan
from tests.core.project.fixtures import raw_block


def events(rng, n):
    out = np.zeros(n, SWEEP_EVENT_DTYPE)
    out["receiver"] = rng.integers(0, 8, n)
    out["revolution"] = np.arange(n)
    out["t0"] = rng.integers(0, 2**62, n)
    out["t1"] = rng.integers(-(2**62), 2**62, n)
    out["host_time"] = rng.normal(size=n)
    return out


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.lists(st.integers(0, 300), max_size=6), min_size=1, max_size=4),
    st.integers(0, 99),
)
def test_interleaved_blocks_come_back_exactly(tmp_path_factory, chunk_sizes, seed):
    rng = np.random.default_rng(seed)
    path = tmp_path_factory.mktemp("spool") / "s.spool"
    with EventSpool.create(path) as spool:
        writers = [spool.begin(1e8, f"port{i}", {"i": i}) for i in range(len(chunk_sizes))]
        sent = [[] for _ in chunk_sizes]
        # Interleave: the next chunk of every block in turn, as several captures would.
        for step in range(max(len(c) for c in chunk_sizes)):
            for i, sizes in enumerate(chunk_sizes):
                if step < len(sizes):
                    chunk = events(rng, sizes[step])
                    writers[i].append(chunk)
                    sent[i].append(chunk)
        handles = [RawEvents.from_spool(path, w.finish()) for w in writers]
    for i, raw in enumerate(handles):
        expected = np.concatenate(sent[i]) if sent[i] else np.zeros(0, SWEEP_EVENT_DTYPE)
        block = raw.load()
        assert block.events.tobytes() == expected.tobytes()
        assert raw.count == len(expected)
        assert (block.tick_hz, block.source, block.metadata) == (1e8, f"port{i}", {"i": i})
        # Streaming in fixed-size pieces gives the same events.
        pieces = list(raw.chunks(97))
        assert all(len(p) == 97 for p in pieces[:-1])
        joined = np.concatenate(pieces) if pieces else np.zeros(0, SWEEP_EVENT_DTYPE)
        assert joined.tobytes() == expected.tobytes()


def test_a_torn_tail_loses_only_the_unfinished_record(tmp_path):
    rng = np.random.default_rng(1)
    path = tmp_path / "s.spool"
    with EventSpool.create(path) as spool:
        first = spool.begin(1e8, "a")
        first.append(events(rng, 50))
        done = RawEvents.from_spool(path, first.finish())
        second = spool.begin(1e8, "b")
        second.append(events(rng, 20))
        second.append(events(rng, 30))
    full = path.read_bytes()
    last_record = 32 + 30 * DISK_DTYPE.itemsize
    intact_end = len(full) - last_record
    # Cut the file at every byte of the last record (a crash mid-write).
    for cut in range(intact_end, len(full), 7):
        path.write_bytes(full[:cut])
        blocks, end = scan(path)
        assert end == intact_end
        assert blocks[done.block_id].finished
        assert blocks[done.block_id].count == 50
        assert blocks[second.block_id].count == 20
        assert not blocks[second.block_id].finished
    assert done.load().events.shape == (50,)


def test_a_damaged_record_ends_the_readable_part_and_reading_its_block_says_so(tmp_path):
    rng = np.random.default_rng(2)
    path = tmp_path / "s.spool"
    with EventSpool.create(path) as spool:
        writer = spool.begin(1e8, "a")
        writer.append(events(rng, 10))
        writer.append(events(rng, 10))
        raw = RawEvents.from_spool(path, writer.finish())
    data = bytearray(path.read_bytes())
    first_data = raw.location.segments[0][0]
    data[first_data + 32 + 5] ^= 0x40  # one bit of the first chunk's payload
    path.write_bytes(bytes(data))
    blocks, _ = scan(path)
    assert blocks[raw.block_id].count == 0  # nothing after the damage is trusted
    with pytest.raises(RecoveryError, match="damaged"):
        raw.load()


def test_reopening_after_a_crash_appends_after_the_intact_part(tmp_path):
    rng = np.random.default_rng(3)
    path = tmp_path / "s.spool"
    spool = EventSpool.create(path)
    writer = spool.begin(1e8, "a")
    writer.append(events(rng, 40))
    raw = RawEvents.from_spool(path, writer.finish())
    half = spool.begin(1e8, "b")
    half.append(events(rng, 40))
    spool.close()
    path.write_bytes(path.read_bytes()[:-100])  # the crash tore the last chunk
    with EventSpool.open(path) as again:
        assert set(again.blocks()) == {raw.block_id, half.block_id}
        more = again.begin(1e8, "c")
        more.append(events(rng, 5))
        raw_c = RawEvents.from_spool(path, more.finish())
    assert raw.load().events.shape == (40,)
    assert raw_c.load().events.shape == (5,)
    blocks, _ = scan(path)
    assert blocks[half.block_id].count == 0
    assert blocks[raw_c.block_id].finished


def test_discarded_blocks_are_marked(tmp_path):
    with EventSpool.create(tmp_path / "s.spool") as spool:
        writer = spool.begin(1e8)
        writer.append(raw_block(np.random.default_rng(4)).events)
        writer.discard()
        with pytest.raises(ValueError, match="finished"):
            writer.append(raw_block(np.random.default_rng(4)).events)
    blocks, _ = scan(tmp_path / "s.spool")
    assert next(iter(blocks.values())).discarded


def test_files_that_are_not_spools_are_refused(tmp_path):
    (tmp_path / "x.spool").write_bytes(b"hello world, not a spool at all")
    with pytest.raises(RecoveryError, match="not a FieldCal event spool"):
        scan(tmp_path / "x.spool")
    with pytest.raises(RecoveryError, match="does not exist"):
        scan(tmp_path / "missing.spool")


def test_handles_know_their_segments(tmp_path):
    with EventSpool.create(tmp_path / "s.spool") as spool:
        writer = spool.begin(1e8)
        for n in (3, 4, 5):
            writer.append(events(np.random.default_rng(n), n))
        raw = RawEvents.from_spool(spool.path, writer.finish())
    assert isinstance(raw.location, InSpool)
    assert raw.location.segments[:, 1].tolist() == [3, 4, 5]
    assert not raw.location.segments.flags.writeable

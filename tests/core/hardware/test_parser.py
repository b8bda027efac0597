"""Incremental parser: resynchronisation, rejection by reason, and fuzzing (hypothesis).

The fuzz tests state the parser's contract: from any mixture of valid frames, garbage, cut
frames and corrupted frames, cut into chunks anywhere, it recovers every intact frame, in
order, and nothing else — and every byte is accounted for.
"""

import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.capture.events import MISSING_TICK, SWEEP_EVENT_DTYPE, empty_events
from core.hardware import protocol as p
from core.hardware.parser import REJECTION_REASONS, StreamParser

FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def make_events(rng, count, *, missing=0.1):
    events = empty_events(count)
    events["transmitter"] = rng.integers(0, 8, count)
    events["receiver"] = rng.integers(0, 2**16, count)
    events["revolution"] = rng.integers(0, 2**32, count, dtype=np.uint64)
    t0 = rng.integers(0, 2**62, dtype=np.int64) + np.sort(rng.integers(0, 10**8, count))
    events["t0"] = t0
    for name in ("t1", "t2", "t0_next"):
        value = t0 + rng.integers(-(2**31) + 1, 2**31, count)
        events[name] = np.where(rng.random(count) < missing, MISSING_TICK, value)
    events["quality"] = rng.integers(0, 256, count)
    events["flags"] = rng.integers(0, 256, count) & ~np.uint8(3)
    events["flags"] |= np.where(events["t1"] == MISSING_TICK, 1, 0).astype(np.uint8)
    events["flags"] |= np.where(events["t2"] == MISSING_TICK, 2, 0).astype(np.uint8)
    return events


def stamped(events, host_time):
    out = events.copy()
    out["host_time"] = host_time
    return out


def frame_with(version=p.PROTOCOL_VERSION, mtype=p.MessageType.STATUS, payload=b"", length=None):
    """A frame with a correct header check but chosen (possibly invalid) fields."""
    length = len(payload) if length is None else length
    head = struct.pack("<2sBBHH", p.SYNC, version, mtype, 0, length)
    head += p.crc16(head).to_bytes(2, "little")
    return head + payload + p.crc32(head + payload).to_bytes(4, "little")


def assert_accounted(parser):
    s = parser.statistics()
    assert s.bytes_received == s.bytes_in_frames + s.bytes_skipped + s.bytes_pending


STATUS = p.Status(10**12, True, 5, 0, 0.0, (p.TransmitterStatus(0, 2_000_000, 6),))


# ---------------------------------------------------------------- the basic contract
def test_events_round_trip_bit_exact_with_host_time():
    rng = np.random.default_rng(1)
    events = make_events(rng, 500)
    data, next_sequence = p.encode_sweep_blocks(events, 65530)
    assert next_sequence == (65530 + 7) % 65536  # 500 records in blocks of 81
    parser = StreamParser()
    result = parser.feed(data, host_time=1234.5)
    assert result.events.dtype == SWEEP_EVENT_DTYPE
    np.testing.assert_array_equal(result.events, stamped(events, 1234.5))
    stats = parser.statistics()
    assert (stats.frames, stats.events, stats.frames_lost, stats.rejected) == (7, 500, 0, 0)
    assert_accounted(parser)


def test_missing_flags_follow_missing_times_even_if_the_sender_forgot():
    events = empty_events(1)
    events["t0"] = 1000
    events["t2"] = 1500
    events["flags"] = 0  # t1 missing but FLAG_PLANE1_MISSING not set by the sender
    data, _ = p.encode_sweep_blocks(events, 0)
    out = StreamParser().feed(data).events
    assert out["t1"][0] == MISSING_TICK
    assert out["flags"][0] == 1


def test_byte_by_byte_feeding_gives_the_same_result():
    rng = np.random.default_rng(2)
    events = make_events(rng, 100)
    data, seq = p.encode_sweep_blocks(events, 0, max_records=9)
    data += p.encode_message(STATUS, seq)
    parser = StreamParser()
    got, messages = [], []
    for k in range(len(data)):
        r = parser.feed(data[k : k + 1], host_time=0.0)
        got.append(r.events)
        messages += r.messages
        if k < len(data) - 1:
            assert parser.statistics().bytes_skipped == 0
    np.testing.assert_array_equal(np.concatenate(got), stamped(events, 0.0))
    assert messages == [STATUS]


def test_split_at_every_byte_boundary():
    rng = np.random.default_rng(3)
    events = make_events(rng, 12)
    data, seq = p.encode_sweep_blocks(events, 0, max_records=5)
    data += p.encode_message(p.Ack(7, p.MessageType.START_STREAMING, p.AckResult.OK, 5, "ok"), seq)
    for cut in range(len(data) + 1):
        parser = StreamParser()
        a = parser.feed(data[:cut])
        b = parser.feed(data[cut:])
        np.testing.assert_array_equal(np.concatenate([a.events, b.events]), stamped(events, 0))
        assert len(a.messages + b.messages) == 1
        assert parser.statistics().rejected == 0


# ---------------------------------------------------------------- rejection reasons
def rejections_of(data, *, final=True):
    parser = StreamParser()
    parser.feed(data)
    if final:
        parser.flush()
    assert_accounted(parser)
    return parser, {k: v for k, v in parser.statistics().rejections.items() if v}


GOOD = p.encode_message(STATUS, 1)


def test_bad_frame_check():
    bad = bytearray(p.encode_message(STATUS, 0))
    bad[15] ^= 0x10  # inside the payload
    parser, rejected = rejections_of(bytes(bad) + GOOD)
    assert rejected == {"bad_crc": 1}
    assert parser.statistics().frames == 1


def test_bad_header_check():
    bad = bytearray(p.encode_message(STATUS, 0))
    bad[6] ^= 0x01  # the length: without the header check it would swallow the next frame
    parser = StreamParser()
    result = parser.feed(bytes(bad) + GOOD)
    assert result.messages == (STATUS,)  # found at once, without waiting for more bytes
    assert parser.statistics().rejections["bad_header_check"] == 1


def test_unsupported_version():
    _, rejected = rejections_of(frame_with(version=2, payload=b"\x00" * 8) + GOOD)
    assert rejected == {"bad_version": 1}


def test_oversized_frame():
    _, rejected = rejections_of(frame_with(length=p.MAX_PAYLOAD + 1)[:12] + GOOD)
    assert rejected == {"oversized": 1}


def test_frame_cut_short_by_the_next_frame_is_truncated():
    whole = p.encode_message(STATUS, 0)
    parser, rejected = rejections_of(whole[:20] + GOOD)
    assert rejected == {"truncated": 1}
    assert parser.statistics().frames == 1


def test_frame_cut_at_the_end_of_the_stream_is_truncated_on_flush():
    parser = StreamParser()
    parser.feed(GOOD + GOOD[:-3])
    assert parser.statistics().bytes_pending == len(GOOD) - 3
    parser.flush()
    assert parser.statistics().rejections["truncated"] == 1
    assert parser.statistics().bytes_pending == 0
    assert_accounted(parser)


def test_reset_drops_a_partial_frame_and_counts_it():
    parser = StreamParser()
    parser.feed(GOOD[:-1])
    parser.reset()
    assert parser.statistics().rejections["truncated"] == 1
    assert parser.feed(GOOD).messages == (STATUS,)
    assert_accounted(parser)


def test_reset_keeps_complete_frames_queued_behind_a_partial_header():
    """Issue 21 finding 6: reset() dropped the complete frames behind a cut frame's header,
    where flush() keeps them."""
    events = make_events(np.random.default_rng(4), 5, missing=0.0)
    block, _ = p.encode_sweep_blocks(events, 1)
    # The intact header of a 2 KiB block whose rest never came: it covers what follows.
    cut = frame_with(mtype=p.MessageType.SWEEP_BLOCK, length=2000)[: p.HEADER_SIZE + 5]
    parser = StreamParser()
    assert not parser.feed(cut + GOOD + block)  # held: the cut frame's length covers them
    result = parser.reset(host_time=7.0)
    assert result.messages == (STATUS,)
    np.testing.assert_array_equal(result.events, stamped(events, 7.0))
    stats = parser.statistics()
    assert stats.rejections["truncated"] == 1
    assert stats.bytes_pending == 0
    assert_accounted(parser)


def test_a_sender_that_restarted_while_the_port_was_closed_is_counted():
    """Issue 21 finding 6: the restart counter stayed at 0 because reset() forgot the last
    sequence number."""
    parser = StreamParser()
    parser.feed(b"".join(p.encode_message(STATUS, s) for s in (100, 101, 102)))
    parser.reset()
    parser.feed(b"".join(p.encode_message(STATUS, s) for s in (0, 1)))  # the device rebooted
    assert parser.statistics().sequence_restarts == parser.sequence_restarts == 1
    assert parser.statistics().frames_lost == 0
    parser.reset()
    parser.feed(p.encode_message(STATUS, 9))  # a link loss without a restart: frames lost
    assert parser.sequence_restarts == 1
    assert parser.statistics().frames_lost == 7


def test_unknown_type_is_counted_and_passed_on_for_an_answer():
    frame = frame_with(mtype=0x7E, payload=b"future")
    _, rejected = rejections_of(frame + GOOD)
    assert rejected == {"unknown_type": 1}
    result = StreamParser().feed(frame + GOOD)
    assert result.messages == (p.UnknownMessage(0x7E), STATUS)
    assert result.sequences == (0, 1)


@pytest.mark.parametrize(
    ("mtype", "payload"),
    [
        (p.MessageType.SWEEP_BLOCK, p.BLOCK_HEADER.pack(0, 25, 2) + b"\x00" * 25),  # 1 of 2
        (p.MessageType.SWEEP_BLOCK, p.BLOCK_HEADER.pack(0, 20, 1) + b"\x00" * 20),  # too small
        (p.MessageType.SWEEP_BLOCK, b"\x00" * 5),
        (p.MessageType.ACK, struct.pack("<HBBq", 1, 0x83, 9, 0) + b"\x00"),  # result 9
        (p.MessageType.ACK, struct.pack("<HBBq", 1, 0x83, 0, 0) + b"\x05ab"),  # short string
        (p.MessageType.DEVICE_INFO, b"\x01\x00" + struct.pack("<d", -1.0) + b"\x00" * 12),
        (p.MessageType.DEVICE_ERROR, struct.pack("<HB", 1, 0) + b"\x02\xff\xfe"),  # not UTF-8
        (p.MessageType.SET_RATE, b"\x00"),
    ],
)
def test_malformed_payloads_are_rejected(mtype, payload):
    parser, rejected = rejections_of(frame_with(mtype=mtype, payload=payload) + GOOD)
    assert rejected == {"malformed_payload": 1}
    assert parser.statistics().events == 0


def test_sequence_gaps_count_lost_frames_and_restarts():
    frames = [p.encode_message(STATUS, s) for s in (65534, 65535, 0, 3, 4, 0, 1)]
    parser = StreamParser()
    parser.feed(b"".join(frames))
    stats = parser.statistics()
    assert stats.frames_lost == 2  # 1 and 2 never arrived
    assert stats.sequence_restarts == 1  # 4 → 0
    assert stats.rejected == 0


def test_records_longer_than_version_1_are_read_by_their_first_25_bytes():
    events = make_events(np.random.default_rng(4), 3)
    wire = np.frombuffer(p.encode_sweep_blocks(events, 0)[0][10 + 11 : -4], p.WIRE_RECORD_DTYPE)
    longer = b"".join(r.tobytes() + b"\xee" * 7 for r in wire)
    payload = p.BLOCK_HEADER.pack(int(events["t0"].min()), 32, 3) + longer
    frame = p.encode_frame(p.MessageType.SWEEP_BLOCK, payload, 0)
    np.testing.assert_array_equal(StreamParser().feed(frame).events, stamped(events, 0.0))


# ---------------------------------------------------------------- fuzzing
@FUZZ
@given(st.binary(max_size=4000), st.integers(1, 500))
def test_random_bytes_never_raise_and_invent_nothing(data, chunk):
    parser = StreamParser()
    found = 0
    for k in range(0, len(data), chunk):
        r = parser.feed(data[k : k + chunk])
        found += len(r.events) + len(r.messages)
    r = parser.flush()
    found += len(r.events) + len(r.messages)
    assert found == 0
    stats = parser.statistics()
    assert stats.bytes_skipped == len(data)
    assert_accounted(parser)


@st.composite
def messages(draw):
    kind = draw(st.sampled_from(["events", "status", "ack", "info", "error"]))
    text = st.text(max_size=40).filter(lambda s: len(s.encode()) <= 255)
    if kind == "events":
        seed = draw(st.integers(0, 2**32 - 1))
        return make_events(np.random.default_rng(seed), draw(st.integers(1, 100)))
    if kind == "status":
        return STATUS
    if kind == "ack":
        return p.Ack(draw(st.integers(0, 65535)), 0x83, p.AckResult.BUSY, 42, draw(text))
    if kind == "info":
        return p.DeviceInfo(draw(text), draw(text), draw(text), 1e8, 16, 8, True, 25.0, 3)
    return p.DeviceErrorMessage(1, p.Severity.WARNING, draw(text))


def encode_item(item, sequence):
    if isinstance(item, np.ndarray):
        return p.encode_sweep_blocks(item, sequence, max_records=40)
    return p.encode_message(item, sequence), sequence + 1


def cut_frame(frame, at):
    # At least the 4 check bytes are cut off. With fewer, the next frame's first bytes may
    # complete the frame correctly (its last byte was 0xA5, say) — then it *is* a frame.
    return frame[: min(at, len(frame) - 4)]


@st.composite
def streams(draw):
    """(stream bytes, the items it carries, chunk sizes): frames with junk between them."""
    items = draw(st.lists(messages(), min_size=1, max_size=8))
    parts = []
    sequence = draw(st.integers(0, 65535))
    for item in items:
        junk = draw(
            st.one_of(
                st.just(b""),
                st.binary(max_size=300),
                st.binary(max_size=20).map(lambda b: p.SYNC + b),  # false sync
                # a frame cut off (a device reset mid-frame)
                st.tuples(st.binary(min_size=1, max_size=50), st.integers(1, 40)).map(
                    lambda t: cut_frame(p.encode_frame(p.MessageType.DEVICE_ERROR, t[0], 0), t[1])
                ),
            )
        )
        data, sequence = encode_item(item, sequence)
        parts += [junk, data]
    parts.append(draw(st.binary(max_size=50)))
    chunks = draw(st.lists(st.integers(1, 700), min_size=1, max_size=30))
    return b"".join(parts), items, chunks


def feed_in_chunks(parser, data, chunks):
    events, found = [], []
    k = 0
    i = 0
    while k < len(data):
        size = chunks[i % len(chunks)]
        r = parser.feed(data[k : k + size])
        events.append(r.events)
        found += r.messages
        k += size
        i += 1
    r = parser.flush()
    events.append(r.events)
    found += r.messages
    return np.concatenate(events), found


def expected(items):
    events = [stamped(i, 0.0) for i in items if isinstance(i, np.ndarray)]
    others = [i for i in items if not isinstance(i, np.ndarray)]
    return (np.concatenate(events) if events else np.zeros(0, SWEEP_EVENT_DTYPE)), others


@FUZZ
@given(streams())
def test_valid_frames_among_garbage_are_all_recovered_and_none_invented(stream):
    data, items, chunks = stream
    parser = StreamParser()
    events, found = feed_in_chunks(parser, data, chunks)
    want_events, want_messages = expected(items)
    np.testing.assert_array_equal(events, want_events)
    assert found == want_messages
    assert_accounted(parser)
    assert parser.statistics().bytes_pending == 0


@FUZZ
@given(streams(), st.data())
def test_a_corrupted_frame_loses_only_itself(stream, data):
    """Flip bits in one frame: its content disappears, every other frame is recovered."""
    _, items, chunks = stream
    sequence = 0
    encoded = []
    for item in items:
        frame, sequence = encode_item(item, sequence)
        encoded.append(frame)
    victim = data.draw(st.integers(0, len(items) - 1))
    frame = bytearray(encoded[victim])
    bits = data.draw(st.lists(st.integers(0, len(frame) * 8 - 1), min_size=1, max_size=3))
    for bit in set(bits):
        frame[bit // 8] ^= 1 << (bit % 8)
    encoded[victim] = bytes(frame)
    if isinstance(items[victim], np.ndarray) and len(items[victim]) > 40:
        # Several blocks: find which were hit, the others survive.
        blocks = [items[victim][k : k + 40] for k in range(0, len(items[victim]), 40)]
        sizes = [len(p.encode_sweep_blocks(b, 0)[0]) for b in blocks]
        edges = np.cumsum([0, *sizes])
        hit = {int(np.searchsorted(edges, b // 8, side="right") - 1) for b in bits}
        survivors = [b for k, b in enumerate(blocks) if k not in hit]
        kept = [*items[:victim], *survivors, *items[victim + 1 :]]
    else:
        kept = [*items[:victim], *items[victim + 1 :]]
    parser = StreamParser()
    events, found = feed_in_chunks(parser, b"".join(encoded), chunks)
    want_events, want_messages = expected(kept)
    np.testing.assert_array_equal(events, want_events)
    assert found == want_messages
    stats = parser.statistics()
    # The loss is never silent: counted by reason — or, with its sync destroyed, the frame
    # is indistinguishable from garbage and its bytes are counted as skipped.
    assert stats.bytes_skipped > 0
    if not any(b < 16 for b in bits):
        assert stats.rejected >= 1
    assert set(stats.rejections) == set(REJECTION_REASONS)
    assert_accounted(parser)

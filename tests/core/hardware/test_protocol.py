"""Protocol: checksums against the catalogue, the documented examples and sizing table, round
trips of every message."""

import pathlib
import re
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.capture.events import MISSING_TICK, empty_events
from core.hardware import protocol as p
from core.hardware.parser import StreamParser

DOC = (pathlib.Path(__file__).parents[3] / "docs" / "receiver-protocol.md").read_text()


def test_checksums_match_the_catalogue_check_values():
    # The check values of the CRC catalogue (Williams / reveng) for ASCII "123456789".
    assert p.crc16(b"123456789") == 0x31C3
    assert p.crc32(b"123456789") == 0xCBF43926


def doc_example(title):
    """The hex dump that follows the paragraph starting with ``title``."""
    after = DOC[DOC.index(title) :]
    block = re.search(r"\n\n((?:    [0-9a-f ]+\n)+)", after).group(1)
    return bytes.fromhex(block.replace("\n", " "))


def test_documented_command_and_ack_examples():
    start = doc_example("START_STREAMING, host sequence 7")
    assert start == p.encode_message(p.Command(p.MessageType.START_STREAMING), 7)
    ack = doc_example("Its ACK, device sequence 42")
    parsed = StreamParser().feed(ack).messages
    assert parsed == (p.Ack(7, p.MessageType.START_STREAMING, p.AckResult.OK, 123456789, ""),)
    rate = doc_example("SET_RATE 10 Hz, host sequence 8")
    assert StreamParser().feed(rate).messages == (p.SetRate(10.0),)


def test_documented_sweep_block_example():
    events = StreamParser().feed(doc_example("A SWEEP_BLOCK, device sequence 43"), 1.0).events
    assert events["receiver"].tolist() == [3, 4]
    assert events["revolution"].tolist() == [1000, 1000]
    assert events["t0"].tolist() == [500_000_000, 500_000_004]
    assert events["t1"].tolist() == [500_500_000, MISSING_TICK]
    assert events["t2"].tolist() == [501_200_000, 501_200_010]
    assert events["t0_next"].tolist() == [502_000_001, 502_000_003]
    assert events["flags"].tolist() == [0, 1]
    assert events["quality"].tolist() == [200, 180]


def test_documented_frame_layout_and_sizes():
    frame = p.encode_message(p.SetRate(10.0), 8)
    assert frame[:2] == bytes.fromhex("a55a")
    assert len(frame) == p.FRAME_OVERHEAD + 4 == 18
    assert p.WIRE_RECORD_SIZE == 25
    assert p.MAX_RECORDS_PER_BLOCK == 81
    assert int.from_bytes(frame[8:10], "little") == p.crc16(frame[:8])
    assert int.from_bytes(frame[-4:], "little") == p.crc32(frame[:-4])


def test_sizing_table_in_the_document_is_what_link_budget_computes():
    rows = re.findall(r"^\| (\d+) × (\d+) × (\d+) \| (.+) \|$", DOC, flags=re.MULTILINE)
    assert len(rows) == 4
    bauds = (460_800, 921_600, 2_000_000, 3_000_000)
    for tx, rx, hz, rest in rows:
        cells = [c.strip() for c in rest.split("|")]
        budget = p.link_budget(int(tx), int(rx), float(hz))
        assert float(cells[0]) == budget.events_per_s
        assert int(cells[1]) == round(budget.bytes_per_s)
        assert int(cells[2]) == round(budget.baud_needed)
        loads = [int(c.rstrip(" %")) for c in cells[3:]]
        assert loads == [round(100 * budget.utilization(b)) for b in bauds]
    # The design maximum by hand: 6400 events × 25 B + 100 blocks × 25 B + STATUS.
    big = p.link_budget(8, 16, 50)
    assert big.bytes_per_s == pytest.approx(6400 * 25 + 100 * 25 + (14 + 22) + 8 * 6, abs=0.5)
    # The claim that SET_RATE 20 Hz fits 8 × 16 into 921 600 Bd at 72 %.
    assert round(100 * p.link_budget(8, 16, 20).utilization(921_600)) == 72


texts = st.text(max_size=60).filter(lambda s: len(s.encode()) <= 255)
f32 = st.floats(0, 1e6, width=32)


@settings(max_examples=200, deadline=None)
@given(
    st.one_of(
        st.builds(
            p.DeviceInfo,
            texts,
            texts,
            texts,
            st.floats(1.0, 1e10),
            st.integers(0, 65535),
            st.integers(0, 255),
            st.booleans(),
            f32,
            st.integers(0, 255),
        ),
        st.builds(
            p.Status,
            st.integers(-(2**63), 2**63 - 1),
            st.booleans(),
            st.integers(0, 2**32 - 1),
            st.integers(0, 2**32 - 1),
            f32,
            st.lists(
                st.builds(
                    p.TransmitterStatus,
                    st.integers(0, 255),
                    st.integers(0, 2**32 - 1),
                    st.integers(0, 255),
                ),
                max_size=8,
            ).map(tuple),
        ),
        st.builds(p.DeviceErrorMessage, st.integers(0, 65535), st.sampled_from(p.Severity), texts),
        st.builds(
            p.Ack,
            st.integers(0, 65535),
            st.integers(0, 255),
            st.sampled_from(p.AckResult),
            st.integers(-(2**63), 2**63 - 1),
            texts,
        ),
        st.builds(
            p.Command,
            st.sampled_from(
                [
                    p.MessageType.QUERY_INFO,
                    p.MessageType.QUERY_STATUS,
                    p.MessageType.START_STREAMING,
                    p.MessageType.STOP_STREAMING,
                ]
            ),
        ),
        st.builds(p.SetRate, f32),
        st.builds(
            p.SetPosture,
            st.tuples(*[st.floats(-4, 4)] * 3),
            st.tuples(*[st.floats(-1e5, 1e5)] * 3),
        ),
    ),
    st.integers(0, 2**20),
)
def test_every_message_round_trips(message, sequence):
    frame = p.encode_message(message, sequence)
    assert frame[4:6] == (sequence % 65536).to_bytes(2, "little")
    assert StreamParser().feed(frame).messages == (message,)


def test_trailing_fields_of_a_later_minor_version_are_ignored():
    info = p.DeviceInfo("FC-R16", "2.1.0", "FCR001234", 100e6, 16, 8, boot_count=7)
    mtype, payload = p.encode_payload(info)
    frame = p.encode_frame(mtype, payload + b"\x01\x02new fields", 0)
    assert StreamParser().feed(frame).messages == (info,)


def test_the_boot_counter_of_protocol_1_1_and_a_1_0_hello_without_it():
    """Issue 21 finding 6: DEVICE_INFO 1.1 appends a u32 boot counter after the strings; a
    1.0 hello (no counter, or trailing bytes a 1.0 device never meant as one) reads as None."""
    info = p.DeviceInfo("FC-R16", "2.1.0", "FCR001234", 100e6, 16, 8, boot_count=2**32 - 1)
    mtype, payload = p.encode_payload(info)
    assert payload[-4:] == b"\xff\xff\xff\xff"
    assert StreamParser().feed(p.encode_frame(mtype, payload, 0)).messages == (info,)
    old = replace(info, protocol_minor=0, boot_count=None)
    mtype, payload = p.encode_payload(old)
    assert len(payload) == len(p.encode_payload(info)[1]) - 4
    assert StreamParser().feed(p.encode_frame(mtype, payload, 0)).messages == (old,)
    extra = p.encode_frame(mtype, payload + b"\x05\x00\x00\x00", 0)
    assert StreamParser().feed(extra).messages[0].boot_count is None


@settings(max_examples=300, deadline=None)
@given(
    st.one_of(
        st.floats(allow_nan=False, allow_infinity=False).filter(lambda x: abs(x) > 3.5e38),
        st.text(max_size=5),
        st.binary(max_size=5),
        st.booleans(),
        st.none(),
        st.lists(st.floats(), max_size=3),
    )
)
def test_a_rate_the_wire_cannot_carry_is_a_protocol_error(value):
    """Issue 21 finding 8: SET_RATE 1e40 raised OverflowError, "10" struct.error."""
    with pytest.raises(p.ProtocolError, match="report_hz"):
        p.encode_payload(p.SetRate(value))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(), max_size=6), st.lists(st.floats(), max_size=6))
def test_a_posture_of_the_wrong_length_is_a_protocol_error(rotvec, translation):
    message = p.SetPosture(tuple(rotvec), tuple(translation))
    if len(rotvec) == len(translation) == 3:
        assert StreamParser().feed(p.encode_message(message, 0)).messages[0] is not None
    else:
        with pytest.raises(p.ProtocolError, match="posture"):
            p.encode_payload(message)


def test_encoder_refuses_what_the_wire_cannot_carry():
    events = empty_events(2)
    events["t0"] = [0, 2**31 + 5]  # two strobes 21 s apart in one block
    with pytest.raises(p.ProtocolError, match="2³¹"):
        p.encode_sweep_blocks(events, 0)
    p.encode_sweep_blocks(events, 0, max_records=1)  # one per block is fine
    events = empty_events(1)
    events["t0"] = 0
    events["t1"] = -(2**31)  # would read back as "missing"
    with pytest.raises(p.ProtocolError):
        p.encode_sweep_blocks(events, 0)
    events["t1"] = MISSING_TICK
    events["t0"] = MISSING_TICK
    with pytest.raises(p.ProtocolError, match="strobe"):
        p.encode_sweep_blocks(events, 0)
    with pytest.raises(p.ProtocolError, match="255 bytes"):
        p.encode_message(p.DeviceErrorMessage(1, p.Severity.INFO, "x" * 256), 0)
    with pytest.raises(p.ProtocolError, match="exceeds"):
        p.encode_frame(p.MessageType.DEVICE_ERROR, b"\x00" * (p.MAX_PAYLOAD + 1), 0)


def test_blocks_are_split_at_the_record_limit():
    events = empty_events(200)
    events["t0"] = np.arange(200) * 1000
    data, next_sequence = p.encode_sweep_blocks(events, 10)
    assert next_sequence == 13
    parser = StreamParser()
    out = parser.feed(data).events
    assert parser.statistics().frames == 3
    np.testing.assert_array_equal(out["t0"], events["t0"])

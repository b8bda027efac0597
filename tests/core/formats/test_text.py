"""The one delimited-text reader: files, lines, fields, quoting and sniffing (issue 16, 21)."""

import os

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.errors import InputError
from core.formats import text
from core.network.frames import read_known_distances


def test_fields_are_split_with_quotes_under_every_delimiter():
    assert text.split_fields('"a,b", 1.5 ,"say ""hi"""', ",") == ["a,b", "1.5", 'say "hi"']
    assert text.split_fields('"P 1"   1.5\t"x ""y"""  z', " ") == ["P 1", "1.5", 'x "y"', "z"]
    assert text.split_fields("a;;b", ";") == ["a", "", "b"]
    assert text.split_fields("", ",") == []


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.text(
            alphabet=st.characters(blacklist_categories=("Cc", "Cs", "Zl", "Zp")), max_size=12
        ).map(str.strip),
        min_size=1,
        max_size=6,
    ),
    st.sampled_from(list(text.DELIMITERS)),
)
def test_quoted_fields_read_back_exactly(fields, delimiter):
    line = text.format_line(fields, delimiter, quoted=set(range(len(fields))))
    assert text.split_fields(line, delimiter) == fields
    assert not text.is_comment(line)


def test_lines_are_sorted_by_kind_and_an_overlong_line_refuses_the_text():
    lines = text.split_lines("# units: mm\n\nA,1,2,3\nB\x01,1,2,3\n// note\n")
    assert lines.count == 5
    assert [n for n, _ in lines.content] == [3]
    assert [n for n, _ in lines.comments] == [1, 5]
    assert [n for n, _ in lines.unreadable] == [4]
    assert lines.blank == 1
    assert text.stated_unit(lines.comments) == "mm"
    with pytest.raises(InputError, match=r"Line 2 of f\.csv is 131,073 characters"):
        text.split_lines("ok\n" + "x" * (text.MAX_LINE_CHARS + 1), source="f.csv")


def test_the_sniffers_serve_both_line_shapes():
    points = [(1, "A;1,5;2,5;3,5"), (2, "B;4,5;5,5;6,5;pin")]
    assert text.sniff_delimiter(points, slice(1, 4), min_fields=4, usual_fields=6) == ";"
    assert text.sniff_decimal(points, ";", slice(1, 4)) == ","
    distances = [(1, "R1\tR2\t400.25"), (2, "R2\tR3\t300.5\t0.01")]
    shape = {"numeric": slice(2, 3), "min_fields": 3, "max_fields": 4}
    assert text.sniff_delimiter(distances, **shape) == "\t"
    assert text.sniff_decimal(distances, "\t", slice(2, 4)) == "."
    assert text.sniff_delimiter([(1, "no numbers here")], **shape) == ","
    assert text.sniff_decimal(points, ",", slice(1, 4)) == "."  # commas separate: points


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no named pipes here")
def test_files_that_are_no_files_are_refused_for_distances_too(tmp_path):
    fifo = tmp_path / "bars.csv"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="pipe"):
        read_known_distances(fifo, ("R1", "R2"))
    big = tmp_path / "big.csv"
    with open(big, "wb") as f:
        f.truncate(10 * 1024 * 1024 + 1)
    with pytest.raises(InputError, match="larger than 10 MB"):
        read_known_distances(big, ("R1", "R2"))
    with pytest.raises(InputError, match="Cannot read"):
        text.read_text_file(tmp_path / "none.csv", max_bytes=10, what="points")

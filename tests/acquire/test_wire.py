"""The wire parser and line splitter (bayescal.wire): pure functions, no port."""

from __future__ import annotations

import numpy as np
import pytest

from bayescal.acquire.wire import (
    MAX_LINE_BYTES,
    Fragment,
    LineSplitter,
    Rejection,
    Row,
    default_layout,
    iter_lines,
    layout_from_array,
    parse_line,
    split_fields,
    validate_acquisition,
)
from bayescal.errors import InputError
from bayescal.io.arrayfile import read_array

SENSORS = ("s1", "s2")
VALS = [1.5, -2.25, 3.0, 40000.0, -1e3, 2.5e-3]


def line(vals, sep=","):
    return sep.join(repr(v) for v in vals).encode()


@pytest.fixture
def layout():
    return default_layout(SENSORS)


def test_default_layout_without_time_stamp(layout):
    row = parse_line(line(VALS), layout)
    assert isinstance(row, Row)
    assert row.t is None and row.f_ref is None
    assert row.values == tuple(VALS)
    assert row.n_fields == 6


def test_default_layout_with_time_stamp(layout):
    row = parse_line(line([12.5, *VALS]), layout)
    assert isinstance(row, Row)
    assert row.t == 12.5
    assert row.values == tuple(VALS)
    assert layout.has_time(7) and not layout.has_time(6)


@pytest.mark.parametrize("text", [
    "1.5,-2.25,3,40000,-1000,0.0025",
    "1.5 -2.25 3 40000 -1000 0.0025",
    "1.5\t-2.25\t3\t40000\t-1000\t0.0025",
    "1.5, -2.25 ,3 ,\t40000,-1e3,2.5E-3",
    "  1.5  -2.25\t 3 40000 -1000 0.0025  ",
    "1.5,-2.25,3,40000,-1000,0.0025,",
    "+1.5,-2.25,3.,4e4,-1000,.0025",
])
def test_separators_and_number_forms(layout, text):
    row = parse_line(text.encode(), layout)
    assert isinstance(row, Row), row
    assert np.allclose(row.values, VALS)


def test_str_input_is_accepted(layout):
    assert parse_line("1 2 3 4 5 6", layout).values == (1, 2, 3, 4, 5, 6)


def test_split_fields_keeps_empty_fields():
    assert split_fields("1,,2") == ["1", "", "2"]
    assert split_fields(" 1 , 2 ,") == ["1", "2"]
    assert split_fields("   ") == []


@pytest.mark.parametrize("raw, code, words", [
    (b"1.5,,3,4,5,6", "not-numeric", "empty field"),
    (b",1.5,2,3,4,5,6", "not-numeric", "empty field"),
    (b"MAG-4 firmware 1.2 ready", "not-numeric", "'MAG-4'"),
    (b"t,s1_x,s1_y,s1_z,s2_x,s2_y,s2_z", "not-numeric", "not a number"),
    (b"1,2,3,4,5", "field-count", "5 fields, expected 6"),
    (b"1,2,3,4,5,6,7,8", "field-count", "8 fields"),
    (b"1,2,3,nan,5,6", "non-finite", "NaN in column s2_x"),
    (b"1,2,3,4,5,-inf", "non-finite", "infinite value in column s2_z"),
    (b"NaN,1,2,3,4,5,6", "non-finite", "NaN in column t"),
    (b"1,2,3,4,5,6\xff\xfe", "not-text", "0xff"),
    (b"\x00\x01\x02", "not-numeric", "not a number"),
    (b"1_0,2,3,4,5,6", "not-numeric", "'1_0'"),
    (b"1,2,3,0x10,5,6", "not-numeric", "column s2_x"),
    (b"", "field-count", "blank"),
])
def test_rejections_say_why(layout, raw, code, words):
    res = parse_line(raw, layout)
    assert isinstance(res, Rejection), res
    assert res.code == code
    assert words in res.reason


def test_too_long_line_is_rejected(layout):
    res = parse_line(b"1," * (MAX_LINE_BYTES // 2 + 1), layout)
    assert res.code == "too-long"


def test_fragment_is_rejected_with_its_reason(layout):
    res = parse_line(Fragment(line(VALS), "partial", "cut"), layout)
    assert res == Rejection("partial", "cut")


def test_locked_layout_rejects_the_other_count(layout):
    locked = layout.locked(7)
    assert isinstance(parse_line(line([0.1, *VALS]), locked), Row)
    res = parse_line(line(VALS), locked)
    assert res.code == "field-count" and "expected 7 (t + 3 x 2 sensors)" in res.reason


def test_acquisition_mapping_and_scale():
    table = {"columns": ["s2_z", "-", "t", "s1_x", "s1_y", "s1_z", "s2_x", "s2_y", "F_ref"],
             "scale_nT": 0.5}
    lay = validate_acquisition(table, SENSORS)
    row = parse_line(b"60 99.9 7.25 10 20 30 40 50 54000.5", lay)
    assert row.t == 7.25
    assert row.values == (5.0, 10.0, 15.0, 20.0, 25.0, 30.0)
    assert row.f_ref == 54000.5  # F_ref is in nT already, not scaled
    assert lay.output_columns(9) == ["t", "s1_x", "s1_y", "s1_z", "s2_x", "s2_y", "s2_z", "F_ref"]
    assert parse_line(b"60 99.9 7.25 10 20 30 40 50", lay).code == "field-count"


def test_acquisition_scale_without_columns_keeps_default_layout():
    lay = validate_acquisition({"scale_nT": 10}, SENSORS)
    assert parse_line(line(VALS), lay).values == tuple(10 * v for v in VALS)
    assert parse_line(line([1.0, *VALS]), lay).t == 1.0


def test_scaled_overflow_is_rejected():
    lay = validate_acquisition({"scale_nT": 1e300}, SENSORS)
    assert parse_line(b"1e10 1 1 1 1 1", lay).code == "non-finite"


@pytest.mark.parametrize("table, words", [
    ({"colums": ["t"]}, "unknown key 'colums' in [acquisition]"),
    ({"scale_nT": 0}, "scale_nT must be a positive number"),
    ({"scale_nT": -1.0}, "scale_nT must be a positive number"),
    ({"scale_nT": "1"}, "scale_nT must be a positive number"),
    ({"scale_nT": True}, "scale_nT must be a positive number"),
    ({"scale_nT": float("nan")}, "scale_nT must be a positive number"),
    ({"columns": "t,s1_x"}, "must be a list"),
    ({"columns": []}, "must be a list"),
    ({"columns": ["t", "s1_x", "s1_y", "s1_z", "s3_x", "s2_x", "s2_y", "s2_z"]},
     "'s3_x' is not a column of this array"),
    ({"columns": ["t", "s1_x", "s1_y", "s1_z", "s2_x", "s2_y"]}, "lack s2_z"),
    ({"columns": ["s1_x", "s1_y", "s1_z", "s2_x", "s2_y", "s2_z", "s1_x"]}, "'s1_x' appears twice"),
    ({"columns": ["t", "t", "s1_x", "s1_y", "s1_z", "s2_x", "s2_y", "s2_z"]}, "'t' appears twice"),
])
def test_acquisition_table_errors(table, words):
    with pytest.raises(InputError) as exc:
        validate_acquisition(table, SENSORS, "arr.toml")
    assert words in str(exc.value)
    assert str(exc.value).startswith("arr.toml: ")


ARRAY_TOML = """
name = "two"
[field]
total_nT = 50000.0
[[sensors]]
name = "s1"
[[sensors]]
name = "s2"
[acquisition]
{acq}
"""


def test_layout_from_array_file_names_the_file(tmp_path):
    p = tmp_path / "two.toml"
    p.write_text(ARRAY_TOML.format(acq='columns = ["s1_x", "s1_y", "s1_z", "s2_x", "s2_y"]'))
    with pytest.raises(InputError) as exc:
        layout_from_array(read_array(p))
    assert str(p) in str(exc.value) and "lack s2_z" in str(exc.value)
    p.write_text(ARRAY_TOML.format(acq="scale_nT = 0.1\nbaud = 9600"))
    with pytest.raises(InputError, match="unknown key 'baud'"):
        layout_from_array(read_array(p))
    p.write_text(ARRAY_TOML.format(acq="scale_nT = 0.1"))
    lay = layout_from_array(read_array(p))
    assert lay.scale_nT == 0.1 and sorted(lay.by_count) == [6, 7]


def test_array_without_acquisition_gets_the_default():
    lay = layout_from_array(read_array("data/cross4-demo.toml"))
    assert sorted(lay.by_count) == [12, 13]
    assert lay.by_count[13][0] == "t"


# ---- splitting byte chunks into lines ----

LINES = [b"1,2,3", b"4 5 6", b"\xff\xfejunk", b"7\t8\t9", b"last"]


@pytest.mark.parametrize("eol", [b"\n", b"\r\n", b"\r"])
def test_splitter_line_ends(eol):
    data = eol.join(LINES) + eol
    assert list(iter_lines([data])) == LINES


def test_splitter_mixed_line_ends_and_blank_lines():
    data = b"\r\n\r\na\rb\n\nc\r\n  \r\nd\n"
    assert list(iter_lines([data])) == [b"a", b"b", b"c", b"d"]


def test_splitter_crlf_split_across_chunks_gives_no_blank_line():
    sp = LineSplitter()
    assert sp.feed(b"1,2,3\r") == [b"1,2,3"]
    assert sp.feed(b"\n4,5,6\r") == [b"4,5,6"]
    assert sp.feed(b"\n") == []


@pytest.mark.parametrize("seed", range(5))
def test_splitter_arbitrary_chunk_boundaries(seed):
    rng = np.random.default_rng(seed)
    lines = [bytes(rng.integers(0x20, 0x7f, rng.integers(1, 60)).astype(np.uint8)).strip() or b"x"
             for _ in range(200)]
    eols = [(b"\n", b"\r\n", b"\r")[k] for k in rng.integers(0, 3, len(lines))]
    data = b"".join(ln + e for ln, e in zip(lines, eols, strict=True))
    cuts = np.sort(rng.integers(0, len(data), 150))
    chunks = [data[a:b] for a, b in zip([0, *cuts], [*cuts, len(data)], strict=True)]
    assert b"".join(chunks) == data
    assert list(iter_lines(chunks)) == lines
    one_byte = [data[i:i + 1] for i in range(len(data))]
    assert list(iter_lines(one_byte)) == lines


def test_splitter_partial_first_line():
    sp = LineSplitter(first_partial=True)
    out = sp.feed(b"3.4,5.6\n1,2,3\n")
    assert isinstance(out[0], Fragment) and out[0].code == "partial"
    assert bytes(out[0]) == b"3.4,5.6"
    assert out[1] == b"1,2,3" and not isinstance(out[1], Fragment)


def test_splitter_partial_first_line_across_chunks_and_leading_eol():
    sp = LineSplitter(first_partial=True)
    assert sp.feed(b"3.") == []
    out = sp.feed(b"4\n5\n")
    assert out[0].code == "partial" and bytes(out[0]) == b"3.4" and out[1] == b"5"
    sp = LineSplitter(first_partial=True)  # a line end first: the next line is whole
    assert sp.feed(b"\r\n1,2\n") == [b"1,2"]
    assert not isinstance(sp.feed(b"3\n")[0], Fragment)


def test_splitter_flush_returns_partial_last_line():
    sp = LineSplitter()
    assert sp.feed(b"1,2,3\n4,5") == [b"1,2,3"]
    assert sp.pending == 3
    out = sp.flush()
    assert len(out) == 1 and out[0].code == "partial" and bytes(out[0]) == b"4,5"
    assert sp.flush() == []


def test_splitter_overlong_line_is_cut_once_and_counted():
    sp = LineSplitter(max_line=16)
    out = sp.feed(b"x" * 10)
    out += sp.feed(b"y" * 30)
    out += sp.feed(b"z" * 5 + b"\n1,2,3\n")
    assert len(out) == 2
    assert isinstance(out[0], Fragment) and out[0].code == "too-long"
    assert bytes(out[0]) == b"x" * 10 + b"y" * 6 and "45 bytes" in out[0].reason
    assert out[1] == b"1,2,3"


def test_non_utf8_junk_lines_are_kept_and_rejected(layout):
    rng = np.random.default_rng(3)
    junk = bytes(rng.integers(0x80, 0x100, 50).astype(np.uint8))
    data = junk + b"\n" + line(VALS) + b"\n"
    lines = list(iter_lines([data[:7], data[7:]]))
    assert lines[0] == junk
    assert parse_line(lines[0], layout).code == "not-text"
    assert isinstance(parse_line(lines[1], layout), Row)

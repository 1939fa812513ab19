"""Chunked reading and fast writing of recordings (bayescal.io.stream)."""

import numpy as np
import pytest

from bayescal.errors import InputError
from bayescal.io.recording import read_recording
from bayescal.io.stream import (
    ChunkWriter,
    SurveyReader,
    exact_decimals,
    format_block,
    parse_block,
)

HEAD = "# bayescal-recording: 1\n# array: a\nt,s1_x,s1_y,s1_z,note\n"


def rows(n, seed=0):
    rng = np.random.default_rng(seed)
    v = np.round(rng.normal(0, 3e4, (n, 3)), 2)
    return "".join(f"{k / 10:.1f},{a:.2f},{b:.2f},{c:.2f},{k % 7}\n" for k, (a, b, c) in
                   enumerate(v)), v


def read_all(path, block_rows, skip_bad=False):
    r = SurveyReader(path, block_rows=block_rows)
    chunks = [parse_block(b, r.header, r.sensors, r.path, skip_bad, r.saturation)
              for b in r.blocks()]
    return r, chunks


@pytest.mark.parametrize("d", [0, 1, 2, 3, 5, 6])
def test_format_block_writes_the_rounded_value(d):
    rng = np.random.default_rng(d)
    v = rng.normal(0, 3e3, (3000, 3)) * rng.choice([1e-4, 1.0, 100.0], (3000, 3))
    v[:4, 0] = [0.0, -0.0, -1e-9, 999999.0]
    text = format_block(list(v.T), [d] * 3).decode()
    back = np.loadtxt(text.splitlines(), delimiter=",")
    np.testing.assert_allclose(back, v, rtol=0, atol=0.5 * 10.0**-d * (1 + 1e-9))
    assert "-0," not in text and not text.startswith("-0")
    want = "".join(",".join(f"{x:.{d}f}" for x in r) + "\n" for r in np.round(v, d) + 0.0)
    assert text == want


def test_exact_decimals_round_trip():
    v = np.array([23125.3, -1043.95, 0.001, 48811.0])
    assert exact_decimals(v) == 3
    assert exact_decimals(np.array([1 / 3])) is None
    text = format_block([v, np.array([1 / 3] * 4)], [exact_decimals(v), None]).decode()
    back = np.loadtxt(text.splitlines(), delimiter=",")
    assert np.array_equal(back[:, 0], v) and np.array_equal(back[:, 1], [1 / 3] * 4)


def test_blocks_cover_the_file_and_agree_with_read_recording(write_file):
    body, v = rows(1000)
    p = write_file("r.csv", HEAD + body)
    r, chunks = read_all(p, block_rows=37)
    assert len(chunks) > 10
    got = np.concatenate([np.column_stack([c.data["s1_x"], c.data["s1_y"], c.data["s1_z"]])
                          for c in chunks])
    rec = read_recording(p)
    assert np.array_equal(got, rec.fields["s1"]) and np.array_equal(got, v)
    assert np.array_equal(np.concatenate([c.lines for c in chunks]), 4 + np.arange(1000))
    assert r.extra == ["note"] and r.metadata["array"] == "a"


@pytest.mark.parametrize("odd", ['"12.5"', " 12.5", "1_0", "0x10", "", "inf", "12.5e"])
def test_pyarrow_and_pandas_and_careful_paths_agree(write_file, monkeypatch, odd):
    """A clean block read by pyarrow gives what pandas gives; an odd cell, read_recording's."""
    pytest.importorskip("pyarrow")
    from bayescal.io import stream

    body, _ = rows(300)
    p = write_file("r.csv", HEAD + body)
    _, fast = read_all(p, block_rows=64)
    monkeypatch.setattr(stream, "_arrow_parse", lambda raw, ncol: None)
    _, slow = read_all(p, block_rows=64)
    for a, b in zip(fast, slow, strict=True):
        assert all(np.array_equal(a.data[c], b.data[c]) for c in a.data)
        assert np.array_equal(a.lines, b.lines)
    monkeypatch.undo()
    lines = body.splitlines(keepends=True)
    cells = lines[200].split(",")
    cells[1] = odd
    lines[200] = ",".join(cells)
    p = write_file("odd.csv", HEAD + "".join(lines))
    try:
        want = read_recording(p).fields["s1"]
    except InputError as ref:
        with pytest.raises(InputError) as mine:
            read_all(p, block_rows=64)
        assert str(mine.value) == str(ref)
    else:
        _, chunks = read_all(p, block_rows=64)
        got = np.concatenate([np.column_stack([c.data[f"s1_{a}"] for a in "xyz"])
                              for c in chunks])
        assert np.array_equal(got, want)


def test_bad_cell_in_a_later_block_named_like_read_recording(write_file):
    body, _ = rows(500)
    lines = body.splitlines(keepends=True)
    lines[300] = lines[300].replace(",", ",abc,", 1).replace(",abc,", ",", 1)
    cells = lines[300].split(",")
    cells[2] = "abc"
    lines[300] = ",".join(cells)
    p = write_file("bad.csv", HEAD + "".join(lines))
    with pytest.raises(InputError) as ref:
        read_recording(p)
    with pytest.raises(InputError) as mine:
        read_all(p, block_rows=50)
    assert str(mine.value) == str(ref.value) and ":304:" in str(mine.value)


def test_skip_bad_across_blocks_matches_read_recording(write_file):
    body, _ = rows(400)
    lines = body.splitlines(keepends=True)
    lines[10] = "1.0,nan,2,3,0\n"           # NaN
    lines[120] = lines[119]                 # duplicated t (and a block edge nearby)
    lines[250] = "24.95,1,2\n"              # ragged
    p = write_file("skip.csv", HEAD + "".join(lines))
    rec = read_recording(p, skip_bad=True)
    _, chunks = read_all(p, block_rows=40, skip_bad=True)
    skipped = sorted(s for c in chunks for s in c.skipped)
    assert [k for k, _ in skipped] == [k for k, _ in rec.skipped]
    got = np.concatenate([c.data["t"] for c in chunks])
    assert np.array_equal(got, rec.t)


def test_t_must_increase_across_blocks(write_file):
    body, _ = rows(200)
    lines = body.splitlines(keepends=True)
    lines[100] = "0.5" + lines[100][lines[100].index(","):]
    p = write_file("t.csv", HEAD + "".join(lines))
    with pytest.raises(InputError, match="t decreases"):
        read_all(p, block_rows=25)


def test_writer_is_atomic(tmp_path):
    out = tmp_path / "o.csv"
    with pytest.raises(RuntimeError), ChunkWriter(str(out), {"a": "b"}, ["t", "x"]) as w:
        w.write(format_block([np.arange(3.0), np.ones(3)], [0, 1]))
        raise RuntimeError("boom")
    assert not out.exists() and not (tmp_path / "o.csv.tmp").exists()
    with ChunkWriter(str(out), {"a": "b"}, ["t", "s1_x", "s1_y", "s1_z"]) as w:
        w.write(format_block([np.arange(12.0)] + [np.ones(12)] * 3, [0, 1, 1, 1]))
    rec = read_recording(out)
    assert rec.n == 12 and rec.metadata["a"] == "b"


def test_parquet_blocks(tmp_path, write_file):
    pytest.importorskip("pyarrow")
    body, v = rows(300)
    p = write_file("r.csv", HEAD + body)
    rec = read_recording(p)
    out = tmp_path / "r.parquet"
    with ChunkWriter(str(out), rec.metadata, ["t", "s1_x", "s1_y", "s1_z", "note"]) as w:
        w.write([rec.t, *rec.fields["s1"].T, rec.extra["note"]])
    r, chunks = read_all(out, block_rows=64)
    assert r.kind == "parquet" and r.metadata["array"] == "a" and len(chunks) == 5
    got = np.concatenate([c.data["s1_y"] for c in chunks])
    assert np.array_equal(got, v[:, 1])


def test_parquet_blocks_gathered_into_row_groups(tmp_path, monkeypatch):
    pq = pytest.importorskip("pyarrow.parquet")
    monkeypatch.setattr(ChunkWriter, "ROW_GROUP_BYTES", 25 * 8 * 2)   # ~25 rows of 2 columns
    out = tmp_path / "g.parquet"
    t = np.arange(100.0)
    with ChunkWriter(str(out), {"array": "a"}, ["t", "v"]) as w:
        for k in range(0, 100, 10):
            w.write([t[k:k + 10], -t[k:k + 10]])
    f = pq.ParquetFile(out)
    assert f.metadata.num_row_groups == 4 and w.rows == 100      # 30, 30, 30, 10 rows
    tbl = f.read()
    assert np.array_equal(tbl.column("t").to_numpy(), t)
    assert np.array_equal(tbl.column("v").to_numpy(), -t)
    with pytest.raises(RuntimeError), ChunkWriter(str(tmp_path / "x.parquet"), {}, ["t"]) as w:
        w.write([t])
        raise RuntimeError("half way")
    assert not list(tmp_path.glob("x.parquet*"))                # nothing half written

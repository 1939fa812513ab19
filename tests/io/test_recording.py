"""The recording CSV: round trips, metadata, extras, skipping bad rows, speed."""

from __future__ import annotations

import numpy as np
import pytest

from bayescal.errors import InputError
from bayescal.io.recording import Recording, increasing_rows, read_recording, write_recording


def _rec(n=50, sensors=("s1", "s2"), f_ref=True, extra=True, seed=0):
    rng = np.random.default_rng(seed)
    return Recording(
        t=np.arange(n) / 10.0,
        fields={s: rng.normal(0, 30000, (n, 3)) for s in sensors},
        f_ref=54000 + rng.normal(0, 5, n) if f_ref else None,
        metadata={"array": "test", "note": "value: with a colon", "seed": str(seed)},
        extra={"temp_C": rng.normal(20, 1, n)} if extra else {},
    )


def _same(a, b):
    assert np.array_equal(a.t, b.t)
    assert list(a.fields) == list(b.fields)
    for s in a.fields:
        assert np.array_equal(a.fields[s], b.fields[s])
    assert (a.f_ref is None) == (b.f_ref is None)
    if a.f_ref is not None:
        assert np.array_equal(a.f_ref, b.f_ref)
    assert list(a.extra) == list(b.extra)
    for k in a.extra:
        assert np.array_equal(a.extra[k], b.extra[k])


def test_round_trip_is_bit_exact(tmp_path):
    rec = _rec()
    p = tmp_path / "r.csv"
    write_recording(rec, p)
    back = read_recording(p)
    _same(rec, back)
    assert back.skipped == []
    assert back.sensor_names == ["s1", "s2"]
    assert back.stacked(["s2", "s1"]).shape == (50, 2, 3)
    assert np.array_equal(back.stacked(["s2", "s1"])[:, 0], rec.fields["s2"])


def test_metadata_kept_in_order_and_format_line_first(tmp_path):
    rec = _rec()
    p = tmp_path / "r.csv"
    write_recording(rec, p)
    lines = p.read_text().splitlines()
    assert lines[0] == "# bayescal-recording: 1"
    back = read_recording(p)
    assert list(back.metadata) == ["bayescal-recording", "array", "note", "seed"]
    assert back.metadata["note"] == "value: with a colon"
    back.metadata["added"] = "later"
    p2 = tmp_path / "r2.csv"
    write_recording(back, p2)
    again = read_recording(p2)
    assert list(again.metadata) == ["bayescal-recording", "array", "note", "seed", "added"]
    assert p2.read_text().count("bayescal-recording") == 1
    _same(rec, again)


def test_short_numbers_stay_short(tmp_path):
    rec = Recording(t=np.arange(12) * 0.02, fields={"a": np.tile([24128.4, -33761.5, 1.0],
                                                               (12, 1))})
    p = tmp_path / "r.csv"
    write_recording(rec, p)
    text = p.read_text()
    assert "24128.4,-33761.5,1\n" in text
    assert "0.06," in text  # 3 * 0.02 = 0.06 exactly as written, and it reads back the same
    _same(rec, read_recording(p))


def test_precision_option_rounds_fields_not_time(tmp_path):
    rec = _rec(f_ref=False, extra=False)
    rec.t = rec.t + 1e9 + 1e-3  # epoch-like time stamps keep their milliseconds
    p = tmp_path / "r.csv"
    write_recording(rec, p, precision=6)
    back = read_recording(p)
    assert np.array_equal(back.t, rec.t)
    assert np.allclose(back.fields["s1"], rec.fields["s1"], rtol=1e-5)
    assert not np.array_equal(back.fields["s1"], rec.fields["s1"])


def test_extra_columns_and_sensor_choice(tmp_path):
    rec = _rec(sensors=("s1", "s2", "s3"))
    p = tmp_path / "r.csv"
    write_recording(rec, p)
    two = read_recording(p, sensors=["s3", "s1"])
    assert two.sensor_names == ["s3", "s1"]
    assert {"s2_x", "s2_y", "s2_z", "temp_C"} == set(two.extra)
    p2 = tmp_path / "r2.csv"
    write_recording(two, p2)
    assert read_recording(p2).sensor_names == ["s3", "s1", "s2"]


def test_tensor_columns_are_not_sensors(write_file):
    rows = "\n".join(f"{i},{i},{i},{i},1,2,3,4,5,6" for i in range(12))
    p = write_file("g.csv", f"t,a_x,a_y,a_z,G_xx,G_xy,G_xz,G_yy,G_yz,G_zz\n{rows}\n")
    rec = read_recording(p)
    assert rec.sensor_names == ["a"]
    assert list(rec.extra) == ["G_xx", "G_xy", "G_xz", "G_yy", "G_yz", "G_zz"]


def test_crlf_bom_blank_and_comment_lines(write_file):
    rows = "".join(f"{i},{i}.5,2,3\r\n" for i in range(12))
    p = write_file("w.csv", b"\xef\xbb\xbf# array: x\r\nt,s_x,s_y,s_z\r\n"
                   + rows.replace("5,", "5,", 1).encode() + b"\r\n# a comment\r\n")
    rec = read_recording(p)
    assert rec.n == 12 and rec.metadata == {"array": "x"}
    assert rec.fields["s"][3, 0] == 3.5


def test_subset_and_skip_summary_carry_over(write_file):
    rows = [f"{i},1,2,3" for i in range(15)]
    rows[4] = "4,1,x,3"
    p = write_file("s.csv", "t,a_x,a_y,a_z\n" + "\n".join(rows) + "\n")
    rec = read_recording(p, skip_bad=True)
    sub = rec.subset(slice(0, 5))
    assert sub.n == 5 and sub.skipped == rec.skipped == [(6, "not a number ('x') "
                                                            "(column 3 (a_y))")]
    assert sub.skip_summary() == f"skipped 1 bad row of {p}: 1 not a number (lines 6)"


def test_skip_bad_counts_every_kind(write_file):
    rows = [f"{i},{100 + i},2,3,50000" for i in range(20)]
    rows[2] = "2,abc,2,3,50000"           # line 4: not a number
    rows[5] = "5,nan,2,3,50000"           # line 7: NaN
    rows[6] = "6,1,2"                     # line 8: ragged
    rows[9] = "8,1,2,3,50000"             # line 11: t goes back to 8 (duplicated)
    rows[12] = "12,1,2,3,-1"              # line 14: F_ref not positive
    rows[15] = "15,1,2,inf,50000"         # line 17: infinite
    p = write_file("b.csv", "t,a_x,a_y,a_z,F_ref\n" + "\n".join(rows) + "\n")
    with pytest.raises(InputError) as e:
        read_recording(p)
    assert e.value.line == 4 and "a_x" in str(e.value.column)
    rec = read_recording(p, skip_bad=True)
    assert [i for i, _ in rec.skipped] == [4, 7, 8, 11, 14, 17]
    reasons = dict(rec.skipped)
    assert reasons[7].startswith("NaN") and reasons[8].startswith("ragged")
    assert reasons[11].startswith("duplicated t") and reasons[14].startswith("F_ref")
    assert reasons[17].startswith("infinite")
    assert rec.n == 14
    assert np.all(np.diff(rec.t) > 0)
    summary = rec.skip_summary()
    assert summary.startswith("skipped 6 bad rows") and "lines 4, 7, 8, 11, 14, 17" in summary


def test_one_wild_time_stamp_costs_one_row():
    t = np.arange(100.0)
    t[10] = 1e6
    keep = increasing_rows(t)
    assert keep.sum() == 99 and not keep[10]
    t = np.array([0, 1, 1, 2, 3, 2.5, 4.0])
    assert increasing_rows(t).tolist() == [True, True, False, True, True, False, True]


def test_saturation_metadata(write_file):
    rows = "\n".join(f"{i},{'9000' if i == 7 else '10'},2,3" for i in range(12))
    p = write_file("sat.csv", f"# saturation_nT: 9000\nt,a_x,a_y,a_z\n{rows}\n")
    with pytest.raises(InputError, match="saturated") as e:
        read_recording(p)
    assert e.value.line == 10 and e.value.column == "2 (a_x)"
    assert read_recording(p, skip_bad=True).n == 11


def test_write_refuses_what_cannot_be_read_back(tmp_path):
    rec = _rec()
    rec.fields["s1"][3, 1] = np.nan
    with pytest.raises(InputError, match="s1_y"):
        write_recording(rec, tmp_path / "r.csv")
    assert not list(tmp_path.iterdir())  # nothing half written
    rec = _rec()
    rec.extra["s1_x"] = rec.t
    with pytest.raises(InputError, match="twice"):
        write_recording(rec, tmp_path / "r.csv")
    rec = _rec()
    rec.extra["bad,name"] = rec.t
    with pytest.raises(InputError, match="cannot write column"):
        write_recording(rec, tmp_path / "r.csv")
    rec = _rec()
    rec.metadata["a:b"] = "x"
    with pytest.raises(InputError, match="metadata key"):
        write_recording(rec, tmp_path / "r.csv")


def test_slow_path_gives_the_same_numbers(tmp_path):
    rec = _rec(n=40)
    p = tmp_path / "r.csv"
    write_recording(rec, p)
    text = p.read_text().splitlines()
    text.insert(12, "# a comment in the body forces the row-by-row path")
    text.insert(20, "   ")
    p2 = tmp_path / "r2.csv"
    p2.write_text("\n".join(text) + "\n")
    _same(rec, read_recording(p2))


def test_a_large_recording_round_trips_on_the_fast_path(tmp_path):
    rng = np.random.default_rng(1)
    n = 20_000
    rec = Recording(t=np.arange(n) / 10.0,
                    fields={f"s{k}": rng.normal(0, 3e4, (n, 3)) for k in range(1, 5)})
    p = tmp_path / "big.csv"
    write_recording(rec, p)
    back = read_recording(p)      # its speed is scripts/bench_parse.py's, not a unit test's
    assert back.n == n
    assert np.array_equal(back.fields["s3"], rec.fields["s3"])

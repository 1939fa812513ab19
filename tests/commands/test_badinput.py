"""Bad input on the command line: exit 2, one line on stderr naming file, line and column.

Recordings are checked through ``bayescal calibrate`` (which reads the
recording before anything else) and the library; logger files through
``bayescal convert``; array files through ``bayescal simulate --array``.
"""

from __future__ import annotations

import pytest

from bayescal.cli import main
from bayescal.errors import InputError
from bayescal.io.recording import read_recording

HEAD = "t,s1_x,s1_y,s1_z,s2_x,s2_y,s2_z,s3_x,s3_y,s3_z,s4_x,s4_y,s4_z"


def _row(i, t=None):
    t = i * 0.1 if t is None else t
    return f"{t:.1f}," + ",".join(f"{1000 * (k + 1) + i}" for k in range(12))


def _good(n=20):
    return "# bayescal-recording: 1\n" + HEAD + "\n" + "".join(_row(i) + "\n" for i in range(n))


def _with(line_no, text):
    """The good recording with line ``line_no`` (1-based) replaced by ``text``."""
    lines = _good().splitlines()
    lines[line_no - 1] = text
    return "\n".join(lines) + "\n"


def _cell(line_no, col, text):
    """The good recording with cell ``col`` (0-based) of line ``line_no`` set to ``text``."""
    cells = _good().splitlines()[line_no - 1].split(",")
    cells[col] = text
    return _with(line_no, ",".join(cells))


# name, file content, expected line (None: any), expected column text (None: no column), words
RECORDING_CASES = [
    ("non-numeric", _cell(5, 1, "abc"), 5, "2 (s1_x)", "not a number"),
    ("nan", _cell(6, 2, "nan"), 6, "3 (s1_y)", "NaN"),
    ("inf", _cell(7, 3, "-inf"), 7, "4 (s1_z)", "infinite"),
    ("empty cell", _cell(8, 4, ""), 8, "5 (s2_x)", "empty cell"),
    ("ragged short", _with(9, _row(6).rsplit(",", 2)[0]), 9, "12 (s4_y)", "ragged row"),
    ("ragged long", _with(9, _row(6) + ",7"), 9, "14", "ragged row"),
    ("duplicated t", _with(10, _row(7, t=0.7 - 0.1)), 10, "1 (t)", "duplicated t"),
    ("decreasing t", _with(10, _row(7, t=0.2)), 10, "1 (t)", "t decreases"),
    ("missing column", _good().replace(",s2_z,", ",s2_w,"), 2, None, "missing column 's2_z'"),
    ("missing t", _good().replace("t,s1_x", "time,s1_x"), 2, None, "missing column 't'"),
    ("duplicate column", _good().replace(",s4_z", ",s4_y"), 2, "13 (s4_y)", "appears twice"),
    ("empty file", "", 1, None, "empty file"),
    ("comments only", "# bayescal-recording: 1\n# array: x\n", 2, None, "empty file"),
    ("header only", "# bayescal-recording: 1\n" + HEAD + "\n", 2, None, "header only"),
    ("too few rows", "\n".join(_good().splitlines()[:7]) + "\n", 7, None, "too few rows"),
    ("numbers as header", "\n".join(_good().splitlines()[2:]) + "\n", 1, None, "no header"),
    ("saturated", "# saturation_nT: 20000\n" + _cell(13, 5, "-25000"), 14, "6 (s2_y)",
     "saturated"),
]


def _one_line_error(capsys, argv):
    rc = main([str(a) for a in argv])
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert rc == 2, captured.err
    assert len(lines) == 1, captured.err
    assert "Traceback" not in captured.err + captured.out
    return lines[0]


def _check(msg, path, line, column, words):
    assert str(path) in msg, msg
    if line is not None:
        assert f"{path}:{line}:" in msg, msg
    if column is not None:
        assert f": column {column}: " in msg, msg
    assert words in msg, msg


@pytest.mark.parametrize("name, content, line, column, words", RECORDING_CASES,
                         ids=[c[0] for c in RECORDING_CASES])
def test_bad_recording_library(write_file, name, content, line, column, words):
    p = write_file("rec.csv", content)
    with pytest.raises(InputError) as e:
        read_recording(p, sensors=["s1", "s2", "s3", "s4"])
    _check(str(e.value), p, line, column, words)


@pytest.mark.parametrize("name, content, line, column, words", RECORDING_CASES,
                         ids=[c[0] for c in RECORDING_CASES])
def test_bad_recording_cli(write_file, repo_root, tmp_path, capsys, name, content, line,
                           column, words):
    p = write_file("rec.csv", content)
    msg = _one_line_error(capsys, ["calibrate", p, "--array", repo_root / "data" /
                                   "cross4-demo.toml", "-o", tmp_path / "out", "--method", "ls",
                                   "--no-report"])
    _check(msg, p, line, column, words)
    assert msg.startswith("bayescal calibrate: error: ")


def _not_text_cases(tmp_path):
    nul = tmp_path / "nul.csv"
    nul.write_bytes(_good().encode()[:60] + b"\x00\x00junk")
    latin = tmp_path / "latin.csv"
    latin.write_bytes(_good().encode() + b"99.0,caf\xe9\n")
    return [(nul, 2, "binary data"), (latin, 23, "not UTF-8"),
            (tmp_path / "missing.csv", None, "no such file"), (tmp_path, None, "is a directory")]


def test_not_text_recording(tmp_path, capsys, repo_root):
    for p, line, words in _not_text_cases(tmp_path):
        with pytest.raises(InputError) as e:
            read_recording(p)
        _check(str(e.value), p, line, None, words)
        msg = _one_line_error(capsys, ["calibrate", p, "--array", repo_root / "data" /
                                       "cross4-demo.toml", "-o", tmp_path / "o", "--method",
                                       "ls", "--no-report"])
        _check(msg, p, line, None, words)


def test_skip_bad_reports_instead(write_file):
    text = _cell(5, 1, "abc")
    rec = read_recording(write_file("rec.csv", text), skip_bad=True)
    assert rec.n == 19 and rec.skipped[0][0] == 5
    assert "1 not a number" in rec.skip_summary()


# ------------------------------------------------------------ bayescal convert

LOGGER = "t_s,mag_x_gauss,mag_y_gauss,mag_z_gauss\n" + "".join(
    f"{i * 0.01:.2f},0.2{i:02d},-0.3,0.4\n" for i in range(20))


def _logger_with(line_no, text):
    lines = LOGGER.splitlines()
    lines[line_no - 1] = text
    return "\n".join(lines) + "\n"


CONVERT_CASES = [
    ("non-numeric", _logger_with(4, "0.02,0.202,x,0.4"), 4, "3 (mag_y_gauss)", "not a number"),
    ("nan", _logger_with(5, "0.03,NaN,-0.3,0.4"), 5, "2 (mag_x_gauss)", "NaN"),
    ("inf", _logger_with(6, "0.04,0.2,-0.3,inf"), 6, "4 (mag_z_gauss)", "infinite"),
    ("ragged", _logger_with(7, "0.05,0.2"), 7, "3 (mag_y_gauss)", "ragged row"),
    ("duplicated t", _logger_with(8, "0.05,0.2,-0.3,0.4"), 8, "1 (t_s)", "duplicated time"),
    ("decreasing t", _logger_with(8, "0.01,0.2,-0.3,0.4"), 8, "1 (t_s)", "decreasing time"),
    ("empty file", "", 1, None, "empty file"),
    ("header only", LOGGER.splitlines()[0] + "\n", 1, None, "no header row followed by"),
    ("too few rows", "\n".join(LOGGER.splitlines()[:6]) + "\n", 6, None, "too few rows"),
    ("no sensor columns", LOGGER.replace("mag_z_gauss", "temp"), 1, None,
     "cannot tell the sensor columns"),
]


@pytest.mark.parametrize("name, content, line, column, words", CONVERT_CASES,
                         ids=[c[0] for c in CONVERT_CASES])
def test_bad_logger_file(write_file, tmp_path, capsys, name, content, line, column, words):
    p = write_file("logger.csv", content)
    out = tmp_path / "out.csv"
    msg = _one_line_error(capsys, ["convert", p, "-o", out])
    _check(msg, p, line, column, words)
    assert not out.exists()


def test_not_text_logger(tmp_path, capsys):
    for p, line, words in _not_text_cases(tmp_path):
        msg = _one_line_error(capsys, ["convert", p, "-o", tmp_path / "out.csv"])
        _check(msg, p, line, None, words)


@pytest.mark.parametrize("opts, words", [
    (["--columns", "x=mag_x_gauss,y=mag_y_gauss,z=nope"], "no column 'nope'"),
    (["--time", "clock"], "--time: no column 'clock'"),
    (["--f-ref", "F"], "--f-ref: no column 'F'"),
    (["--unit", "furlongs"], "unknown unit 'furlongs'"),
    (["--unit", "counts"], "needs --counts-per-gauss"),
    (["--unit", "gauss", "--counts-per-gauss", "1090"], "applies to --unit counts"),
    (["--scale-nT", "0"], "--scale-nT must be a finite non-zero number"),
    (["--rate", "-5"], "--rate must be > 0"),
    (["--sensor", "a b"], "is not a sensor name"),
    (["--skip-lines", "99"], "nothing after the first 99 lines"),
    (["--array-out", "{out}"], "name the same file"),
])
def test_bad_convert_options(write_file, tmp_path, capsys, opts, words):
    p = write_file("logger.csv", LOGGER)
    out = tmp_path / "out.csv"
    opts = [o.replace("{out}", str(out)) for o in opts]
    msg = _one_line_error(capsys, ["convert", p, "-o", out, *opts])
    assert words in msg, msg


def test_argparse_errors_are_one_line(capsys):
    with pytest.raises(SystemExit) as e:
        main(["convert", "x.csv"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "-o/--output" in err[0]
    with pytest.raises(SystemExit) as e:
        main(["convert", "x.csv", "-o", "y.csv", "--time", "t", "--rate", "5"])
    assert e.value.code == 2 and "not allowed with" in capsys.readouterr().err


# ------------------------------------------------------------ array files

ARRAY = """\
name = "pair"
reference = "a"

[field]
total_nT = 50000.0

[[sensors]]
name = "a"
position_m = [0.1, 0.0, 0.0]

[[sensors]]
name = "b"
position_m = [-0.1, 0.0, 0.0]
"""

ARRAY_CASES = [
    ("wrong reference", ('reference = "a"', 'reference = "c"'), 2, 13, "reference 'c'"),
    ("2-element position", ("[-0.1, 0.0, 0.0]", "[-0.1, 0.0]"), 13, 14, "position_m"),
    ("duplicate names", ('name = "b"', 'name = "a"'), 12, 8, "appears twice"),
    ("unknown key", ("total_nT = 50000.0", "total_nT = 50000.0\ntotal = 1"), 6, 9,
     "unknown key 'total'"),
    ("unknown top key", ('name = "pair"', 'name = "pair"\nsensor = 1'), 2, 10,
     "unknown key 'sensor'"),
    ("bad toml", ("total_nT = 50000.0", "total_nT = 50 000"), 5, 15, "not valid TOML"),
    ("field neither", ("total_nT = 50000.0", "sd_nT = 30.0"), 4, 2, "[field] has no total_nT"),
    ("field place without date", ("total_nT = 50000.0", "latitude_deg = 1\nlongitude_deg = 2"),
     5, 16, "lacks date"),
]


@pytest.mark.parametrize("name, change, line, column, words", ARRAY_CASES,
                         ids=[c[0] for c in ARRAY_CASES])
def test_bad_array_file(write_file, tmp_path, capsys, name, change, line, column, words):
    assert change[0] in ARRAY
    p = write_file("bad.toml", ARRAY.replace(*change, 1))
    out = tmp_path / "rec.csv"
    msg = _one_line_error(capsys, ["simulate", "--array", p, "-o", out, "--n", "20"])
    _check(msg, p, line, column, words)
    assert not out.exists()


def test_not_text_array(tmp_path, capsys, write_file):
    nul = write_file("nul.toml", ARRAY.encode()[:30] + b"\x00")
    for p, line, words in [(nul, 3, "binary data"), (tmp_path / "none.toml", None, "no such"),
                           (tmp_path, None, "is a directory")]:
        msg = _one_line_error(capsys, ["simulate", "--array", p, "-o", tmp_path / "r.csv"])
        _check(msg, p, line, None, words)


def test_good_array_simulates(write_file, tmp_path, capsys):
    p = write_file("good.toml", ARRAY)
    assert main(["simulate", "--array", str(p), "-o", str(tmp_path / "r.csv"), "--n", "20"]) == 0
    assert read_recording(tmp_path / "r.csv", sensors=["a", "b"]).n == 20

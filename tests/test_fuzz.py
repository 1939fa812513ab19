"""Property-based tests (hypothesis) of every parser: never a traceback, never exit 70.

The recording, array, spec, calibration and wire parsers get mutated versions
of good files (bad cells, ragged rows, wrong types, random bytes): each either
reads or raises :class:`~bayescal.errors.InputError` (exit status 2) whose
message names the file, and every row skipped by ``skip_bad`` is named by its
line with a reason. A few mutated recordings go through ``bayescal calibrate``
end to end, whose exit status must be 0, 2 or 3.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import tempfile

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from bayescal.acquire.wire import LineSplitter, Rejection, Row, default_layout, parse_line  # noqa: E402
from bayescal.cli import main  # noqa: E402
from bayescal.errors import InputError  # noqa: E402
from bayescal.io.arrayfile import read_array  # noqa: E402
from bayescal.io.calibfile import read_calibration  # noqa: E402
from bayescal.io.recording import read_recording  # noqa: E402
from bayescal.qa.accept import read_spec  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ARRAY = os.path.join(ROOT, "data", "cross4-demo.toml")
SPEC = os.path.join(ROOT, "data", "acceptance-spec.toml")
FUZZ = settings(max_examples=60, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

HEAD = "t,s1_x,s1_y,s1_z,s2_x,s2_y,s2_z,s3_x,s3_y,s3_z,s4_x,s4_y,s4_z,F_ref"
TOKENS = st.sampled_from(["", " ", "nan", "NaN", "inf", "-inf", "abc", "1e30", "-1e309", "1_0",
                          "0x10", "1,5", "\"3\"", "１２", "+", "-", ".", "1e", "0", "-0",
                          "54000", "-54000", "1e8", "\t7", "#", "3;4"])
NUMBER = st.floats(allow_nan=True, allow_infinity=True, width=64).map(repr)


def _good_rows(n=14):
    import numpy as np

    rng = np.random.default_rng(0)
    rows = []
    for i in range(n):
        u = rng.normal(size=3)
        u = 54000.0 * u / np.linalg.norm(u)
        vals = [f"{0.1 * i:.1f}"] + [f"{v + 50 * k:.2f}" for k in range(4) for v in u]
        rows.append(",".join([*vals, "54000.0"]))
    return rows


GOOD = _good_rows()


@st.composite
def recordings(draw):
    rows = [r.split(",") for r in GOOD]
    for _ in range(draw(st.integers(0, 6))):
        kind = draw(st.sampled_from(["cell", "number", "drop", "add", "dup", "blank", "junk",
                                     "t"]))
        i = draw(st.integers(0, len(rows) - 1))
        if kind in ("cell", "number"):
            j = draw(st.integers(0, len(rows[i]) - 1))
            rows[i][j] = draw(TOKENS if kind == "cell" else NUMBER)
        elif kind == "drop" and len(rows[i]) > 1:
            rows[i].pop(draw(st.integers(0, len(rows[i]) - 1)))
        elif kind == "add":
            rows[i].append(draw(TOKENS))
        elif kind == "dup":
            rows.insert(i, list(rows[i]))
        elif kind == "blank":
            rows.insert(i, [""])
        elif kind == "junk":
            rows.insert(i, [draw(st.text(max_size=30).map(lambda s: s.replace("\n", " ")))])
        elif kind == "t":
            rows[i][0] = draw(st.sampled_from(["0.0", "0.5", "-1", "1e12"]))
    head = draw(st.sampled_from([HEAD, HEAD.replace("s2_z", "s2_w"), HEAD + ",extra",
                                 HEAD.replace(",F_ref", "")]))
    meta = draw(st.sampled_from(["# bayescal-recording: 1\n", "", "# bayescal-recording: 7\n",
                                 "# saturation_nT: 60000\n"]))
    return meta + head + "\n" + "\n".join(",".join(r) for r in rows) + "\n"


def _write(text, name, binary=False):
    d = tempfile.mkdtemp(prefix="bayescal-fuzz-")
    p = os.path.join(d, name)
    with open(p, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8"})) as fh:
        fh.write(text)
    return p


def _named(exc, path):
    msg = str(exc)
    assert path in msg, msg
    assert "\n" not in msg
    return msg


@FUZZ
@given(text=recordings(), skip=st.booleans())
def test_recording_parser(text, skip):
    path = _write(text, "rec.csv")
    try:
        rec = read_recording(path, skip_bad=skip)
    except InputError as exc:
        msg = _named(exc, path)
        if re.search(r"(not a number|NaN|infinite|ragged|empty cell|implausible)", msg):
            assert re.match(re.escape(path) + r":\d+: column ", msg), msg
        return
    lines = text.split("\n")
    header_at = next(k for k, ln in enumerate(lines) if ln.strip() and not ln.startswith("#"))
    data = [k + 1 for k, ln in enumerate(lines) if k > header_at and ln.strip()
            and not ln.strip().startswith("#")]
    named = [ln for ln, _ in rec.skipped]
    assert all(why for _, why in rec.skipped)
    assert set(named) <= set(data)
    assert sorted(named + [int(x) for x in rec.lines]) == data  # every row read or named
    if not skip:
        assert not rec.skipped


ARRAY_TEXT = open(ARRAY, encoding="utf-8").read()
ARRAY_VALUES = st.sampled_from(["", "\"x\"", "[1, 2]", "[0.1, 0.0, 0.0]", "nan", "inf", "-1",
                                "1e400", "true", "{}", "[[1]]", "\"s1\"", "[\"a\", 1, 2]",
                                "0", "54000.0", "\"2026-13-45\""])


@st.composite
def arrays(draw):
    lines = ARRAY_TEXT.split("\n")
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(lines) - 1))
        kind = draw(st.sampled_from(["value", "drop", "dup", "junk"]))
        if kind == "value" and "=" in lines[i]:
            lines[i] = lines[i].split("=", 1)[0] + "= " + draw(ARRAY_VALUES)
        elif kind == "drop":
            lines.pop(i)
        elif kind == "dup":
            lines.insert(i, lines[i])
        else:
            lines.insert(i, draw(st.text(max_size=20).map(lambda s: s.replace("\n", " "))))
    return "\n".join(lines)


@FUZZ
@given(text=arrays())
def test_array_parser(text):
    path = _write(text, "a.toml")
    try:
        read_array(path)
    except InputError as exc:
        _named(exc, path)


@FUZZ
@given(body=st.dictionaries(
    st.sampled_from(["offset_abs_max_nT", "noise_nT_max", "tensor_rms_nT_per_m_max", "bogus"]),
    st.one_of(st.floats(allow_nan=False, allow_infinity=False), st.integers(), st.text(
        max_size=5).map(json.dumps), st.just("[1]"), st.just("true")), max_size=4),
       prob=st.one_of(st.none(), st.sampled_from(["0.95", "0", "1.5", "\"x\"", "nan"])),
       junk=st.sampled_from(["", "[extra]\n", "x = 1\n", "[requirements\n"]))
def test_spec_parser(body, prob, junk):
    text = junk + ("[acceptance]\n" + f"probability = {prob}\n" if prob else "")
    text += "[requirements]\n" + "".join(f"{k} = {v}\n" for k, v in body.items())
    path = _write(text, "spec.toml")
    try:
        read_spec(path)
    except InputError as exc:
        _named(exc, path)


@pytest.fixture(scope="module")
def calibration_doc(tmp_path_factory):
    from bayescal.io.calibfile import write_calibration
    from bayescal.io.draws import load_result  # noqa: F401  (the readers under test)
    from bayescal.pipeline import calibrate
    from bayescal.simulate import simulate

    array = read_array(ARRAY)
    sim = simulate(array, n=300, seed=3)
    cal = calibrate(sim.recording, array, method="ls").calibration
    p = tmp_path_factory.mktemp("cal") / "calibration.json"
    write_calibration(cal, p)
    return json.loads(p.read_text())


JSON_VALUES = st.recursive(st.none() | st.booleans() | st.floats(allow_nan=False) |
                           st.text(max_size=5), lambda c: st.lists(c, max_size=4) |
                           st.dictionaries(st.text(max_size=4), c, max_size=3), max_leaves=8)


@FUZZ
@given(data=st.data())
def test_calibration_parser(calibration_doc, data):
    doc = json.loads(json.dumps(calibration_doc))
    for _ in range(data.draw(st.integers(1, 4))):
        node, key = doc, None
        for _ in range(data.draw(st.integers(1, 5))):
            if isinstance(node, dict) and node:
                key = data.draw(st.sampled_from(sorted(node)))
            elif isinstance(node, list) and node:
                key = data.draw(st.integers(0, len(node) - 1))
            else:
                break
            parent, node = node, node[key]
        if key is None:
            continue
        if data.draw(st.booleans()) and isinstance(parent, dict):
            del parent[key]
        else:
            parent[key] = data.draw(JSON_VALUES)
    text = json.dumps(doc)
    if data.draw(st.booleans()):
        k = data.draw(st.integers(0, len(text)))
        text = text[:k] + data.draw(st.sampled_from(["", "}", ",", "\"", "\x00"])) + text[k:]
    path = _write(text, "calibration.json")
    try:
        read_calibration(path)
    except InputError as exc:
        _named(exc, path)


@FUZZ
@given(raw=st.binary(max_size=200), chunks=st.lists(st.binary(max_size=40), max_size=8))
def test_wire_parser(raw, chunks):
    layout = default_layout(["s1", "s2"])
    out = parse_line(raw, layout)
    assert isinstance(out, Row | Rejection)
    if isinstance(out, Rejection):
        assert out.code and out.reason
    sp = LineSplitter()
    for c in chunks:
        for line in sp.feed(c):
            assert isinstance(parse_line(line, layout), Row | Rejection)
    for line in sp.flush():
        assert isinstance(parse_line(line, layout), Row | Rejection)


@settings(max_examples=8, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(text=recordings(), skip=st.booleans())
def test_calibrate_end_to_end_never_exit_70(text, skip):
    path = _write(text, "rec.csv")
    out = os.path.join(os.path.dirname(path), "out")
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main(["calibrate", path, "--array", ARRAY, "-o", out, "--method", "ls",
                   "--no-report", *(["--skip-bad"] if skip else [])])
    assert rc in (0, 2, 3), err.getvalue()
    assert "Traceback" not in err.getvalue()

"""``bayescal apply``: streamed, the contract's columns, raw kept, bands, precision, Dask."""

import contextlib
import io
import os

import numpy as np
import pytest
from fabricate import CROSS, real_build, write_outdir

from bayescal.calib.tensor import TENSOR_COLUMNS, tensor_columns, tensor_operator
from bayescal.cli import main
from bayescal.io.recording import read_recording, write_recording
from bayescal.simulate import simulate


def run(*argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main([str(a) for a in argv])
    return rc, err.getvalue()


@pytest.fixture(scope="module")
def survey(tmp_path_factory, cross_array, cross_cal_ls, cross_sim):
    """An LS calibration folder and a survey recorded to 0.01 nT with a time stamp to 1 ms."""
    root = tmp_path_factory.mktemp("apply")
    cal_dir = write_outdir(root / "cal", cross_cal_ls)
    sim = simulate(cross_array, n=700, noise_nT=1.0, attitudes="survey", seed=9,
                   errors=cross_sim.errors)
    rec = sim.recording
    rec.fields = {s: np.round(v, 2) for s, v in rec.fields.items()}
    rec.t = np.round(rec.t, 3)
    rec.extra = {"depth_m": np.round(np.linspace(0, 5, rec.n), 1)}
    path = root / "survey.csv"
    write_recording(rec, path)
    return root, cal_dir, path, read_recording(path)


def test_columns_values_raw_and_precision(survey, cross_cal_ls):
    root, cal_dir, path, rec = survey
    out = root / "out.csv"
    rc, err = run("apply", os.path.join(cal_dir, "calibration.json"), path, "-o", out)
    assert rc == 0, err
    got = read_recording(out)
    cal = cross_cal_ls
    x = rec.stacked(cal.names)
    fields = cal.correct(x)
    for i, s in enumerate(cal.names):      # the contract's names hold the calibrated field
        np.testing.assert_allclose(got.fields[s], fields[:, i], atol=0.005 + 1e-9)
        for j, a in enumerate("xyz"):       # raw kept exactly
            assert np.array_equal(got.extra[f"{s}_{a}_raw"], x[:, i, j])
            lo, hi = got.extra[f"{s}_{a}_lo"], got.extra[f"{s}_{a}_hi"]
            assert np.all(lo < got.fields[s][:, j]) and np.all(got.fields[s][:, j] < hi)
        F = np.linalg.norm(fields[:, i], axis=1)
        np.testing.assert_allclose(got.extra[f"{s}_F"], F, atol=0.005 + 1e-9)
    G = tensor_columns(tensor_operator(cal.positions)(fields))
    for c in TENSOR_COLUMNS:
        np.testing.assert_allclose(got.extra[c], G[c], atol=0.05 + 1e-9)
        assert f"{c}_noise_sd" in got.extra and f"{c}_cal_sd" not in got.extra  # ls: no draws
    assert np.array_equal(got.t, rec.t) and np.array_equal(got.extra["depth_m"],
                                                           rec.extra["depth_m"])
    text = out.read_text()
    first = text.splitlines()[next(k for k, ln in enumerate(text.splitlines())
                               if ln.startswith("t,")) + 1]
    assert all(len(c.split(".")[1]) <= 3 for c in first.split(",") if "." in c)  # rounded
    meta = " ".join(got.metadata.values())
    assert str(root) not in meta and "/" not in got.metadata["calibrated-with"]
    assert got.metadata["calibration-sha256"]


def test_block_size_and_dask_do_not_change_the_output(survey):
    root, cal_dir, path, _ = survey
    a, b = root / "a.csv", root / "b.csv"
    assert run("apply", cal_dir, path, "-o", a, "--quiet")[0] == 0
    rc, err = run("apply", cal_dir, path, "-o", b, "--block-epochs", 33)
    assert rc == 0 and "block 22" in err           # a line per block when not on a tty
    assert a.read_bytes() == b.read_bytes()
    pytest.importorskip("dask.distributed")
    c = root / "c.csv"
    rc, err = run("apply", cal_dir, path, "-o", c, "--block-epochs", 100, "--workers", 2,
                  "--quiet")
    assert rc == 0, err
    assert a.read_bytes() == c.read_bytes()


def test_parquet_in_and_out(survey):
    pytest.importorskip("pyarrow")
    from bayescal.io.stream import ChunkWriter

    root, cal_dir, path, rec = survey
    pq = root / "survey.parquet"
    cols = ["t"] + [f"{s}_{a}" for s in rec.sensor_names for a in "xyz"] + ["depth_m"]
    with ChunkWriter(str(pq), rec.metadata, cols) as w:
        w.write([rec.t] + [rec.fields[s][:, j] for s in rec.sensor_names for j in range(3)]
                + [rec.extra["depth_m"]])
    a, b, c = root / "pa.csv", root / "pb.csv", root / "pc.parquet"
    assert run("apply", cal_dir, path, "-o", a, "--quiet")[0] == 0
    assert run("apply", cal_dir, pq, "-o", b, "--quiet")[0] == 0
    lines_a = [ln for ln in a.read_text().splitlines() if not ln.startswith("# source")]
    lines_b = [ln for ln in b.read_text().splitlines() if not ln.startswith("# source")]
    assert lines_a == lines_b
    assert run("apply", cal_dir, pq, "-o", c, "--quiet")[0] == 0
    import pyarrow.parquet as ppq

    t = ppq.read_table(c)
    ra = read_recording(a)
    np.testing.assert_allclose(t.column("G_xx").to_numpy(), ra.extra["G_xx"])


def test_bayes_bands_and_check(tmp_path_factory, tmp_path):
    good = real_build("good", tmp_path_factory)
    out = tmp_path / "o.csv"
    rc, err = run("apply", good.folder, good.recording_path, "-o", out)
    assert rc == 0, err
    assert "band check: Gaussian bands within" in err and "warning: the bands" not in err
    got = read_recording(out)
    for c in TENSOR_COLUMNS:
        assert np.all(got.extra[f"{c}_cal_sd"] > 0)
        assert np.all(got.extra[f"{c}_lo"] < got.extra[f"{c}_hi"])
    assert "posterior draws" in got.metadata["bands"]


def test_refuses_an_already_calibrated_file(survey, tmp_path):
    _root, cal_dir, path, _ = survey
    once = tmp_path / "once.csv"
    assert run("apply", cal_dir, path, "-o", once, "--quiet")[0] == 0
    rc, err = run("apply", cal_dir, once, "-o", tmp_path / "twice.csv")
    assert rc == 2 and "already" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "twice.csv").exists()


def test_cross_file_is_the_demo():
    assert os.path.exists(CROSS)

"""``apply`` with the calibration's chosen sensor-model terms (issue 10).

A one-sensor fluxgate with a known axis nonlinearity is calibrated with model
selection (the nonlinearity is chosen), and a *different* survey of the same
sensor (other attitudes, another range on each axis, later in time) is
calibrated by ``bayescal apply``: |B| against the truth is at the noise floor
with the terms and clearly off with the offset and matrix alone. The eddy-current
and temperature terms are added to that calibration file with known coefficients
(the survey simulated with them), to check their policies, and the output's
independence of the block size.
"""

import contextlib
import copy
import io
import json

import numpy as np
import pytest
from fabricate import ONE_SENSOR_TOML, write_outdir

from bayescal.bayes.choose import chosen_correction
from bayescal.bayes.terms import TERMS, SensorData
from bayescal.bayes.terms.eddy import time_derivative
from bayescal.cli import main
from bayescal.io.arrayfile import read_array
from bayescal.io.recording import Recording, read_recording, write_recording
from bayescal.pipeline import calibrate

F0 = 50000.0
NOISE = 2.0
NL = 50.0          # nT of quadratic nonlinearity at the ends of each axis's calibration range
E = np.array([[0.02, 0.004, 0.0], [-0.003, -0.015, 0.002], [0.0, 0.005, 0.01]])   # s
TEMP = {"offset": np.array([3.0, -2.0, 4.0]), "scale": np.array([2e-5, -1e-5, 3e-5])}


def run(*argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main([str(a) for a in argv])
    return rc, err.getvalue()


class Sensor:
    """A fluxgate: upper-triangular C, offset O and a fixed quadratic nonlinearity."""

    def __init__(self, seed=3):
        rng = np.random.default_rng(seed)
        self.C = np.triu(np.eye(3) + rng.normal(scale=0.01, size=(3, 3)))
        self.O = rng.normal(scale=200.0, size=3)
        self.c = self.h = self.m = None

    def linear(self, u):
        return F0 * u @ self.C.T + self.O

    def read(self, u, rng):
        """Readings of field directions ``u`` (the nonlinearity is fixed by the first call)."""
        x = self.linear(u)
        if self.c is None:
            self.c, self.h = 0.5 * (x.max(0) + x.min(0)), 0.5 * (x.max(0) - x.min(0))
            self.m = np.mean(((x - self.c) / self.h) ** 2, axis=0)
        return x + NL * (((x - self.c) / self.h) ** 2 - self.m)

    def noise(self, n, rng):
        return rng.normal(scale=NOISE, size=(n, 3))


def spiral(n, rng):
    """The calibration: turned through the whole sphere."""
    z = np.linspace(-0.99, 0.99, n)
    phi = 0.2 * np.arange(n) + rng.uniform(0, 2 * np.pi)
    return np.column_stack([np.sqrt(1 - z**2) * np.cos(phi), np.sqrt(1 - z**2) * np.sin(phi), z])


def flight(n, rng, dt=0.1):
    """A survey: the field 60 deg below the horizontal, heading turning, +-15 deg of roll."""
    t = dt * np.arange(n)
    f = np.array([np.cos(np.radians(60)), 0.0, np.sin(np.radians(60))])
    psi = 0.1 * t + rng.uniform(0, 2 * np.pi)
    roll = np.radians(15) * np.sin(0.3 * t)
    u = np.empty((n, 3))
    for k in range(n):
        c, s = np.cos(psi[k]), np.sin(psi[k])
        Rz = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])
        cr, sr = np.cos(roll[k]), np.sin(roll[k])
        Rx = np.array([[1, 0, 0], [0, cr, sr], [0, -sr, cr]])
        u[k] = Rx @ Rz @ f
    return t, u


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """The calibration folder (model selection chose the nonlinearity) and the sensor."""
    root = tmp_path_factory.mktemp("terms")
    (root / "one.toml").write_text(ONE_SENSOR_TOML)
    arr = read_array(root / "one.toml")
    rng = np.random.default_rng(3)
    sensor = Sensor(3)
    u = spiral(800, rng)
    x = sensor.read(u, rng) + sensor.noise(800, rng)
    rec = Recording(t=0.1 * np.arange(800), fields={"s1": x})
    cal, post = calibrate(rec, arr, seed=0, holdout=False)
    assert "nonlinearity" in cal.diagnostics["chosen_model"], cal.diagnostics["chosen_model"]
    folder = write_outdir(root / "cal", cal, post)
    return root, folder, cal, sensor


def survey_file(path, sensor, seed=11, n=1500, eddy=False, temperature=None, keep_temp=True):
    """A survey of the sensor: readings, the truth field vectors, written to ``path``."""
    rng = np.random.default_rng(seed)
    t, u = flight(n, rng)
    x = sensor.read(u, rng)
    if eddy:
        x = x + time_derivative(x, t) @ E.T
    extra = {}
    if temperature is not None:
        T = np.round(np.linspace(*temperature, n), 2)
        dT = T - 20.0
        x = x + dT[:, None] * TEMP["offset"] + dT[:, None] * TEMP["scale"] * (x - XMEAN)
        if keep_temp:
            extra["temp_C"] = T
    x = np.round(x + sensor.noise(n, rng), 2)
    rec = Recording(t=np.round(1000.0 + t, 3), fields={"s1": x}, extra=extra)
    write_recording(rec, path)
    return read_recording(path), F0 * u


XMEAN = np.array([100.0, -50.0, 20.0])


def with_terms(folder, out, cal, eddy=False, temperature=False, drop_constants=False):
    """The calibration folder again, its chosen model given more terms (known coefficients)."""
    import shutil

    shutil.copytree(folder, out)
    doc = json.loads((out / "calibration.json").read_text())
    d = doc["diagnostics"]
    info = d["model_selection"]["s1"]
    model = d["chosen_model"]
    for name, on in (("eddy", eddy), ("temperature", temperature)):
        if not on:
            continue
        model += f"+{name}"
        vals = (E.reshape(-1) if name == "eddy"
                else np.concatenate([TEMP["offset"], TEMP["scale"]]))
        for lab, v in zip(TERMS[name].labels, vals, strict=True):
            info["coefficients"][f"{name}.{lab}"] = {"mean": float(v), "sd": abs(float(v)) / 100}
        info["term_constants"][name] = ({} if name == "eddy"
                                        else {"T_mean": 20.0, "x_mean": XMEAN.tolist()})
    if temperature:
        info["temperature_column"] = "temp_C"
    d["chosen_model"] = info["chosen"] = model
    if drop_constants:
        del info["term_constants"]
    (out / "calibration.json").write_text(json.dumps(doc))
    return out


def rms(v):
    return float(np.sqrt(np.mean(np.square(v))))


def test_the_chosen_nonlinearity_is_applied_to_another_survey(setup):
    root, folder, cal, sensor = setup
    rec, truth = survey_file(root / "survey.csv", sensor)
    out = root / "out.csv"
    rc, err = run("apply", folder, root / "survey.csv", "-o", out)
    assert rc == 0, err
    got = read_recording(out)
    with_terms_rms = rms(got.extra["s1_F"] - F0)
    assert with_terms_rms < 1.3 * NOISE, with_terms_rms              # at the noise floor
    assert rms(got.fields["s1"] - truth) < 2.0 * NOISE * np.sqrt(3)
    # the offset and matrix alone (apply before issue 10) leave the nonlinearity in
    x = rec.stacked(["s1"])
    bare = rms(np.linalg.norm(cal.correct(x)[:, 0], axis=1) - F0)
    assert bare > 3 * NOISE and bare > 3 * with_terms_rms, (bare, with_terms_rms)
    # and the terms normalised by the survey itself (not the calibration's) are wrong too
    own = chosen_correction(cal.diagnostics | {"model_selection": {"s1": {
        k: v for k, v in cal.diagnostics["model_selection"]["s1"].items()
        if k != "term_constants"}}}, rec, ["s1"])[0]
    naive = rms(np.linalg.norm(cal.correct(x - own)[:, 0], axis=1) - F0)
    assert naive > 2 * with_terms_rms, (naive, with_terms_rms)
    assert "s1: nonlinearity" in got.metadata["sensor-terms"]
    assert "coefficient sds" in got.metadata["sensor-terms-bands"]
    lo, hi = got.extra["s1_F_lo"], got.extra["s1_F_hi"]
    assert np.mean((lo <= F0) & (F0 <= hi)) >= 0.9    # (the site field's 20 nT prior sd in it)


def test_export_names_the_terms_it_cannot_hold_and_their_size(setup):
    """Every export target holds an offset and a matrix: the chosen terms are named, sized."""
    import re

    root, folder, cal, sensor = setup
    rec, _ = survey_file(root / "export-survey.csv", sensor, seed=12)
    out = root / "export-applied.csv"
    assert run("apply", folder, root / "export-survey.csv", "-o", out, "--quiet")[0] == 0
    rc, err = run("export", folder, "--format", "c-header", "--recording",
                  root / "export-survey.csv", "-o", root / "cal.h")
    assert rc == 0, err
    line = next((e for e in err.splitlines() if "s1: NOT exported" in e), None)
    assert line is not None and "nonlinearity" in line and "bayescal apply" in line, err
    said = float(re.search(r"correct by ([0-9.e+-]+) nT rms", line).group(1))
    # the size said is what apply's terms change: |M delta| = |B_apply - M (x - O)|
    x = rec.stacked(["s1"])
    lost = rms(np.linalg.norm(read_recording(out).fields["s1"] - cal.correct(x)[:, 0], axis=1))
    assert said == pytest.approx(lost, rel=0.02, abs=0.01), (said, lost)
    assert said > 3 * NOISE                                  # a 50 nT nonlinearity, not noise
    assert "NOT exported" in (root / "cal.h").read_text()    # in the file's comments too


def test_eddy_terms_are_applied_and_independent_of_the_block_size(setup):
    pytest.importorskip("pyarrow")
    root, folder, cal, sensor = setup
    cal2 = with_terms(folder, root / "cal-eddy", cal, eddy=True)
    survey_file(root / "eddy.csv", sensor, eddy=True)
    outs = []
    for k, extra in enumerate([(), ("--block-epochs", 37), ("--block-epochs", 3, "--threads", 1),
                               ("--block-epochs", 250, "--threads", 2)]):
        out = root / f"eddy-{k}.csv"
        rc, err = run("apply", cal2, root / "eddy.csv", "-o", out, "--quiet", *extra)
        assert rc == 0, err
        outs.append(out.read_bytes())
    assert all(o == outs[0] for o in outs[1:])
    got = read_recording(root / "eddy-0.csv")
    assert rms(got.extra["s1_F"] - F0) < 1.3 * NOISE
    assert "eddy" in got.metadata["sensor-terms"]
    # the survey's eddy currents left in by the calibration without the term
    rc, _ = run("apply", folder, root / "eddy.csv", "-o", root / "eddy-bare.csv", "--quiet")
    assert rc == 0
    assert rms(read_recording(root / "eddy-bare.csv").extra["s1_F"] - F0) > 3 * NOISE
    # Parquet in, CSV out: the same bytes (neighbour rows carried from Parquet blocks too)
    from bayescal.io.stream import ChunkWriter

    rec = read_recording(root / "eddy.csv")
    with ChunkWriter(str(root / "eddy.parquet"), rec.metadata, ["t", "s1_x", "s1_y", "s1_z"]) as w:
        w.write([rec.t, *rec.fields["s1"].T])
    rc, err = run("apply", cal2, root / "eddy.parquet", "-o", root / "eddy-pq.csv", "--quiet",
                  "--block-epochs", 64)
    assert rc == 0, err
    strip = [ln for ln in outs[0].decode().splitlines() if not ln.startswith("# source")]
    assert strip == [ln for ln in (root / "eddy-pq.csv").read_text().splitlines()
                     if not ln.startswith("# source")]
    pytest.importorskip("dask.distributed")                    # blocks on Dask workers
    rc, err = run("apply", cal2, root / "eddy.csv", "-o", root / "eddy-dask.csv", "--quiet",
                  "--block-epochs", 100, "--workers", 2)
    assert rc == 0, err
    assert (root / "eddy-dask.csv").read_bytes() == outs[0]


def test_temperature_applied_with_its_column_and_warned_without(setup):
    root, folder, cal, sensor = setup
    cal2 = with_terms(folder, root / "cal-temp", cal, temperature=True)
    survey_file(root / "temp.csv", sensor, temperature=(5.0, 35.0))
    rc, err = run("apply", cal2, root / "temp.csv", "-o", root / "temp-out.csv", "--quiet")
    assert rc == 0, err
    got = read_recording(root / "temp-out.csv")
    assert rms(got.extra["s1_F"] - F0) < 1.3 * NOISE
    assert "temperature" in got.metadata["sensor-terms"] and "NOT" not in err
    survey_file(root / "notemp.csv", sensor, temperature=(5.0, 35.0), keep_temp=False)
    rc, err = run("apply", cal2, root / "notemp.csv", "-o", root / "notemp-out.csv", "--quiet")
    assert rc == 0, err
    assert "warning: s1: the temperature correction was NOT applied" in err
    got = read_recording(root / "notemp-out.csv")
    assert "temperature" not in got.metadata["sensor-terms"]
    assert "temp_C" in got.metadata["sensor-terms-not-applied"]
    assert rms(got.extra["s1_F"] - F0) > 3 * NOISE


def test_an_old_calibration_without_the_normalisation(setup):
    """Accepted: the nonlinearity cannot be applied (said), eddy (no normalisation) still is."""
    root, folder, cal, sensor = setup
    old = with_terms(folder, root / "cal-old", cal, eddy=True, drop_constants=True)
    rec, _ = survey_file(root / "old.csv", sensor, eddy=True)
    rc, err = run("apply", old, root / "old.csv", "-o", root / "old-out.csv", "--quiet")
    assert rc == 0, err
    assert "the nonlinearity correction" in err and "predates" in err and "NOT applied" in err
    got = read_recording(root / "old-out.csv")
    assert got.metadata["sensor-terms"].startswith("s1: eddy")
    # exactly the offset and matrix of readings less the eddy term (nothing else)
    x = rec.stacked(["s1"])[:, 0]
    d = TERMS["eddy"].features_at(SensorData(x=x, t=rec.t, F=np.zeros(len(x))), {})
    expect = cal.correct((x - np.einsum("p,npa->na", E.reshape(-1), d))[:, None])[:, 0]
    np.testing.assert_allclose(got.fields["s1"], expect, atol=0.005 + 1e-6)


def test_a_malformed_normalisation_is_bad_input(setup):
    root, folder, cal, sensor = setup
    bad = with_terms(folder, root / "cal-bad", cal)
    doc = json.loads((bad / "calibration.json").read_text())
    broken = copy.deepcopy(doc)
    broken["diagnostics"]["model_selection"]["s1"]["term_constants"]["nonlinearity"][
        "half_range"] = [1.0, 2.0]
    (bad / "calibration.json").write_text(json.dumps(broken))
    survey_file(root / "any.csv", sensor, n=300)
    rc, err = run("apply", bad, root / "any.csv", "-o", root / "any-out.csv")
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "half_range" in err, err
    assert not (root / "any-out.csv").exists()


def test_array_plug_in_terms_are_applied_to_their_sensor(tmp_path, cross_array, cross_cal_ls,
                                                         cross_sim):
    """An array's ``array_terms``: sensor s3's nonlinearity (known coefficients, the calibration
    recording's normalisation) removed from a survey in which s3 has it; the other sensors and
    the tensor are as without it."""
    from bayescal.simulate import simulate

    cal = copy.deepcopy(cross_cal_ls)
    x3 = cross_sim.recording.stacked(cal.names)[:, 2]
    k = TERMS["nonlinearity"].constants(SensorData(x=x3, t=cross_sim.recording.t, F=x3[:, 0]))
    beta = np.array([1e-3, -8e-4, 6e-4, 0.0, 0.0, 0.0])       # quadratic only, x h: 20-50 nT
    coef = {f"nonlinearity.{lab}": {"mean": float(b), "sd": 1e-6}
            for lab, b in zip(TERMS["nonlinearity"].labels, beta, strict=True)}
    cal.diagnostics = dict(cal.diagnostics, array_terms={"s3": "nonlinearity"}, model_selection={
        "s3": {"chosen": "nonlinearity", "coefficients": coef,
               "term_constants": {"nonlinearity": k}}})
    plain = write_outdir(tmp_path / "plain", cross_cal_ls)
    terms = write_outdir(tmp_path / "terms", cal)
    sim = simulate(cross_array, n=700, noise_nT=1.0, attitudes="survey", seed=9,
                   errors=cross_sim.errors)
    rec = sim.recording
    clean = {s: np.round(v, 2) for s, v in rec.fields.items()}
    x = rec.fields["s3"]
    f = TERMS["nonlinearity"].features_at(SensorData(x=x, t=rec.t, F=x[:, 0]), k)
    bent = dict(clean, s3=np.round(x + np.einsum("p,npa->na", beta, f), 2))
    for name, fields in (("clean", clean), ("bent", bent)):
        write_recording(Recording(t=np.round(rec.t, 3), fields=fields), tmp_path / f"{name}.csv")
    outs = {}
    for cal_dir, src in ((plain, "clean"), (terms, "bent"), (plain, "bent")):
        out = tmp_path / f"{src}-{'terms' if cal_dir == terms else 'plain'}.csv"
        rc, err = run("apply", cal_dir, tmp_path / f"{src}.csv", "-o", out, "--quiet")
        assert rc == 0, err
        outs[out.stem] = read_recording(out)
    ref, got, bare = outs["clean-plain"], outs["bent-terms"], outs["bent-plain"]
    assert rms(got.extra["s3_F"] - ref.extra["s3_F"]) < 0.3
    assert rms(bare.extra["s3_F"] - ref.extra["s3_F"]) > 3
    for s in ("s1", "s2", "s4"):
        assert np.array_equal(got.fields[s], ref.fields[s])
    assert rms(got.extra["G_xx"] - ref.extra["G_xx"]) < 0.1 * rms(bare.extra["G_xx"]
                                                                  - ref.extra["G_xx"])
    assert got.metadata["sensor-terms"].startswith("s3: nonlinearity")

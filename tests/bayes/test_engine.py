"""The Bayesian engine on simulated arrays with known truth (and one real sensor).

Each scenario calibrates with ``method="bayes"`` and checks, on FRESH epochs
(the same sensors' errors, a new seed), that the uniform-field tensor is
within a few per cent of the noise floor, i.e. of the tensor the TRUE
calibration gives on those same epochs, and that the posterior is honest
about what the data do not determine. Calibrations shared by several tests
are module fixtures, so the whole file stays CI-sized.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from bayescal.bayes.marginal import MarginalModel
from bayescal.bayes.model import ArrayModel
from bayescal.bayes.priors import priors_for
from bayescal.bayes.sampler import _grad, _hessian
from bayescal.calib.propagate import propagate
from bayescal.calib.result import QUANTITIES
from bayescal.calib.tensor import tensor_operator, tensor_rms
from bayescal.calib.twostage import calibrate_ls
from bayescal.cli import main as cli
from bayescal.io.arrayfile import read_array
from bayescal.io.draws import draws_from_posterior
from bayescal.io.recording import write_recording
from bayescal.pipeline import calibrate, field_for, misfit_warnings, static_noise
from bayescal.simulate import draw_errors, simulate


@pytest.fixture(scope="module")
def cross(request):
    root = request.config.rootpath
    return read_array(root / "data" / "cross4-demo.toml")


@pytest.fixture(scope="module")
def ring(request):
    return read_array(request.config.rootpath / "data" / "ring8.toml")


def run(array, n, noise, attitudes="sphere", seed=1, cal_seed=0, **sim):
    """Simulate, calibrate; returns (simulation, calibration, posterior)."""
    s = simulate(array, n=n, noise_nT=noise, attitudes=attitudes, seed=seed, **sim)
    cal, post = calibrate(s.recording, array, method="bayes", seed=cal_seed, max_seconds=120)
    return s, cal, post


def fresh_excess(array, sim, cal, noise, attitudes, n=3000, seed=12345):
    """Tensor and total-field RMS on fresh epochs, relative to the true calibration's.

    Returns (tensor excess, TMI excess, tensor rms, tensor floor): excess =
    calibrated / truth - 1. The total-field residual of the calibration is taken
    against its own field estimate (the mean of F_ref, or the posterior field),
    the truth's against the true field.
    """
    fresh = simulate(array, n=n, noise_nT=noise, attitudes=attitudes, seed=seed,
                     errors=sim.errors)
    x = fresh.recording.stacked(array.names)
    op = tensor_operator(array.positions)
    b, bt = cal.correct(x), sim.truth.correct(x)
    t, t0 = tensor_rms(op(b)), tensor_rms(op(bt))
    F_true = np.full(len(x), array.field.total())
    F_est = F_true + (cal.field_total["mean"] - array.field.total())
    tmi = np.sqrt(np.mean((np.linalg.norm(b, axis=2) - F_est[:, None]) ** 2))
    tmi0 = np.sqrt(np.mean((np.linalg.norm(bt, axis=2) - F_true[:, None]) ** 2))
    return t / t0 - 1.0, tmi / tmi0 - 1.0, t, t0


def zscores(cal, truth):
    """(mean - truth) / sd of every offset and non-structural matrix entry."""
    z = []
    for i, s in enumerate(cal.names):
        q = cal.sensors[s]
        z += list((np.asarray(q["offset_nT"]["mean"]) - truth.offsets[i])
                  / np.asarray(q["offset_nT"]["sd"]))
        sd = np.asarray(q["matrix"]["sd"])
        m = sd > 0
        z += list((np.asarray(q["matrix"]["mean"]) - truth.matrices[i])[m] / sd[m])
    return np.array(z)


# --------------------------------------------------------------------------- scenarios
@pytest.fixture(scope="module")
def sphere(cross):
    return run(cross, 3000, 1.0, "sphere", seed=1)


@pytest.fixture(scope="module")
def tilt(cross):
    return run(cross, 3000, 5.0, "tilt30", seed=2)


def test_sphere_converged_with_diagnostics(sphere):
    _, cal, _ = sphere
    d = cal.diagnostics
    assert d["method"] == "bayes"
    assert d["converged"] is True
    assert d["rhat_max"] <= 1.01
    assert d["ess_bulk_min"] >= 400 and d["ess_tail_min"] >= 400
    for k in ("mcse_rel_max", "autocorr_time_max", "draws", "steps", "seconds", "robust"):
        assert k in d


def test_sphere_truth_within_a_few_sd(sphere):
    sim, cal, _ = sphere
    z = zscores(cal, sim.truth)
    assert len(z) == 4 * 3 + 6 + 3 * 9
    assert np.max(np.abs(z)) < 4.5, z


def test_sphere_tensor_and_tmi_at_the_floor(cross, sphere):
    sim, cal, _ = sphere
    ten, tmi, t, t0 = fresh_excess(cross, sim, cal, 1.0, "sphere")
    print(f"sphere: tensor {t:.3f} vs floor {t0:.3f} nT/m ({100 * ten:+.2f} %), "
          f"TMI {100 * tmi:+.2f} %")
    assert ten < 0.03
    assert tmi < 0.03


def test_tilt_tensor_at_floor_and_common_offset_honestly_uncertain(cross, sphere, tilt):
    sim_t, cal_t, post_t = tilt
    _, cal_s, _ = sphere
    assert cal_t.converged
    ten, tmi, _, _ = fresh_excess(cross, sim_t, cal_t, 5.0, "tilt30")
    print(f"tilt30: tensor {100 * ten:+.2f} %, TMI {100 * tmi:+.2f} %")
    assert ten < 0.03
    ref = cal_t.reference
    sd_t = np.asarray(cal_t.sensors[ref]["offset_nT"]["sd"]) / 5.0   # per nT of noise
    sd_s = np.asarray(cal_s.sensors[ref]["offset_nT"]["sd"]) / 1.0
    print(f"reference offset sd per nT of noise: tilt {sd_t}, sphere {sd_s}")
    assert np.max(sd_t / sd_s) > 10.0          # the common (z) offset is poorly known ...
    z = (np.asarray(cal_t.sensors[ref]["offset_nT"]["mean"]) - sim_t.truth.offsets[0]) \
        / np.asarray(cal_t.sensors[ref]["offset_nT"]["sd"])
    assert np.all(np.abs(z) < 4.0)             # ... and the truth is inside what it says
    # ... while the tensor, which only sees the relative calibration, stays sharp
    fresh = simulate(cross, n=300, noise_nT=5.0, attitudes="tilt30", seed=7, errors=sim_t.errors)
    bands = propagate(cal_t, fresh.recording.stacked(cross.names),
                      draws_from_posterior(post_t, cal_t.names), level=90, n_draws=300)
    assert np.mean(bands.cal_sd) < 0.1 * np.mean(bands.noise_sd)


def test_drift_with_f_ref(cross):
    sim, cal, _ = run(cross, 3000, 1.0, "sphere", seed=3, drift_nT=30.0)
    assert sim.recording.f_ref is not None
    assert cal.diagnostics["field_source"] == "F_ref"
    assert cal.converged
    ten, tmi, _, _ = fresh_excess(cross, sim, cal, 1.0, "sphere")
    print(f"drift 30 nT with F_ref: tensor {100 * ten:+.2f} %, TMI {100 * tmi:+.2f} %")
    assert ten < 0.03


def test_spikes_downweighted_and_counted(cross):
    sim, cal, _ = run(cross, 3000, 1.0, "sphere", seed=4, spikes=0.03)
    n_spikes = len(sim.spikes)
    down = cal.diagnostics["robust"]["downweighted_epochs"]
    print(f"spikes: {n_spikes} spike epochs, {down} down-weighted")
    assert abs(down - n_spikes) <= max(3, 0.1 * n_spikes)
    assert any("down-weighted" in w for w in cal.warnings)
    ten, _, _, _ = fresh_excess(cross, sim, cal, 1.0, "sphere")
    print(f"spikes: tensor {100 * ten:+.2f} %")
    assert ten < 0.05


@pytest.fixture(scope="module")
def short(cross):
    return run(cross, 150, 1.0, "sphere", seed=5, cal_seed=11)


def test_only_150_epochs(cross, short):
    sim, cal, _ = short
    assert cal.converged
    ten, _, _, _ = fresh_excess(cross, sim, cal, 1.0, "sphere")
    print(f"150 epochs: tensor {100 * ten:+.2f} %")
    assert ten < 0.04


def test_ring_of_eight(ring):
    sim, cal, _ = run(ring, 1500, 1.0, "sphere", seed=6)
    assert cal.converged
    ten, _, _, _ = fresh_excess(ring, sim, cal, 1.0, "sphere")
    print(f"ring8: tensor {100 * ten:+.2f} %")
    assert ten < 0.03


@pytest.fixture(scope="module")
def planar(cross):
    return run(cross, 1500, 1.0, "planar", seed=3)


def test_planar_turn_says_what_it_cannot_know(cross, planar):
    """Heading only: the two-stage seed is nonsense; the result says so and stays usable."""
    sim, cal, post = planar
    assert cal.converged
    assert any(w.startswith("seed:") for w in cal.warnings)
    assert any(w.startswith("coverage:") for w in cal.warnings)
    off_z = np.concatenate([(np.asarray(cal.sensors[s]["offset_nT"]["mean"])
                             - sim.truth.offsets[i]) / np.asarray(cal.sensors[s]["offset_nT"]["sd"])
                            for i, s in enumerate(cal.names)])
    assert np.max(np.abs(off_z)) < 4.0
    ten, _, _, _ = fresh_excess(cross, sim, cal, 1.0, "planar")
    print(f"planar: tensor on planar epochs {100 * ten:+.2f} %")
    assert ten < 0.08
    # turned through the whole sphere the same array's tensor is far off, and the bands
    # (calibration part) say so, wide enough to hold the true (zero) uniform-field tensor
    fresh = simulate(cross, n=200, noise_nT=1.0, attitudes="sphere", seed=8, errors=sim.errors)
    bands = propagate(cal, fresh.recording.stacked(cross.names),
                      draws_from_posterior(post, cal.names), level=90, n_draws=300)
    assert np.mean(bands.cal_sd) > 10 * np.mean(bands.noise_sd)


def test_planar_matrix_entries_honest(planar):
    sim, cal, _ = planar
    assert np.max(np.abs(zscores(cal, sim.truth))) < 4.5


def test_seeds_reproducible(cross, short):
    sim, cal, post = short
    cal2, post2 = calibrate(sim.recording, cross, method="bayes", seed=11, max_seconds=120)
    a = draws_from_posterior(post, cal.names)
    b = draws_from_posterior(post2, cal2.names)
    for v in ("offset_nT", "matrix", "noise_nT"):
        np.testing.assert_array_equal(a[v], b[v])
    cal3, post3 = calibrate(sim.recording, cross, method="bayes", seed=12, max_seconds=120)
    assert not np.array_equal(draws_from_posterior(post3, cal3.names)["offset_nT"], a["offset_nT"])


# --------------------------------------------------------------------------- the CLI
def test_cli_outputs_and_static_noise(cross, tmp_path, capsys):
    import arviz as az

    arr = cross.path
    rec = tmp_path / "rec.csv"
    assert cli(["simulate", "--array", str(arr), "--n", "1000", "--noise-nT", "1.0",
                "--seed", "8", "-o", str(rec)]) == 0
    # the same sensors at rest (a level platform, heading fixed) as the static recording
    sim = simulate(cross, n=1000, noise_nT=1.0, attitudes="sphere", seed=8)
    rest = simulate(cross, n=600, noise_nT=1.0, attitudes="survey", seed=9, errors=sim.errors,
                    survey_length_m=0.0)
    static = tmp_path / "static.csv"
    write_recording(rest.recording, static)
    out = tmp_path / "out"
    capsys.readouterr()
    rc = cli(["calibrate", str(rec), "--array", str(arr), "-o", str(out), "--no-report",
              "--static", str(static)])
    err = capsys.readouterr().err
    assert rc == 0, err
    post = az.from_netcdf(out / "posterior.nc")
    p = post["posterior"]
    for dim in ("sensor", "axis", "row", "col"):
        assert dim in p.dims
    for v in ("offset_nT", "matrix", "noise_nT", "scale", "nonorthogonality_deg",
              "misalignment_deg", "tmi_rms_nT", "tensor_rms_nT_per_m"):
        assert v in p.data_vars, v
    assert [str(s) for s in p["sensor"].values] == cross.names
    assert int(p.attrs["converged"]) == 1 and p.attrs["reference"] == cross.reference
    js = json.loads((out / "calibration.json").read_text())
    assert js["diagnostics"]["converged"] is True
    for s in cross.names:
        for q in QUANTITIES:
            for k in ("mean", "sd", "hdi90"):
                assert js["sensors"][s][q][k] is not None, (s, q, k)
    for k in ("mean", "sd", "hdi90"):
        assert js["field_total_nT"][k] is not None
    st = js["diagnostics"]["static_noise_nT"]
    assert set(st) == set(cross.names)
    assert np.allclose(np.array(list(st.values())), 1.0, rtol=0.15)
    assert "misfit" not in err                 # the model explains the noise


def test_cli_starved_budget_exit_3(cross, tmp_path, capsys):
    sim = simulate(cross, n=300, noise_nT=1.0, attitudes="tilt30", seed=10)
    rec = tmp_path / "rec.csv"
    write_recording(sim.recording, rec)
    out = tmp_path / "out"
    capsys.readouterr()
    rc = cli(["calibrate", str(rec), "--array", str(cross.path), "-o", str(out), "--no-report",
              "--max-steps", "1", "--seed", "1", "--posterior-path", "mcmc"])
    err = capsys.readouterr().err
    assert rc == 3, err
    js = json.loads((out / "calibration.json").read_text())
    assert js["diagnostics"]["converged"] is False
    assert "did not converge" in err and "NOT converge" in err
    import arviz as az

    assert int(az.from_netcdf(out / "posterior.nc")["posterior"].attrs["converged"]) == 0


def test_misfit_warning_when_noise_exceeds_static(cross, sphere):
    _, cal, _ = sphere
    ok = np.full((4, 3), 1.0)
    assert misfit_warnings(cal, ok)[1] == []
    at_rest, warns = misfit_warnings(cal, ok / 3.0)
    assert len(warns) == 4 and all(w.startswith("misfit: sensor") for w in warns)
    assert np.allclose(at_rest, 1 / 3, rtol=0.05)


def test_static_noise_is_detrended(cross):
    rest = simulate(cross, n=2000, noise_nT=2.0, attitudes="survey", seed=3,
                    survey_length_m=0.0)
    rest.recording.fields["s1"] = rest.recording.fields["s1"] + 50.0 * np.linspace(0, 1, 2000)[:,
                                                                                              None]
    sd = static_noise(rest.recording, cross.names)
    assert sd.shape == (4, 3)
    assert np.allclose(sd, 2.0, rtol=0.1)


# --------------------------------------------------------------------------- the model
def _small_model(cross, drift):
    sim = simulate(cross, n=400, noise_nT=1.0, attitudes="sphere", seed=21, drift_nT=drift)
    x = sim.recording.stacked(cross.names)
    F, src = field_for(sim.recording, cross)
    ls = calibrate_ls(x, F, 0, cross.names)
    pri = [priors_for("fluxgate")] * 4
    free = src != "F_ref"
    base = ArrayModel(x, F, 0, (ls.offsets, ls.matrices), free, (54000.0, 20.0), pri,
                      mean_weights=1 / ls.noise**2)
    return base, ls, free


@pytest.mark.parametrize("drift", [0.0, 30.0])
def test_moment_log_prob_equals_naive(cross, drift):
    base, ls, free = _small_model(cross, drift)
    rng = np.random.default_rng(0)
    th0 = base.pack(ls.offsets, ls.matrices, ls.noise, 54010.0 if free else None)
    th = th0 + rng.normal(size=(6, len(th0))) * np.where(np.abs(th0) > 100, 5.0, 1e-4)
    a, b = base.log_prob(th), base.log_prob_naive(th)
    assert np.all(np.isfinite(a))
    np.testing.assert_allclose(a, b, rtol=1e-6)


@pytest.mark.parametrize("drift", [0.0, 30.0])
def test_conditional_mean_maximises_full_posterior(cross, drift):
    """MarginalModel.conditional at fixed noise and F is the maximiser of ArrayModel.log_prob."""
    base, ls, free = _small_model(cross, drift)
    mm = MarginalModel(base)
    phi = np.concatenate([np.log(ls.noise * 1.05), [54015.0] if free else []])
    o, M = mm.conditional(phi[None])
    th = base.pack(o[0], M[0], ls.noise * 1.05, 54015.0 if free else None)
    L = base.layout
    lin = np.concatenate([np.concatenate([L.offset[i], L.matrix[i]]) for i in range(base.S)])

    def f(v):          # log posterior over the calibration only, noise and F fixed
        full = np.repeat(th[None], len(v), axis=0)
        full[:, lin] = v
        return base.log_prob(full)

    v0 = th[lin]
    h = np.where(np.isin(lin, np.concatenate(L.offset)), 1e-2, 1e-6)
    H = _hessian(f, v0, h)
    g = _grad(f, v0, h)
    cov = np.linalg.inv(-H)
    step = np.linalg.solve(-H, g)        # Newton step to the maximiser
    z = step / np.sqrt(np.diag(cov))
    assert np.max(np.abs(z)) < 0.05, np.max(np.abs(z))


# --------------------------------------------------------------------------- honesty
def test_small_honesty_check(cross):
    """Eight arrays drawn from the prior: 90 % HDIs contain the truth at a plausible rate."""
    pri = priors_for("fluxgate")
    rng = np.random.default_rng(2024)
    inside_o, inside_m = [], []
    for k in range(8):
        errors = draw_errors(4, 0, "fluxgate", pri, 1.0, rng)
        F = float(rng.normal(cross.field.total(), cross.field.sd_nT))
        sim = simulate(cross, n=500, noise_nT=1.0, attitudes=("sphere", "tilt30")[k % 2],
                       seed=100 + k, errors=errors, field_total_nT=F)
        cal, _ = calibrate(sim.recording, cross, method="bayes", seed=k, max_seconds=120)
        assert cal.converged
        for i, s in enumerate(cross.names):
            h = np.asarray(cal.sensors[s]["offset_nT"]["hdi90"])
            inside_o += list((h[:, 0] <= sim.truth.offsets[i]) & (sim.truth.offsets[i] <= h[:, 1]))
            hm = np.asarray(cal.sensors[s]["matrix"]["hdi90"])
            tm = sim.truth.matrices[i]
            keep = np.asarray(cal.sensors[s]["matrix"]["sd"]) > 0
            inside_m += list(((hm[..., 0] <= tm) & (tm <= hm[..., 1]))[keep])
    co, cm = np.mean(inside_o), np.mean(inside_m)
    print(f"honesty (8 arrays): offsets {100 * co:.0f} % of {len(inside_o)}, "
          f"matrix {100 * cm:.0f} % of {len(inside_m)}")
    assert 0.7 <= co <= 1.0
    assert 0.65 <= cm <= 1.0


# --------------------------------------------------------------------------- real data
def test_real_hmc5883l_noise_vs_static(real_data, tmp_path, capsys):
    """A real MEMS sensor: the posterior noise beside its noise at rest; the gap is misfit.

    The seed paper's model leaves ~1.6x the noise at rest (its row of the PSIS-LOO
    comparison); the richer model PSIS-LOO prefers takes part of it in, never below rest.
    """
    src = real_data / "hmc5883l_sensor_fusion"
    fs, st, arr = tmp_path / "fs.csv", tmp_path / "static.csv", tmp_path / "hmc.toml"
    assert cli(["convert", str(src / "full-sphere_hmc5883l_mag.csv"), "-o", str(fs),
                "--preset", "hmc5883l", "--array-out", str(arr)]) == 0
    assert cli(["convert", str(src / "unmoved-with-x-pointing-forward-10min_hmc5883l_mag.csv"),
                "-o", str(st), "--preset", "hmc5883l"]) == 0
    out = tmp_path / "out"
    capsys.readouterr()
    rc = cli(["calibrate", str(fs), "--array", str(arr), "-o", str(out), "--no-report",
              "--static", str(st)])
    err = capsys.readouterr().err
    assert rc == 0, err
    js = json.loads((out / "calibration.json").read_text())
    d = js["diagnostics"]
    assert d["converged"] is True
    static = np.array(d["static_noise_nT"]["s1"])
    post = js["sensors"]["s1"]["noise_nT"]["mean"]
    cmp_ = d["noise_vs_static"]["s1"]
    assert np.all((static > 90) & (static < 250))      # one to two counts of 91.7 nT
    sel = d["model_selection"]["s1"]
    base = next(r for r in sel["table"] if r["model"] == "base")
    print(f"HMC5883L: model {sel['chosen']}, noise {post:.0f} nT (base {base['noise_nT'][0]:.0f})"
          f", at rest {static.round(0)} nT per axis ({cmp_['at_rest_nT']:.0f} nT in the output "
          f"frame)")
    # hand rotation leaves ~1.6 x the noise at rest under the seed paper's model: misfit
    assert base["noise_nT"][0] > 1.5 * cmp_["at_rest_nT"]
    assert any(w.startswith("misfit: sensor s1") for w in js["warnings"])
    assert "misfit" in err
    # PSIS-LOO prefers a richer model, which leaves less noise, never below the noise at rest
    assert sel["chosen"] != "base"
    assert -base["delta"] > 4 * base["delta_se"]
    assert cmp_["at_rest_nT"] < post < base["noise_nT"][0]
    assert any(f"(the model '{sel['chosen']}'" in w for w in js["warnings"])
    # the in-sample residual is the chosen model's (its terms applied): about its own noise
    res = js["residuals"]["tmi_rms_nT"]["calibrated"]["s1"]
    assert js["residuals"]["model"] == d["chosen_model"]
    assert res < 1.15 * post, (res, post)

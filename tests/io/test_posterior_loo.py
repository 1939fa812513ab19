"""posterior.nc holds log_likelihood and observed_data: arviz.loo runs on it and agrees."""

import warnings

import numpy as np
import pytest
from fabricate import ONE_SENSOR_TOML

from bayescal.bayes.exact import ExactModel
from bayescal.bayes.pointwise import Pointwise, array_loglik, epoch_subset, pointwise_loo
from bayescal.bayes.priors import priors_for
from bayescal.calib.twostage import calibrate_ls
from bayescal.io.arrayfile import read_array
from bayescal.io.draws import draws_from_posterior
from bayescal.io.posterior import UNITS, posterior_tree, write_posterior
from bayescal.pipeline import calibrate
from bayescal.simulate import simulate

ONE = ONE_SENSOR_TOML


def _open(path):
    import arviz as az
    import xarray as xr

    tree = az.from_netcdf(path)
    assert set(xr.open_datatree(path, engine="h5netcdf").children) == set(tree.children)
    return tree


def _loo(tree):
    import arviz as az

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return az.loo(tree)


def _no_constant_variable(tree):
    """No posterior variable, and no entry of one, is the same in every draw."""
    import arviz as az

    post = tree["posterior"]
    for k in post.data_vars:
        a = post[k].values.reshape(-1, *post[k].shape[2:])
        fixed = np.all(a == a[:1], axis=0)
        assert not fixed.any(), f"{k} has entries that are the same in every draw"
        assert post[k].attrs["units"] == UNITS[k]
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)      # arviz warns on constant entries
        summ = az.summary(tree)
    assert np.all(np.isfinite(np.asarray(summ["r_hat"], float))), summ[summ["r_hat"].isna()]


def test_array_loglik_sums_to_the_exact_models_likelihood(cross_array):
    """Per epoch, the density whose sum is ExactModel.log_likelihood (up to a constant), with
    the noise in the calibrated frame and per raw axis."""
    arr = cross_array
    sim = simulate(arr, n=200, seed=4)
    x = sim.recording.stacked(arr.names)
    F = np.full(len(x), arr.field.total())
    ls = calibrate_ls(x, F, arr.ref_index, arr.names)
    pri = [priors_for(s.sensor_type, arr.priors, arr.path) for s in arr.sensors]
    rng = np.random.default_rng(0)
    for free, frame in ((False, "calibrated"), (True, "calibrated"), (False, "raw"),
                        (True, "raw")):
        ex = ExactModel(x, F, arr.ref_index, (ls.offsets, ls.matrices), free,
                        (arr.field.total(), 20.0), pri, noise_frame=frame)
        th0 = ex.pack(ls.offsets, ls.matrices, ls.noise, arr.field.total())
        th = th0 + rng.normal(size=(5, len(th0))) * 1e-4 * np.abs(th0)
        off, M, sig, Fd = ex.unpack(th)
        ll = array_loglik(x, F, off, M, sig, Fd if free else None, noise_frame=frame,
                          directions=ex._dirs)
        diff = ll.sum(axis=1) - ex.log_likelihood(off, M, sig, Fd)
        assert np.ptp(diff) < 1e-6 * np.abs(ll.sum(axis=1)).max(), diff
        assert np.ptp(ll.sum(axis=1)) > 1.0          # the draws differ: the test can fail


def test_epoch_subset_is_bounded():
    assert len(epoch_subset(1000, 100, max_values=10**6)) == 1000
    ep = epoch_subset(100_000, 4000, max_values=4_000_000)
    assert len(ep) == 1000 and ep[0] == 0 and ep[-1] == 99_999


def test_constant_variables_move_to_constant_data(tmp_path):
    rng = np.random.default_rng(1)
    D = 40
    vals = {"offset_nT": rng.normal(size=(D, 1, 3)), "matrix": np.tile(np.eye(3), (D, 1, 1, 1)),
            "field_total_nT": np.full(D, 50000.0), "noise_nT": rng.uniform(1, 2, (D, 1))}
    vals["matrix"][:, 0, 0, 0] += rng.normal(size=D) * 1e-3
    pw = Pointwise(rng.normal(-1, 0.1, (D, 5)), np.arange(5), 5, "test", 3)
    tree = posterior_tree(vals, 4, ["s1"], rng.normal(size=(4, 10)), {}, pointwise=pw,
                          observed={"readings": rng.normal(size=(5, 1, 3)), "t": np.arange(5.0)})
    assert "field_total_nT" not in tree["posterior"].data_vars
    assert float(tree["constant_data"]["field_total_nT"]) == 50000.0
    assert "s1[x,y]" in tree["posterior"]["matrix"].attrs["fixed_entries"]
    write_posterior(tree, tmp_path / "p.nc")
    back = draws_from_posterior(_open(tmp_path / "p.nc"), ["s1"])
    assert back["field_total_nT"].shape == (D,) and np.all(back["field_total_nT"] == 50000.0)
    assert np.array_equal(back["matrix"], vals["matrix"])          # rebuilt in full


def test_partly_fixed_variables_are_stacked_without_their_fixed_entries(tmp_path):
    """The reference's zero lower triangle is not in the posterior group: no NaN R-hat."""
    from bayescal.io.posterior import unstack

    rng = np.random.default_rng(3)
    D, names = 80, ["s2", "s1"]
    M = np.tile(np.eye(3), (D, 2, 1, 1)) + rng.normal(size=(D, 2, 3, 3)) * 1e-3
    M[:, 1][:, [1, 2, 2], [0, 0, 1]] = 0.0                # s1 the reference: upper triangular
    vals = {"offset_nT": rng.normal(size=(D, 2, 3)), "matrix": M,
            "noise_nT": rng.uniform(1, 2, (D, 2)),
            "misalignment_deg": np.concatenate([rng.normal(size=(D, 1, 3)),
                                                np.zeros((D, 1, 3))], axis=1)}
    tree = posterior_tree(vals, 4, names, rng.normal(size=(4, 20)), {})
    write_posterior(tree, tmp_path / "p.nc")
    tree = _open(tmp_path / "p.nc")
    m = tree["posterior"]["matrix"]
    assert m.dims == ("chain", "draw", "matrix_entry") and m.shape[-1] == 15
    assert "s1, y, x" not in list(m["matrix_entry"].values)
    assert m.attrs["fixed_entries"] == "s1[y,x] s1[z,x] s1[z,y]"
    assert tree["posterior"]["misalignment_deg"].shape[-1] == 3     # the reference's zeros out
    _no_constant_variable(tree)
    full = unstack(tree, "matrix")
    assert full.dims == ("chain", "draw", "sensor", "row", "col")
    assert np.array_equal(full.sel(sensor="s1").values.reshape(D, 3, 3), M[:, 1])
    back = draws_from_posterior(tree, ["s1", "s2"])                # another sensor order
    assert np.array_equal(back["matrix"], M[:, ::-1])
    assert np.array_equal(back["misalignment_deg"][:, 0], np.zeros((D, 3)))


def _check_file(run, tmp_path, recording):
    path = tmp_path / "posterior.nc"
    write_posterior(run.posterior, path)
    tree = _open(path)
    _no_constant_variable(tree)
    ours = run.calibration.diagnostics["loo"]
    ref = _loo(tree)
    assert np.isfinite(float(ref.elpd)) and np.isfinite(float(ref.se))
    # arviz's r_eff (from the posterior's ESS) against bayescal's 1: the same to Monte Carlo error
    assert abs(float(ref.elpd) - ours["elpd"]) < 0.05 * ours["se"], (float(ref.elpd), ours)
    ll, obs = tree["log_likelihood"], tree["observed_data"]
    ep = ll["epoch"].values
    assert ll.attrs["epochs_total"] == recording.n and len(ep) == ours["epochs_stored"]
    names = list(obs["sensor"].values)
    assert np.allclose(obs["readings"].values, recording.stacked(names)[ep])
    assert obs["readings"].attrs["units"] == "nT"
    return tree, ours


def test_array_posterior_nc_runs_az_loo(cross_array, tmp_path):
    sim = simulate(cross_array, n=600, seed=2)
    run = calibrate(sim.recording, cross_array, seed=0, holdout=False)
    tree, ours = _check_file(run, tmp_path, sim.recording)
    assert tree["log_likelihood"].attrs["datum_dims"] == 12
    # the array model's own numbers: p_loo about the number of free parameters (~50)
    assert 10 < ours["p_loo"] < 80, ours


def test_one_sensor_posterior_nc_runs_az_loo(tmp_path):
    (tmp_path / "one.toml").write_text(ONE)
    arr = read_array(tmp_path / "one.toml")
    sim = simulate(arr, n=600, seed=3)
    run = calibrate(sim.recording, arr, seed=0, holdout=False)
    tree, ours = _check_file(run, tmp_path, sim.recording)
    assert tree["log_likelihood"].attrs["datum_dims"] == 1
    # beside the model comparison's own PSIS-LOO of the chosen model (other draws, a subsample
    # of epochs): per epoch, within its standard error
    ms = run.calibration.diagnostics["model_selection"]["s1"]
    row = next(r for r in ms["table"] if r["chosen"])
    n = sim.recording.n
    assert abs(row["elpd"] / n - ours["elpd_per_epoch"]) < max(row["se"], ours["se"]) / n, (
        row, ours)


def test_pointwise_loo_of_a_known_case():
    rng = np.random.default_rng(0)
    ll = rng.normal(-1.0, 0.01, size=(400, 30))
    out = pointwise_loo(Pointwise(ll, np.arange(30), 60, "test", 1))
    assert abs(out["elpd_per_epoch"] + 1.0) < 0.01 and out["elpd_all_epochs"] == pytest.approx(
        60 * out["elpd_per_epoch"])


def test_arbitrary_units_loo_is_of_the_raw_readings(tmp_path):
    """Readings 5.6 x short of nT (calibrated to the site field): both LOOs of the raw data."""
    (tmp_path / "one.toml").write_text(ONE)
    arr = read_array(tmp_path / "one.toml")
    sim = simulate(arr, n=400, seed=5)
    rec = sim.recording
    rec.fields["s1"] = np.asarray(rec.fields["s1"], float) / 5.6
    run = calibrate(rec, arr, seed=0, holdout=False)
    assert run.calibration.diagnostics["units"].get("applied_factor"), run.calibration.warnings
    _check_file(run, tmp_path, rec)

"""Ridge coordinates of the one-sensor model: exact change of variables, planar turns converge."""

from dataclasses import replace

import numpy as np
import pytest
from fabricate import ONE_SENSOR_TOML

from bayescal.bayes.priors import priors_for
from bayescal.bayes.selection import khat_threshold, sensor_posterior
from bayescal.bayes.sensor_model import ModelSpec, SensorModel
from bayescal.bayes.sensor_ridge import RidgeCoordinates, is_planar, turn_frame
from bayescal.bayes.terms import SensorData
from bayescal.io.arrayfile import read_array
from bayescal.simulate import simulate

F0 = 50000.0


def planar(tmp_path, sensor_type, field_sd, n=600, noise=1.0, seed=1):
    """A one-sensor planar turn (heading only) with its true offset and matrix (own frame)."""
    toml = ONE_SENSOR_TOML.replace('"fluxgate"', f'"{sensor_type}"').replace(
        "sd_nT = 20.0", f"sd_nT = {field_sd}")
    path = tmp_path / "one.toml"
    path.write_text(toml)
    arr = read_array(path)
    sim = simulate(arr, n=n, noise_nT=noise, attitudes="planar", seed=seed)
    x = sim.recording.stacked(["s1"])[:, 0]
    data = SensorData(x=x, t=np.asarray(sim.recording.t, float), F=np.full(n, F0),
                      f_known=False, field_sd=field_sd)
    C = sim.errors[0].matrix()
    Ci = np.linalg.inv(C)
    return data, sim.errors[0].offset(), np.linalg.cholesky(Ci.T @ Ci).T


def _model(data, sensor_type, field_sd, spec=None):
    return SensorModel(spec or ModelSpec(), data, priors_for(sensor_type), (F0, field_sd))


@pytest.mark.parametrize(("field_sd", "known", "anchor"),
                         [(15000.0, False, "scale"), (20.0, False, "field"),
                          (20.0, True, "field")])
def test_change_of_variables_is_exact(tmp_path, field_sd, known, anchor):
    """Round trip to the model's parameters, and the analytic log Jacobian = finite differences."""
    data, _, _ = planar(tmp_path, "mems", field_sd, n=300, noise=100.0)
    if known:
        data = replace(data, f_known=True)
    model = _model(data, "mems", field_sd, ModelSpec().plus("drift"))
    rc = RidgeCoordinates(model)
    assert rc.anchor == anchor and rc.dim == model.dim
    rng = np.random.default_rng(0)
    for _ in range(3):
        U = np.triu(np.eye(3) + rng.normal(scale=0.05, size=(3, 3)))
        th = model.pack(rng.normal(scale=3000.0, size=3), U, [rng.normal(scale=50, size=3)],
                        F0 * 1.02, 120.0)
        ph = rc.from_theta(th[None])[0]
        assert np.allclose(rc.to_theta(ph[None])[0], th, rtol=1e-9, atol=1e-7)
        fd = np.linalg.slogdet(rc.jacobian(ph))[1]
        assert abs(fd - rc.log_jacobian(ph[None], th[None])[0]) < 1e-5


def test_turn_frame_finds_the_plane(tmp_path):
    data, _, _ = planar(tmp_path, "fluxgate", 20.0, n=300)
    R = turn_frame(data.x)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0
    y = (data.x - data.x.mean(0)) @ R.T
    assert y[:, 2].std() < 1e-3 * y[:, :2].std()           # the turned z is the plane normal
    assert is_planar(data.x)
    sphere = np.random.default_rng(0).normal(size=(500, 3))
    assert not is_planar(sphere)


@pytest.mark.parametrize(("sensor_type", "field_sd", "noise"),
                         [("mems", 15000.0, 100.0), ("fluxgate", 20.0, 1.0)])
def test_planar_turn_posterior_is_checked_and_holds_the_truth(tmp_path, sensor_type, field_sd,
                                                               noise):
    """A planar turn: PSIS accepts the ridge-coordinate Laplace fit; the truth is inside.

    The simulated sensor's axes are slightly off the turn's axis, so its z
    reading moves by ~10 nT with the heading: at 1 nT of noise that fixes the
    tilt terms, at 100 nT it does not.
    """
    data, O, U = planar(tmp_path, sensor_type, field_sd, noise=noise, seed=2)
    model = _model(data, sensor_type, field_sd)
    post = sensor_posterior(model, model.pack(np.zeros(3), np.eye(3), noise=noise,
                                              field_nT=F0), seed=0, S=1000, mcmc=False)
    assert post.converged and post.path == "psis"
    assert post.diagnostics["coordinates"] == "ridge"
    assert post.khat <= khat_threshold(post.diagnostics["proposals"])
    p = model.unpack(post.draws)
    z = (p["offset"].mean(0) - O) / p["offset"].std(0)
    assert np.all(np.abs(z) < 3.5), z
    iu = np.triu_indices(3)
    zu = (p["upper"].mean(0) - U)[iu] / p["upper"].std(0)[iu]
    assert np.all(np.abs(zu) < 3.5), zu
    # what the turn leaves undetermined keeps the prior's width: the scale along the ridge
    # (the z scale with a free field; with a known one the in-plane scale, which moves the
    # axial field and so the z scale with it) and, in the noise of a MEMS, the tilt terms
    dsd, osd = model.priors.entry_sd()
    sd = post.draws.std(0)
    assert max(sd[model.names.index(k)] for k in ("log_U_xx", "log_U_zz")) > 0.5 * dsd
    tilt = sd[model.names.index("U_xz/U_xx")]
    assert tilt > 0.5 * osd if noise > 10 else tilt < 0.5 * osd


def test_real_z_turn_converges_by_psis(real_data, tmp_path):
    """The HMC5883L turned once about z (17 % of the sphere): checked, at the prior's width."""
    from bayescal.cli import main
    from bayescal.io.recording import read_recording

    src = (real_data / "hmc5883l_sensor_fusion"
           / "rotate-ccw-around-z-pointing-up_hmc5883l_mag.csv")
    rec, arr = tmp_path / "rec.csv", tmp_path / "array.toml"
    assert main(["convert", str(src), "--preset", "hmc5883l", "-o", str(rec),
                 "--array-out", str(arr)]) == 0
    array = read_array(arr)
    x = read_recording(rec, sensors=array.names).stacked(array.names)[:, 0]
    fprior = (array.field.total(), array.field.sd_nT)
    data = SensorData(x=x, t=np.arange(len(x)) * 0.002, F=np.full(len(x), fprior[0]),
                      f_known=False, field_sd=fprior[1])
    model = SensorModel(ModelSpec(), data, priors_for("mems"), fprior)
    start = model.pack(np.zeros(3), np.eye(3), noise=200.0, field_nT=fprior[0])
    for seed in (0, 1):
        post = sensor_posterior(model, start, seed=seed, S=1000, mcmc=False)
        assert post.converged and post.diagnostics["coordinates"] == "ridge", post.diagnostics
        assert post.khat < 0.6 and post.ess > 300
    dsd, _ = model.priors.entry_sd()
    sd = post.draws.std(0)
    assert sd[model.names.index("log_U_zz")] > 0.7 * dsd         # the z scale: the prior's
    assert sd[model.names.index("offset_z")] > 3000.0             # the axial offset: wide
    assert sd[model.names.index("U_xy/U_xx")] < 0.1 * dsd         # the in-plane shape: fixed

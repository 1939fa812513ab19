"""The planar turn's field model and the ridge coordinates: exact maps, exact Jacobian,
moments against epochs, and a Laplace fit that PSIS accepts where the collapsed one fails."""

from __future__ import annotations

import numpy as np
import pytest

from bayescal.bayes.engine import sample_posterior
from bayescal.bayes.exact import ExactModel
from bayescal.bayes.priors import priors_for
from bayescal.bayes.ridge import RidgeModel, planar_normal
from bayescal.calib.twostage import calibrate_ls
from bayescal.io.arrayfile import read_array
from bayescal.simulate import simulate


@pytest.fixture(scope="module")
def cross(request):
    return read_array(request.config.rootpath / "data" / "cross4-demo.toml")


def _planar(array, n, drift=0.0, seed=2, planar=True):
    s = simulate(array, n=n, noise_nT=1.0, attitudes="planar", seed=seed, drift_nT=drift)
    x = s.recording.stacked(array.names)
    free = not drift
    F = np.full(n, array.field.total()) if free else s.recording.f_ref
    pri = [priors_for("fluxgate")] * len(array.names)
    normal = planar_normal(x, array.ref_index, np.ones(n))
    centre = (s.truth.offsets + 20.0, s.truth.matrices)
    ex = ExactModel(x, F, array.ref_index, centre, free,
                    (array.field.total(), array.field.sd_nT), pri,
                    planar_normal=normal if planar else None)
    th = ex.pack(s.truth.offsets, s.truth.matrices, np.ones(4), array.field.total())
    return s, ex, th, normal


def test_planar_detected_only_on_a_planar_turn(cross):
    _, _, _, normal = _planar(cross, 200)
    assert normal is not None and abs(normal[2]) > 0.99
    t = simulate(cross, n=200, noise_nT=1.0, attitudes="tilt30", tilt_deg=10.0, seed=2)
    assert planar_normal(t.recording.stacked(cross.names), 0, np.ones(200)) is None
    # a MEMS-sized noise (300 nT) on a planar turn is still planar: the sensors' noise is
    # independent, a tilt moves them together
    m = simulate(cross, n=200, noise_nT=300.0, attitudes="planar", seed=2)
    assert planar_normal(m.recording.stacked(cross.names), 0, np.ones(200)) is not None
    t = simulate(cross, n=200, noise_nT=300.0, attitudes="tilt30", tilt_deg=3.0, seed=2)
    assert planar_normal(t.recording.stacked(cross.names), 0, np.ones(200)) is None


@pytest.mark.parametrize("drift", [0.0, 30.0])
def test_planar_moments_equal_epoch_by_epoch(cross, drift):
    _, ex, th, _ = _planar(cross, 150, drift)
    rng = np.random.default_rng(0)
    pts = th + rng.normal(0, 1, (4, ex.ndim)) * np.where(np.abs(th) > 10, 1.0, 1e-4)
    fast, naive = ex.log_prob(pts), ex.log_prob_naive(pts)
    assert np.all(np.isfinite(fast))
    np.testing.assert_allclose(fast, naive, rtol=1e-8, atol=1e-3)


@pytest.mark.parametrize("planar", [True, False])
def test_ridge_map_and_jacobian_exact(cross, planar):
    """Planar: the axial ridge's coordinates; sphere model: the scale-with-F ridge's."""
    _, ex, th, _ = _planar(cross, 150, planar=planar)
    rm = RidgeModel(ex, th)
    rng = np.random.default_rng(1)
    pts = th + rng.normal(0, 1, (3, ex.ndim)) * np.where(np.abs(th) > 10, 30.0, 3e-3)
    r = rm.from_exact(pts)
    back, logj = rm.to_exact(r)
    np.testing.assert_allclose(back, pts, rtol=1e-9, atol=1e-8)
    # log |det d theta / d theta'| against central differences
    n = ex.ndim
    for k in range(2):
        eps = np.full(n, 1e-6)
        e, _ = rm.to_exact(np.vstack([r[k] + np.diag(eps), r[k] - np.diag(eps)]))
        J = (e[:n] - e[n:]).T / (2 * eps)
        assert abs(np.linalg.slogdet(J)[1] - logj[k]) < 1e-5
    np.testing.assert_allclose(rm.log_prob(r), ex.log_prob(pts) + logj, rtol=1e-9)


def test_engine_takes_the_ridge_laplace_on_a_planar_turn(cross):
    """The collapsed Gaussian fails on a planar turn; the ridge fit passes PSIS, and is honest."""
    s = simulate(cross, n=600, noise_nT=1.0, attitudes="planar", seed=4)
    x = s.recording.stacked(cross.names)
    F = np.full(len(x), cross.field.total())
    post = sample_posterior(x, F, cross, calibrate_ls(x, F, 0, cross.names), seed=1,
                            max_seconds=60)
    d = post.diagnostics
    assert d["field_model"] == "planar" and d["psis_proposal"] == "ridge"
    assert d["noise_frame"] == "raw"   # per raw axis, as the simulator adds it
    assert d["posterior_path"] == "psis" and d["psis_khat"] < d["psis_khat_threshold"]
    assert d["converged"] and d["psis_ess"] >= 400
    z = []
    for i, name in enumerate(cross.names):
        q = post.calibration.sensors[name]
        for key, tv in (("offset_nT", s.truth.offsets[i]), ("matrix", s.truth.matrices[i])):
            sd = np.asarray(q[key]["sd"])
            keep = sd > 0
            z += list((np.asarray(q[key]["mean"]) - tv)[keep] / sd[keep])
    assert np.max(np.abs(z)) < 4.0


def test_planar_likelihood_blind_to_the_scale_of_the_whole_turn(cross):
    """b -> h b + delta a (every row, offset and noise sd scaled, the axial field moved so the
    circle stays on |B| = F) leaves the planar likelihood unchanged: only the prior (through
    the z offsets) fixes h, and a sphere-biased start can sit far along it (issue 9)."""
    s, ex, _, _ = _planar(cross, 400)
    t = s.truth
    th = ex.pack(t.offsets, t.matrices, np.ones(4), cross.field.total())
    off, M, sig, F = ex.unpack(th[None])
    a = ex.axis(M)[0]
    beta = th[-1]
    Bh = np.sqrt(F[0] ** 2 - beta**2)
    lls, lps = [], []
    for h in (0.97, 1.0, 1.04):
        bp = np.sqrt(F[0] ** 2 - (h * Bh) ** 2)
        delta = bp - h * beta
        Op = off[0] - delta * np.linalg.solve(M[0], np.broadcast_to(a, (4, 3))[..., None])[
            ..., 0] / h
        tp = ex.pack(Op[None], h * M, h * sig, F, beta=np.array([bp]))
        o2, M2, s2, F2 = ex.unpack(tp)
        lls.append(ex.log_likelihood(o2, M2, s2, F2, tp[:, -1])[0])
        lps.append(ex.log_prob(tp)[0])
    assert np.ptp(lls) < 0.05
    # the prior is what tells the scales apart: the z offsets move by ~F^2/beta per unit h
    assert lps[1] - max(lps[0], lps[2]) > 20.0

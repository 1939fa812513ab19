"""The planar turn's seed: the circles fix the in-plane calibration, and the ridge fit from it
reaches the mode that a fit from the truth reaches."""

from __future__ import annotations

import numpy as np
import pytest

from bayescal.bayes.exact import ExactModel
from bayescal.bayes.importance import ImportanceResult
from bayescal.bayes.planarseed import planar_family, planar_map_seed
from bayescal.bayes.priors import priors_for
from bayescal.bayes.ridge import RidgeModel, fit, planar_normal
from bayescal.bayes.ridgepath import _exact_cov, ridge_start_fit
from bayescal.io.arrayfile import read_array
from bayescal.simulate import simulate


def _sim(request, name, n, seed):
    array = read_array(request.config.rootpath / "data" / name)
    S = len(array.names)
    noise = np.linspace(0.5, 2.5, S)
    s = simulate(array, n=n, noise_nT=noise, attitudes="planar", seed=seed)
    return array, s, s.recording.stacked(array.names), noise


@pytest.mark.parametrize("name", ["ring8.toml", "cross4-demo.toml"])
def test_seed_in_plane_calibration_is_the_truth_up_to_the_scale_symmetry(request, name):
    array, s, x, noise = _sim(request, name, 3000, 4)
    ref, S = array.ref_index, len(array.names)
    pri = [priors_for("fluxgate")] * S
    F = array.field.total()
    off, M, sig, beta = planar_map_seed(x, np.ones(len(x)), ref, pri, F)
    fam = planar_family(x, np.ones(len(x)), ref)
    # each matrix on its sensor's in-plane raw directions: the seed's is the truth's up to
    # one rotation of the output frame and the scale h (what only the prior fixes)
    Ds = np.concatenate([M[i] @ fam["A"][i] for i in range(S)], axis=1)
    Dt = np.concatenate([s.truth.matrices[i] @ fam["A"][i] for i in range(S)], axis=1)
    u, w, vt = np.linalg.svd(Dt @ Ds.T)
    Q = u @ vt
    h = np.sum(w) / np.sum(Ds * Ds)
    rel = np.linalg.norm(h * Q @ Ds - Dt) / np.linalg.norm(Dt)
    assert rel < 2e-4, rel          # noise ~1 nT on 50,000 nT circles: ~1e-5
    assert abs(1.0 / h - 1.0) < 3 * 0.02, h   # the scale within the prior's scale sd
    # the field's axial component: the mean field over the full turn (its horizontal part
    # averages to ~300 nT over 3000 headings); h 1 % off moves beta by ~B_h^2 / beta / 100
    beta_true = np.linalg.norm(s.true_fields[:, ref].mean(axis=0))
    assert abs(abs(beta) - beta_true) < 0.02 * F, (beta, beta_true)
    # the noise sd: the scatter across each plane, in the calibrated frame
    np.testing.assert_allclose(sig, noise, rtol=0.1)
    # the truth's offsets are prior draws: the seed's are at most a few prior sds from them
    assert np.all(np.abs(off - s.truth.offsets) < 4 * pri[0].offset_sd_nT)


def _mode_lp(model, rf):
    """The exact model's log density at a ridge fit's mode."""
    return model.log_prob(rf.ridge.to_exact(rf.theta(rf.z_mode[None]))[0])[0]


def test_ridge_fit_on_a_planar_turn_reaches_the_fit_from_the_truth(request):
    array, s, x, noise = _sim(request, "cross4-demo.toml", 3000, 7)
    ref, S = array.ref_index, len(array.names)
    pri = [priors_for("fluxgate")] * S
    fp = (array.field.total(), array.field.sd_nT)
    w = np.ones(len(x))
    normal = planar_normal(x, ref, w)
    assert normal is not None
    # a centre as the collapsed fit gives it on the sphere's model for many sensors: 9 % high
    centre = (s.truth.offsets * 0.0, s.truth.matrices * 1.09)
    F = np.full(len(x), fp[0])
    model = ExactModel(x, F, ref, centre, True, fp, pri, planar_normal=normal)
    exact = ExactModel(x, F, ref, centre, True, fp, pri)
    z = np.zeros(0)
    imp = ImportanceResult(np.zeros((0, exact.ndim)), z, z, z, np.inf, 0.7, 0.0, 0)
    phi = np.concatenate([np.log(noise * 1.1), [fp[0]]])
    with np.errstate(all="ignore"):
        rf = ridge_start_fit(model, exact, imp, phi)
        th_t = model.pack(s.truth.offsets, s.truth.matrices, noise, fp[0])
        m_t = model.recentred(s.truth.offsets, s.truth.matrices)
        rf_t = fit(RidgeModel(m_t, th_t), th_t, _exact_cov(rf))
        lp, lp_t = _mode_lp(model, rf), _mode_lp(model, rf_t)
    assert lp > lp_t - 1.0, (lp, lp_t)

"""The field-direction density: exactness of the new terms and the bias they remove."""

from __future__ import annotations

import numpy as np
import pytest

from bayescal.bayes.direction import acg_profile, whitened_mode
from bayescal.bayes.exact import ExactModel
from bayescal.bayes.priors import priors_for
from bayescal.io.arrayfile import read_array
from bayescal.simulate import draw_errors, simulate


@pytest.fixture(scope="module")
def cross(request):
    return read_array(request.config.rootpath / "data" / "cross4-demo.toml")


def _tilted(cross, n, tilt, seed):
    rng = np.random.default_rng(seed)
    errors = draw_errors(4, cross.ref_index, "mems", noise_nT=None, rng=rng, ranges="mems")
    noise = np.array([e.noise_nT for e in errors])
    s = simulate(cross, n=n, noise_nT=noise, attitudes="tilt30", seed=seed, errors=errors,
                 tilt_deg=tilt)
    return s, s.recording.stacked(cross.names), noise


def _models(cross, s, x, direction):
    F0 = cross.field.total()
    return ExactModel(x, np.full(len(x), F0), cross.ref_index,
                      (s.truth.offsets, s.truth.matrices), True, (F0, cross.field.sd_nT),
                      [priors_for("mems")] * 4, direction=direction)


def test_acg_profile_recovers_a_known_density():
    """Tyler's fixed point: the ACG's shape matrix from its own draws, and a uniform sphere ~ I."""
    rng = np.random.default_rng(0)
    L = np.diag([4.0, 1.0, 0.25])
    v = rng.multivariate_normal(np.zeros(3), L, size=20000)
    _, Lh = acg_profile(v[None], np.ones(len(v)))
    np.testing.assert_allclose(Lh[0], L, atol=0.08)
    u = rng.standard_normal((20000, 3))
    lp, Lu = acg_profile(u[None], np.ones(len(u)))
    np.testing.assert_allclose(Lu[0], np.eye(3), atol=0.05)
    assert 0 <= lp[0] < 10    # a profile over 5 parameters gains ~chi2(5)/2 on uniform data


@pytest.mark.parametrize("direction", ["acg", "conditional"])
def test_direction_terms_equal_epoch_by_epoch(cross, direction):
    """Moments (plus the per-epoch direction sum) against the raw per-epoch density."""
    s, x, noise = _tilted(cross, 600, 30.0, seed=3)
    ex = _models(cross, s, x, direction)
    th0 = ex.pack(s.truth.offsets, s.truth.matrices, noise, cross.field.total())
    rng = np.random.default_rng(1)
    for step in (1e-4, 1e-2):
        th = th0 + rng.standard_normal((6, ex.ndim)) * step * np.maximum(1.0, np.abs(th0))
        a, b = ex.log_prob(th), ex.log_prob_naive(th)
        assert np.all(np.isfinite(a))
        # the ACG's warm-started fixed point is converged to ~1e-3 log units
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6 if direction == "conditional" else 0.05)
    # the moments' centre changes rounding only (the conditioning anchor is kept)
    ex2 = ex.recentred(s.truth.offsets + 300.0, s.truth.matrices * 1.01)
    np.testing.assert_allclose(ex2.log_prob(th0[None]), ex.log_prob(th0[None]),
                               atol=1e-6 if direction == "conditional" else 0.05)


def _mode_z(ex, th0):
    """The posterior mode's distance from the truth in Laplace sds, and its log-density gain."""
    D = len(th0)
    h = np.abs(th0) * 1e-5 + 1e-4
    E = np.eye(D) * h
    pts = [th0 + a * E[i] + b * E[j] for i in range(D) for j in range(D)
           for a, b in ((1, 1), (1, -1), (-1, 1), (-1, -1))]
    v = ex.log_prob(np.array(pts)).reshape(D, D, 4)
    H = (v[..., 0] - v[..., 1] - v[..., 2] + v[..., 3]) / (4 * h[:, None] * h[None])
    C = np.linalg.inv(-(H + H.T) / 2)
    th = whitened_mode(ex.log_prob, th0, C)
    return (th - th0) / np.sqrt(np.diag(C)), float(ex.log_prob(th) - ex.log_prob(th0))


def test_conditional_direction_removes_the_partial_turn_bias(cross):
    """A MEMS cross turned +-30 deg, 3000 epochs: with the uniform direction density the mode
    is several posterior sds off the truth along the weakly determined directions and beats
    it by far more than the chi2(D)/2 ~ D/2 of an unbiased fit; given the directions it is
    within the sampling scatter."""
    s, x, noise = _tilted(cross, 3000, 30.0, seed=5)
    out = {}
    for direction in ("uniform", "conditional"):
        ex = _models(cross, s, x, direction)
        th0 = ex.pack(s.truth.offsets, s.truth.matrices, noise, cross.field.total())
        out[direction] = _mode_z(ex, th0)
    D = len(th0)
    cal = np.concatenate([np.r_[ex.layout.offset[i], ex.layout.matrix[i]] for i in range(4)])
    zu, gain_u = out["uniform"]
    zc, gain_c = out["conditional"]
    # measured: uniform max |z| 7.3 (z offsets and scales), gain 59; conditional 2.1, 35
    assert np.max(np.abs(zu[cal])) > 5.0 and gain_u > D / 2 + 5 * np.sqrt(D / 2)
    assert np.max(np.abs(zc[cal])) < 3.5 and np.sqrt(np.mean(zc[cal] ** 2)) < 1.5
    assert gain_c < D / 2 + 3 * np.sqrt(D / 2)


@pytest.fixture(scope="module")
def tilted_pair(tmp_path_factory):
    from test_exact import PAIR

    p = tmp_path_factory.mktemp("pair") / "pair.toml"
    p.write_text(PAIR)
    return read_array(p)


def test_sampler_with_the_conditional_density_agrees_with_naive_emcee(tilted_pair):
    """2 sensors, 80 epochs turned +-30 deg: the engine's exact posterior given the directions
    (moments plus the per-epoch Jacobian) has the quantiles of a long emcee run on the
    per-epoch density within Monte Carlo error."""
    from scipy import stats
    from test_exact import _columns, _naive_emcee

    from bayescal.bayes.engine import sample_posterior
    from bayescal.calib.twostage import calibrate_ls

    pair = tilted_pair
    s = simulate(pair, n=80, noise_nT=1.0, attitudes="tilt30", seed=4, tilt_deg=30.0)
    x = s.recording.stacked(pair.names)
    F = np.full(len(x), pair.field.total())
    ls = calibrate_ls(x, F, pair.ref_index, pair.names)
    post = sample_posterior(x, F, pair, ls, seed=1, robust=False, max_seconds=60, path="mcmc",
                            direction="conditional")
    d = post.diagnostics
    assert d["converged"] and d["direction_density"] == "conditional"
    v = post.values
    ex = ExactModel(x, F, pair.ref_index, (v["offset_nT"].mean(0), v["matrix"].mean(0)), True,
                    (pair.field.total(), pair.field.sd_nT), [priors_for("fluxgate")] * 2,
                    direction="conditional")
    start = ex.pack(v["offset_nT"], v["matrix"], v["noise_nT"], v["field_total_nT"])
    chain, ess_naive = _naive_emcee(ex, start, 3000, seed=7)
    naive = _columns(*ex.unpack(chain))
    mine = _columns(v["offset_nT"], v["matrix"], v["noise_nT"], v["field_total_nT"])
    assert ess_naive > 2000
    sd = naive.std(axis=0)
    ess = min(d["ess_bulk_min"], d["ess_tail_min"])
    for p in (0.05, 0.5, 0.95):
        dq = (np.quantile(mine, p, axis=0) - np.quantile(naive, p, axis=0)) / sd
        mc = (np.sqrt(p * (1 - p)) / stats.norm.pdf(stats.norm.ppf(p))
              * np.sqrt(1 / ess + 1 / ess_naive))
        assert np.max(np.abs(dq)) < 4.0 * mc, (p, np.round(dq / mc, 2))


def test_auto_uses_the_conditional_density_on_partial_coverage_only(cross):
    from bayescal.bayes.direction import direction_density

    for att, want in (("sphere", "uniform"), ("tilt30", "conditional")):
        s = simulate(cross, n=3000, noise_nT=1.0, attitudes=att, seed=2, tilt_deg=10.0)
        x = s.recording.stacked(cross.names)
        got = direction_density("auto", x, s.truth.offsets, s.truth.matrices, np.ones(4))
        assert got == want
    assert direction_density("uniform", x, s.truth.offsets, s.truth.matrices, np.ones(4)) \
        == "uniform"

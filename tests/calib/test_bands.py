"""Bands as quadratic forms in the reading, against the draw-by-draw bands they replace."""

import numpy as np
import pytest

from bayescal.calib.bands import band_model, check_band, draw_by_draw
from bayescal.calib.tensor import tensor_operator
from bayescal.io.draws import Draws


def fake_draws(cal, D=2000, seed=0, offset_sd=3.0, matrix_sd=2e-4, bimodal=False):
    """Gaussian draws about a calibration (or, with ``bimodal``, two far-apart offsets)."""
    rng = np.random.default_rng(seed)
    S = len(cal.names)
    O = cal.offsets[None] + offset_sd * rng.standard_normal((D, S, 3))
    if bimodal:
        O[: D // 2, :, 0] += 400.0
    M = cal.matrices[None] + matrix_sd * rng.standard_normal((D, S, 3, 3))
    noise = np.abs(1.0 + 0.02 * rng.standard_normal((D, S)))
    return Draws(names=list(cal.names), values={"offset_nT": O, "matrix": M, "noise_nT": noise})


@pytest.fixture(scope="module")
def setup(cross_cal_ls, cross_sim):
    cal = cross_cal_ls
    draws = fake_draws(cal)
    op = tensor_operator(cal.positions)
    x = cross_sim.recording.stacked(cal.names)[:40]
    return cal, draws, op, x


def test_moments_are_exact(setup):
    """Mean and sd of each tensor element over the draws: the quadratic form is exact."""
    cal, draws, op, x = setup
    m = band_model(cal, draws, level=90, operator=op)
    ev = m.evaluate(x)
    O, M = draws["offset_nT"], draws["matrix"]
    b = np.einsum("dsab,dnsb->dnsa", M, x[None] - O[:, None])
    g = b.reshape(*b.shape[:2], -1) @ m.W.T
    np.testing.assert_allclose(ev["G_cal_sd"], g.std(axis=0, ddof=1), rtol=1e-7)
    mid = 0.5 * (ev["G_lo"] + ev["G_hi"])
    np.testing.assert_allclose(mid, g.mean(axis=0), atol=1e-6 * np.abs(g).max())
    F = np.linalg.norm(b, axis=3)
    Fmid = 0.5 * (ev["F_lo"] + ev["F_hi"])
    np.testing.assert_allclose(Fmid, F.mean(axis=0), atol=1e-3)


def test_bands_equal_draw_by_draw_within_monte_carlo_error(setup):
    cal, draws, op, x = setup
    m = band_model(cal, draws, level=90, operator=op)
    ev = m.evaluate(x)
    ref = draw_by_draw(draws["offset_nT"], draws["matrix"], m.noise, x, m.W, 90, n_noise=4,
                       seed=5)
    n = draws.n * 4
    # Monte Carlo sd of a 5 % quantile of a normal: sd * sqrt(q (1 - q) / n) / pdf(z_q)
    for key, lo_k, hi_k in (("G", "G_lo", "G_hi"), ("F", "F_lo", "F_hi"),
                            ("field", "field_lo", "field_hi")):
        sd = (ev[hi_k] - ev[lo_k]) / (2 * 1.6448536)
        se = sd * np.sqrt(0.05 * 0.95 / n) / 0.10313564
        for mine, theirs in ((ev[lo_k], ref[key][0]), (ev[hi_k], ref[key][1])):
            z = np.abs(mine - theirs) / se
            assert z.max() < 5.0, key
            assert 0.4 < np.mean(z) < 1.3, key     # the spread of MC error, not zero, not more
    assert check_band(m, draws, x[:5]).ok


def test_check_catches_non_gaussian_draws(setup):
    cal, _, op, x = setup
    draws = fake_draws(cal, bimodal=True)
    m = band_model(cal, draws, level=90, operator=op)
    c = check_band(m, draws, x[:5])
    assert not c.ok and c.worst > 5


def test_without_draws_the_band_is_noise_only(setup):
    cal, _, op, x = setup
    m = band_model(cal, None, level=90, operator=op)
    ev = m.evaluate(x)
    assert ev["G_cal_sd"] is None and m.draws == 0
    np.testing.assert_allclose((ev["G_hi"] - ev["G_lo"]) / 2, 1.6448536 * m.noise_sd_G[None]
                               .repeat(len(x), 0), rtol=1e-6)
    np.testing.assert_allclose(ev["fields"], cal.correct(x))


def test_a_reading_variance_adds_through_the_point_matrix(setup):
    """``extra_var`` (terms subtracted from the readings): the exact variance of a perturbed
    reading, the draws' offset and matrix varied together with it."""
    cal, draws, op, x = setup
    m = band_model(cal, draws, level=90, operator=op)
    rng = np.random.default_rng(4)
    v = rng.uniform(1.0, 25.0, size=x.shape)                          # nT^2 per axis
    ev0, ev = m.evaluate(x), m.evaluate(x, extra_var=v)
    # Monte Carlo over the draws and a perturbation e ~ N(0, v) of the reading
    O, M = draws["offset_nT"], draws["matrix"]
    e = rng.standard_normal((len(O), *x.shape)) * np.sqrt(v)[None]
    b = np.einsum("dsab,dnsb->dnsa", M, x[None] + e - O[:, None])
    g = b.reshape(*b.shape[:2], -1) @ m.W.T
    np.testing.assert_allclose(ev["G_cal_sd"], g.std(axis=0, ddof=1), rtol=0.1)
    assert np.all(ev["G_cal_sd"] > ev0["G_cal_sd"])
    sd_f = (ev["field_hi"] - ev["field_lo"]) / (2 * m.z)
    sd_f0 = (ev0["field_hi"] - ev0["field_lo"]) / (2 * m.z)
    exact = np.sqrt(sd_f0**2 + np.einsum("sab,nsb->nsa", cal.matrices**2, v))
    np.testing.assert_allclose(sd_f, exact, rtol=1e-9)

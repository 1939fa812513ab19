"""The exact full-parameter posterior: moments against epochs, PSIS, and the sampler against
a naive per-epoch emcee run of the same model; MEMS-sized errors must not crash."""

from __future__ import annotations

import numpy as np
import pytest

from bayescal.bayes.engine import sample_posterior
from bayescal.bayes.exact import ExactModel
from bayescal.bayes.importance import khat_threshold, psis
from bayescal.bayes.priors import priors_for
from bayescal.calib.twostage import calibrate_ls
from bayescal.io.arrayfile import read_array
from bayescal.pipeline import calibrate
from bayescal.simulate import draw_errors, simulate

PAIR = """name = "pair"
reference = "a"
sensor_type = "fluxgate"
[field]
total_nT = 50000.0
sd_nT = 20.0
inclination_deg = 60.0
[[sensors]]
name = "a"
position_m = [0.1, 0.0, 0.0]
[[sensors]]
name = "b"
position_m = [-0.1, 0.0, 0.0]
"""


@pytest.fixture(scope="module")
def cross(request):
    return read_array(request.config.rootpath / "data" / "cross4-demo.toml")


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    p = tmp_path_factory.mktemp("pair") / "pair.toml"
    p.write_text(PAIR)
    return read_array(p)


def _model(array, n, drift, seed=1):
    s = simulate(array, n=n, noise_nT=1.0, attitudes="sphere", seed=seed, drift_nT=drift)
    x = s.recording.stacked(array.names)
    free = not drift
    F = np.full(n, array.field.total()) if free else s.recording.f_ref
    ls = calibrate_ls(x, F, array.ref_index, array.names)
    pri = [priors_for("fluxgate")] * len(array.names)
    ex = ExactModel(x, F, array.ref_index, (ls.offsets, ls.matrices), free,
                    (array.field.total(), array.field.sd_nT), pri)
    return s, ex, ls


@pytest.mark.parametrize("drift", [0.0, 30.0])
def test_moments_equal_epoch_by_epoch(cross, drift):
    """The 4th-order moments give the per-epoch density exactly, near and far from the centre."""
    s, ex, ls = _model(cross, 400, drift)
    th0 = ex.pack(s.truth.offsets, s.truth.matrices, np.ones(4), cross.field.total())
    rng = np.random.default_rng(0)
    for step in (1e-4, 3e-2):   # 3e-2: offsets off by ~1000 nT, matrices by a few per cent
        th = th0 + rng.standard_normal((5, ex.ndim)) * step * np.maximum(1.0, np.abs(th0))
        a, b = ex.log_prob(th), ex.log_prob_naive(th)
        assert np.all(np.isfinite(a))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-4 * (1 + np.abs(b).max() * 1e-6))
    # invariant to the centre the moments are taken about
    ex2 = ExactModel(ex._x, ex._F, ex.ref, (ls.offsets + 50.0, ls.matrices * 1.01),
                     ex.free_field, ex.field_prior, ex.priors)
    np.testing.assert_allclose(ex2.log_prob(th0[None]), ex.log_prob(th0[None]), atol=1e-4)


def test_psis_flags_a_bad_approximation():
    rng = np.random.default_rng(3)
    good = -0.5 * rng.standard_normal(4000) ** 2 * 0.01      # bounded ratios
    bad = rng.standard_cauchy(4000) * 5.0                      # ratios with a fat tail
    assert psis(good)[1] < khat_threshold(4000) <= 0.7
    assert psis(bad)[1] > 0.7
    assert khat_threshold(100) == pytest.approx(0.5)


def _naive_emcee(ex, start, steps, seed):
    import emcee

    from bayescal.bayes.sampler import LaplaceProposal

    nw = 2 * ex.ndim + 2
    rng = np.random.default_rng(seed)
    p0 = start[rng.choice(len(start), nw, replace=False)]
    cov = np.cov(start.T)
    moves = [(emcee.moves.MHMove(LaplaceProposal(start.mean(0), cov, df=5.0, inflate=1.3)), 0.4),
             (emcee.moves.DEMove(), 0.3), (emcee.moves.StretchMove(), 0.3)]
    sam = emcee.EnsembleSampler(nw, ex.ndim, lambda t: ex.log_prob_naive(t, block=nw),
                                vectorize=True, moves=moves)
    sam.random_state = np.random.RandomState(seed).get_state()
    sam.run_mcmc(p0, steps, progress=False)
    tau = float(np.max(sam.get_autocorr_time(quiet=True, tol=0)))
    chain = sam.get_chain(discard=steps // 4, thin=max(1, int(tau)), flat=True)
    return chain, (steps * 3 // 4) * nw / tau


def _columns(o, M, sig, F):
    """Every free parameter of the pair: offsets, the reference's upper triangle, b's matrix."""
    flat = M.reshape(len(M), -1)[:, [0, 1, 2, 4, 5, 8, *range(9, 18)]]
    return np.column_stack([o.reshape(len(o), -1), flat, np.log(sig), F])


@pytest.fixture(scope="module")
def pair_case(pair):
    s = simulate(pair, n=60, noise_nT=1.0, attitudes="sphere", seed=4)
    x = s.recording.stacked(pair.names)
    F = np.full(len(x), pair.field.total())
    ls = calibrate_ls(x, F, pair.ref_index, pair.names)
    post = {p: sample_posterior(x, F, pair, ls, seed=1, robust=False, max_seconds=60, path=p)
            for p in ("auto", "mcmc")}
    v = post["auto"].values
    ex = ExactModel(x, F, pair.ref_index, (v["offset_nT"].mean(0), v["matrix"].mean(0)), True,
                    (pair.field.total(), pair.field.sd_nT), [priors_for("fluxgate")] * 2)
    start = ex.pack(v["offset_nT"], v["matrix"], v["noise_nT"], v["field_total_nT"])
    chain, ess = _naive_emcee(ex, start, 3000, seed=7)
    return post, _columns(*ex.unpack(chain)), ess


@pytest.mark.parametrize("path", ["auto", "mcmc"])
def test_full_sampler_agrees_with_naive_per_epoch_emcee(pair_case, path):
    """2 sensors, 60 epochs: the 5, 50 and 95 % quantiles of every parameter agree with a long
    emcee run on the per-epoch likelihood within Monte Carlo error."""
    from scipy import stats

    post, naive, ess_naive = pair_case
    d = post[path].diagnostics
    assert d["converged"]
    if path == "mcmc":
        assert d["posterior_path"] == "mcmc"
    assert ess_naive > 2000
    v = post[path].values
    mine = _columns(v["offset_nT"], v["matrix"], v["noise_nT"], v["field_total_nT"])
    sd = naive.std(axis=0)
    ess = min(d["ess_bulk_min"], d["ess_tail_min"])
    if path == "mcmc":
        # emcee's walkers are not independent chains: the integrated autocorrelation time of
        # the draws gives the honest Monte Carlo error where ArviZ's ESS is optimistic
        import emcee

        a = mine.reshape(post[path].chains, -1, mine.shape[1]).transpose(1, 0, 2)
        tau = np.max(emcee.autocorr.integrated_time(a, quiet=True, tol=0))
        ess = min(ess, a.shape[0] * a.shape[1] / tau)
    for p in (0.05, 0.5, 0.95):
        dq = (np.quantile(mine, p, axis=0) - np.quantile(naive, p, axis=0)) / sd
        # Monte Carlo sd of a quantile in posterior sds: sqrt(p (1 - p) / ESS) / phi(z_p)
        mc = (np.sqrt(p * (1 - p)) / stats.norm.pdf(stats.norm.ppf(p))
              * np.sqrt(1 / ess + 1 / ess_naive))
        assert np.max(np.abs(dq)) < 4.0 * mc, (p, np.round(dq / mc, 2))


def test_mems_sized_errors_with_the_fluxgate_prior_do_not_crash(cross):
    """Offsets ~10,000 nT and 300 nT noise under the default (fluxgate) prior: no exception,
    a finite calibration, and the posterior path and k-hat recorded."""
    rng = np.random.default_rng(5)
    errors = draw_errors(4, 0, "mems", priors_for("mems"), 300.0, rng)
    for e in errors:
        e.bias_nT = rng.normal(0.0, 1e4, 3)
    sim = simulate(cross, n=600, noise_nT=300.0, attitudes="sphere", seed=6, errors=errors)
    cal, _ = calibrate(sim.recording, cross, method="bayes", seed=0, max_seconds=20)
    d = cal.diagnostics
    assert d["posterior_path"] in ("psis", "mcmc")
    assert d["psis_khat"] is None or np.isfinite(d["psis_khat"])
    assert np.all(np.isfinite(cal.offsets)) and np.all(np.isfinite(cal.matrices))
    assert isinstance(d["converged"], bool)


def _raw_frame_model(array, attitudes, drift, n=300, seed=4):
    """MEMS-sized errors (anisotropic M), the exact model with raw-axis noise."""
    from bayescal.bayes.ridge import planar_normal
    rng = np.random.default_rng(seed)
    errors = draw_errors(len(array.names), array.ref_index, "mems", noise_nT=None, rng=rng,
                         ranges="mems")
    s = simulate(array, n=n, noise_nT=[e.noise_nT for e in errors], attitudes=attitudes,
                 seed=seed, errors=errors, drift_nT=drift)
    x = s.recording.stacked(array.names)
    free = not drift
    F = np.full(n, array.field.total()) if free else s.recording.f_ref
    normal = planar_normal(x, array.ref_index, np.ones(n)) if attitudes == "planar" else None
    args = (x, F, array.ref_index, (s.truth.offsets + 30.0, s.truth.matrices * 1.002), free,
            (array.field.total(), array.field.sd_nT), [priors_for("mems")] * len(array.names))
    raw = ExactModel(*args, planar_normal=normal, noise_frame="raw")
    cal = ExactModel(*args, planar_normal=normal, noise_frame="calibrated")
    th = raw.pack(s.truth.offsets, s.truth.matrices, s.truth.noise, array.field.total())
    return s, raw, cal, th


@pytest.mark.parametrize("attitudes,drift", [("sphere", 0.0), ("sphere", 30.0),
                                             ("planar", 0.0), ("planar", 30.0)])
def test_raw_axis_noise_moments_equal_epoch_by_epoch(cross, attitudes, drift):
    """The raw-axis noise model from moments equals its per-epoch evaluation, and differs
    from the calibrated-frame model on anisotropic matrices; it is that model where every
    matrix is conformal (a rotation times a scale)."""
    s, raw, cal, th0 = _raw_frame_model(cross, attitudes, drift)
    rng = np.random.default_rng(1)
    th = th0 + rng.standard_normal((6, raw.ndim)) * 1e-3 * np.maximum(1.0, np.abs(th0))
    a, b = raw.log_prob(th), raw.log_prob_naive(th)
    assert np.all(np.isfinite(a))
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(cal.log_prob(th), cal.log_prob_naive(th), rtol=1e-9, atol=1e-6)
    assert np.max(np.abs(a - cal.log_prob(th))) > 1.0
    # conformal matrices h_i R_i (the reference's upper triangular: h I): the same density
    R = np.linalg.qr(rng.standard_normal((4, 3, 3)))[0]
    R *= np.sign(np.linalg.det(R))[:, None, None]
    R[cross.ref_index] = np.eye(3)
    M = np.array([1.01, 0.98, 1.03, 0.99])[:, None, None] * R
    tc = raw.pack(s.truth.offsets, M, s.truth.noise, cross.field.total())
    np.testing.assert_allclose(raw.log_prob_naive(tc), cal.log_prob_naive(tc), rtol=1e-10)


@pytest.mark.parametrize("frame", ["raw", "calibrated"])
def test_planar_non_positive_determinant_is_outside_the_support(cross, frame):
    """A planar model's point with det M_i < 0, = 0 or non-finite has log density -inf (exact
    from moments, per epoch, and in ridge coordinates), never an exception."""
    from bayescal.bayes.ridge import RidgeModel
    s, raw, cal, th0 = _raw_frame_model(cross, "planar", 0.0)
    model = raw if frame == "raw" else cal
    assert model.planar and np.isfinite(model.log_prob(th0))
    o = next(i for i in range(len(cross.names)) if i != cross.ref_index)
    bad = []
    for M_o in (s.truth.matrices[o] @ np.diag([1.0, 1.0, -1.0]),   # a reflection: det < 0
                np.diag([1.0, 1.0, 0.0]),                          # singular
                np.full((3, 3), np.nan)):                           # non-finite
        M = s.truth.matrices.copy()
        M[o] = M_o
        bad.append(model.pack(s.truth.offsets, M, s.truth.noise, cross.field.total()))
    bad = np.array(bad)
    bad[2] = th0
    bad[2, model.layout.matrix[o]] = np.nan
    lp = model.log_prob(bad)
    assert lp.shape == (3,) and np.all(lp == -np.inf)
    assert np.all(model.log_prob_naive(bad) == -np.inf)
    assert model.log_prob(bad[0]) == -np.inf
    ridge = RidgeModel(model, th0)
    z = ridge.from_exact(bad[:2])
    assert np.all(ridge.log_prob(z) == -np.inf)
    assert np.isfinite(ridge.log_prob(ridge.from_exact(th0[None]))[0])


def test_with_direction_keeps_the_noise_frame(cross):
    """The anchored fit's copies of a model (another direction density) keep its noise frame."""
    from bayescal.bayes.anchored import with_direction
    _, raw, cal, th0 = _raw_frame_model(cross, "planar", 0.0)
    for m in (raw, cal):
        c = with_direction(m, "uniform")
        assert c.noise_frame == m.noise_frame
        np.testing.assert_allclose(c.log_prob(th0), m.log_prob(th0), rtol=1e-9)


@pytest.fixture(scope="module")
def ring_planar(request):
    """A planar turn of the 8-sensor ring, 3000 epochs, fluxgate errors and ~1 nT noise."""
    from bayescal.bayes.ridge import planar_normal
    array = read_array(request.config.rootpath / "data" / "ring8.toml")
    rng = np.random.default_rng(11)
    S = len(array.names)
    errors = draw_errors(S, array.ref_index, "fluxgate", noise_nT=None, rng=rng,
                         ranges="fluxgate")
    s = simulate(array, n=3000, noise_nT=[e.noise_nT for e in errors], attitudes="planar",
                 seed=12, errors=errors)
    x = s.recording.stacked(array.names)
    F = np.full(len(x), array.field.total())
    normal = planar_normal(x, array.ref_index, np.ones(len(x)))
    assert normal is not None
    return array, s, x, F, normal


def test_planar_moments_do_not_round(ring_planar):
    """The planar terms are taken about the centre's axis and axial field: at 3000 epochs of
    ~1 nT noise in 50,000 nT the log density does not move by more than 1e-4 under
    relative changes of 1e-13 (it moved by ~0.01 when O(1) quantities cancelled in the
    moments' quadratic forms; a finite-difference Hessian then lost every direction the
    prior alone sets), and it is still the per-epoch density."""
    array, s, x, F, normal = ring_planar
    t = s.truth
    pri = [priors_for("fluxgate")] * len(array.names)
    ex = ExactModel(x, F, array.ref_index, (t.offsets + 20.0, t.matrices * 1.001), True,
                    (array.field.total(), array.field.sd_nT), pri, planar_normal=normal)
    th0 = ex.pack(t.offsets, t.matrices, t.noise, array.field.total())
    rng = np.random.default_rng(3)
    tiny = th0 * (1.0 + 1e-13 * rng.standard_normal((40, ex.ndim)))
    assert np.std(ex.log_prob(tiny)) < 1e-4
    th = th0 + rng.standard_normal((4, ex.ndim)) * 1e-4 * np.maximum(1.0, np.abs(th0))
    np.testing.assert_allclose(ex.log_prob(th), ex.log_prob_naive(th), rtol=1e-10)


def test_planar_fit_holds_the_scale_symmetry_width(ring_planar, monkeypatch):
    """The engine's ridge fit on the planar ring: its Laplace covariance along the turn's exact
    scale symmetry (only the priors set it) has the exact posterior's curvature there within
    25 % (it was 10^13 times too confident), and the truth lies at a typical Mahalanobis
    distance of the fit (it was ~1,900)."""
    import bayescal.bayes.engine as E
    from bayescal.bayes.ridgepath import along_scale_symmetry

    array, s, x, F, _ = ring_planar
    cap = {}
    inner = E.anchored_fit

    class Stop(Exception):
        pass

    def capture(*a):
        cap["rf"] = inner(*a)
        raise Stop

    monkeypatch.setattr(E, "anchored_fit", capture)
    ls = calibrate_ls(x, F, array.ref_index, array.names)
    with pytest.raises(Stop):
        sample_posterior(x, F, array, ls, seed=5, path="mcmc")
    rf = cap["rf"]
    m = rf.ridge.exact
    mode = rf.exact_mode()
    step = 2e-3
    lp = m.log_prob(np.vstack([along_scale_symmetry(m, mode, v) for v in (-step, 0.0, step)]))
    c_exact = -(lp[0] + lp[2] - 2 * lp[1]) / step**2
    zs = rf.z_of(rf.ridge.from_exact(np.vstack([along_scale_symmetry(m, mode, v)
                                                 for v in (-1e-4, 1e-4)])))
    u = (zs[1] - zs[0]) / 2e-4
    c_fit = float(u @ np.linalg.solve(rf.cov_z, u))
    assert 0.8 < c_fit / c_exact < 1.25
    t = s.truth
    th_true = m.pack(t.offsets, t.matrices, t.noise, array.field.total())
    d = rf.z_of(rf.ridge.from_exact(th_true[None]))[0] - rf.z_mode
    # (chi-square with ~100 degrees of freedom: ~10^2; it was ~1,900^2)
    assert float(d @ np.linalg.solve(rf.cov_z, d)) < 20.0**2


def test_planar_turning_axis_is_sampled_not_plugged_in(cross):
    """The reference's plane normal estimated from its readings is off by about its noise
    over the circle's radius, as much as the other sensors' tilts are determined (on
    planar/3000/fluxgate/ring8 of the honesty study that put the truth 9 sds out along a
    sensor's z row). The tilt is a parameter: at the truth, its conditional posterior
    holds the true axis; the plug-in value (no tilt) it does not."""
    from bayescal.bayes.ridge import planar_normal
    far, near = [], []
    for seed in range(3):
        s = simulate(cross, n=3000, noise_nT=1.0, attitudes="planar", seed=seed)
        x = s.recording.stacked(cross.names)
        ref = cross.ref_index
        n = planar_normal(x, ref, np.ones(len(x)))
        d = s.true_fields[:, ref] - s.true_fields[:, ref].mean(axis=0)
        nt = s.truth.matrices[ref].T @ np.linalg.eigh(d.T @ d)[1][:, 0]
        nt = np.sign(nt @ n) * nt / np.linalg.norm(nt)
        ex = ExactModel(x, np.full(len(x), cross.field.total()), ref,
                        (s.truth.offsets, s.truth.matrices), False,
                        (cross.field.total(), 20.0), [priors_for("fluxgate")] * 4,
                        planar_normal=n)
        t_true = ex._tb @ nt / (n @ nt)
        th = ex.pack(s.truth.offsets, s.truth.matrices, s.truth.noise)

        def lp(t, th=th, ex=ex):
            q = np.repeat(th[None], len(t), axis=0)
            q[:, ex.tilt_index] = t
            return ex.log_prob(q)

        h, E = 1e-7, np.eye(2) * 1e-7
        pts = [E[i] * a + E[j] * b for i in range(2) for j in range(2)
               for a in (1, -1) for b in (1, -1)]
        v = lp(np.array(pts)).reshape(2, 2, 2, 2)
        H = (v[:, :, 0, 0] - v[:, :, 0, 1] - v[:, :, 1, 0] + v[:, :, 1, 1]) / (4 * h * h)
        g = (lp(E) - lp(-E)) / (2 * h)
        mode = -np.linalg.solve(H, g)
        P = -H                                   # the tilt's conditional precision
        near.append(float(np.sqrt((t_true - mode) @ P @ (t_true - mode))))
        far.append(float(np.sqrt(mode @ P @ mode)))
    assert max(near) < 3.0                 # measured 0.18, 1.47, 1.00
    assert max(far) > 5.0                  # the plug-in: 3.4, 8.5, 2.1 sds from the mode

"""The point calibration: the posterior mean, unless it is off a curved ridge."""

import numpy as np

from bayescal.calib.point import choose_point, point_warning, ridge_point
from bayescal.calib.twostage import residuals

F0 = 50000.0


def _turn(n=400, noise=5.0, seed=0, z=-20000.0):
    """A turn about z: raw readings with a constant vertical component."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(0, 2 * np.pi, n)
    h = np.sqrt(F0**2 - z**2)
    b = np.column_stack([h * np.cos(a), h * np.sin(a), np.full(n, z)])
    return (b + rng.normal(scale=noise, size=b.shape))[:, None, :]


def _draws(x, oz, seed=1):
    """Draws along the turn's ridge: the vertical offset moves, the field follows it."""
    D = len(oz)
    off = np.zeros((D, 1, 3))
    off[:, 0, 2] = oz
    M = np.repeat(np.eye(3)[None, None], D, axis=0)
    bz = x[0, 0, 2] - oz                       # every epoch's vertical field, per draw
    h2 = np.mean(np.sum(x[:, 0, :2] ** 2, axis=1))
    F = np.sqrt(h2 + bz**2)                    # each draw's total field fits its readings
    tmi = np.array([residuals(x, off[k], M[k], F[k])["tmi_rms_nT"]["calibrated"]
                    for k in range(D)])
    lp = -0.5 * ((oz - oz.mean()) / 1000.0) ** 2
    return {"offset_nT": off, "matrix": M, "field_total_nT": F, "tmi_rms_nT": tmi}, lp


def test_off_the_ridge_the_highest_density_draw_is_the_point():
    x = _turn()
    rng = np.random.default_rng(2)
    oz = rng.uniform(-15000.0, 15000.0, 400)
    v, lp = _draws(x, oz)
    mean_off, mean_M = v["offset_nT"].mean(0), v["matrix"].mean(0)
    F = np.full(len(x), v["field_total_nT"].mean())
    before = residuals(x, mean_off, mean_M, F)["tmi_rms_nT"]["calibrated"][0]
    pt, off, _M, res, field = choose_point(x, F, mean_off, mean_M, v, lp, field_free=True)
    assert before > 10 * np.median(v["tmi_rms_nT"])            # the mean is off the curve
    assert pt.index == int(np.argmax(lp))                        # the highest-density draw
    assert np.allclose(off, v["offset_nT"][pt.index]) and field == v["field_total_nT"][pt.index]
    got = res["tmi_rms_nT"]["calibrated"][0]
    assert got < 1.5 * np.median(v["tmi_rms_nT"]) < before       # at the draws' residual
    d = pt.as_dict(["s1"], res["tmi_rms_nT"]["calibrated"], field)
    assert d["kind"] == "highest-density draw" and d["field_total_nT"] == field
    assert "curved ridge" in point_warning("s1", pt, res["tmi_rms_nT"]["calibrated"], field)
    # at the mean field instead of its own, the same draw would look wrong: hence field_free
    _, _, _, res_fixed, _ = choose_point(x, F, mean_off, mean_M, v, lp, field_free=False)
    assert res_fixed["tmi_rms_nT"]["calibrated"][0] >= got


def test_a_gaussian_posterior_keeps_its_mean():
    x = _turn()
    rng = np.random.default_rng(3)
    oz = rng.normal(0.0, 0.5, 400)             # a narrow posterior: the mean is on it
    v, lp = _draws(x, oz)
    F = np.full(len(x), v["field_total_nT"].mean())
    pt, off, _M, _, field = choose_point(x, F, v["offset_nT"].mean(0), v["matrix"].mean(0), v, lp,
                                        field_free=True)
    assert pt.index is None and field is None
    assert np.allclose(off, v["offset_nT"].mean(0))
    assert pt.as_dict(["s1"])["kind"] == "posterior mean"


def test_without_densities_the_median_draw():
    mean = np.array([10.0, 1.0])
    draws = np.array([[1.0, 1.0], [2.0, 1.0], [3.0, 1.0]])
    assert ridge_point(mean, draws, None).index == 1
    assert ridge_point(mean, draws, np.array([0.0, 5.0, 1.0])).index == 1
    assert ridge_point(np.array([1.0, 1.0]), draws, None).index is None


def test_planar_array_point_is_at_the_true_calibrations_residual(cross_array):
    """On a planar turn of the cross the posterior mean lies a few per cent off the ridge
    (held-out total field 1.04-1.12 nT per sensor against the true calibration's 1.00,
    seed 10): the point calibration is then a draw, at the truth's residual on a fresh
    turn of the same kind."""
    from bayescal.pipeline import calibrate
    from bayescal.simulate import simulate

    opts = dict(n=1000, noise_nT=1.0, attitudes="planar")
    sim = simulate(cross_array, seed=10, **opts)
    cal, _ = calibrate(sim.recording, cross_array, method="bayes", seed=0, max_seconds=60)
    pe = cal.diagnostics["point_estimate"]
    fresh = simulate(cross_array, seed=9999, errors=sim.errors, **opts)
    x = fresh.recording.stacked(cross_array.names)

    def rms(b, F):
        return np.sqrt(np.mean((np.linalg.norm(b, axis=2) - F) ** 2, axis=0))

    got = rms(cal.correct(x), pe.get("field_total_nT", cal.field_total["mean"]))
    truth = rms(sim.truth.correct(x), cross_array.field.total())
    assert np.all(got < 1.03 * truth), (got, truth)

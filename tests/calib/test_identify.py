"""What the data determine: Fisher identifiability, quiet axes, intervals as wide as the prior."""

from __future__ import annotations

import numpy as np

from bayescal.bayes.priors import priors_for
from bayescal.calib.identify import (
    identifiability,
    identify_calibration,
    parameter_names,
    prior_sd_vector,
)
from bayescal.pipeline import calibrate
from bayescal.simulate import simulate


def _analyse(array, attitudes, n=1000, seed=1):
    sim = simulate(array, n=n, noise_nT=1.0, attitudes=attitudes, seed=seed, ranges="fluxgate")
    x = sim.recording.stacked(array.names)
    p = [priors_for("fluxgate")] * len(array.names)
    return sim, identify_calibration(x, np.full(n, array.field.total()), sim.truth, p, True, 20.0)


def test_planar_turn_names_kz_times_xz_minus_oz(cross_array):
    _, idf = _analyse(cross_array, "planar")
    det = idf["determined"]
    assert [d["sensor"] for d in det] == cross_array.names          # one quiet axis each: z
    for d in det:
        assert d["combination"].endswith("(M (xbar - O))_z")
        assert "k_z (x_z - O_z)" in d["combination"]
        # the combination is determined up to the trade of the vertical with the horizontal
        # field's scale (F^2 = H^2 + Z^2 with F known to 20 nT): well below its prior sd
        assert d["ratio"] < 0.15
        assert d["singles"]["offset z"]["ratio"] > 0.9            # the offset alone: the prior
    status = {(p["sensor"], p["parameter"]): p["status"] for p in idf["parameters"]}
    # every offset is left to the prior: z trades with M_zz, x and y with M_xz, M_yz (whose
    # column multiplies the constant z reading), so only their combinations are determined
    assert all(status[(s, f"offset {a}")] == "undetermined" for s in cross_array.names
               for a in "xyz")
    assert status[("s1", "matrix xy")] == "determined"
    assert idf["summary"]["undetermined_directions"] >= 4


def test_full_sphere_determines_everything(cross_array):
    _, idf = _analyse(cross_array, "sphere")
    assert idf["determined"] == []
    off = [p for p in idf["parameters"] if p["parameter"].startswith("offset")]
    assert all(p["status"] == "determined" for p in off)


def test_prediction_is_the_gaussian_posterior():
    """The Laplace prediction equals inv(H + prior precision) exactly, for a random H."""
    rng = np.random.default_rng(0)
    params = parameter_names(["a", "b"], 0, False)
    P = len(params)
    A = rng.normal(size=(3 * P, P)) * rng.uniform(0, 3, P)
    H = A.T @ A
    L = prior_sd_vector(params, [100.0, 200.0], [(0.02, 0.01), (0.03, 0.02)])
    out = identifiability(H, L, params)
    exact = np.sqrt(np.diag(np.linalg.inv(H + np.diag(1 / L**2))))
    got = np.array([p["predicted_sd"] for p in out["parameters"]])
    assert np.allclose(got, exact, rtol=1e-8)


def test_draws_measure_the_posterior_sd(cross_array):
    """With draws, posterior sds are measured from them (checked against numpy)."""
    sim, _ = _analyse(cross_array, "sphere", n=300)
    rng = np.random.default_rng(1)
    D = 500
    off = sim.truth.offsets[None] + rng.normal(0, 2.0, (D, 4, 3))
    M = sim.truth.matrices[None] + rng.normal(0, 1e-4, (D, 4, 3, 3))
    x = sim.recording.stacked(cross_array.names)
    p = [priors_for("fluxgate")] * 4
    idf = identify_calibration(x, np.full(300, 54000.0), sim.truth, p, False,
                               values={"offset_nT": off, "matrix": M})
    ox = next(q for q in idf["parameters"] if q["sensor"] == "s2" and q["parameter"] == "offset x")
    assert abs(ox["posterior_sd"] - np.std(off[:, 1, 0], ddof=1)) < 1e-9
    assert idf["summary"]["measured"]


def test_planar_posterior_is_as_wide_as_the_prior_where_undetermined(cross_array):
    """Measured on the engine: undetermined directions keep >= 0.8 of the prior's sd."""
    sim = simulate(cross_array, n=1000, noise_nT=1.0, attitudes="planar", seed=5,
                   ranges="fluxgate", field_total_nT=54010.0)
    cal, _ = calibrate(sim.recording, cross_array, seed=1, max_seconds=60)
    idf = cal.diagnostics["identifiability"]
    assert idf["summary"]["measured"] and idf["summary"]["undetermined_directions"] >= 4
    assert idf["summary"]["undetermined_ratio_min"] > 0.8
    for d in idf["determined"]:
        assert d["singles"]["offset z"]["ratio"] > 0.8 and d["ratio"] < 0.3

"""The plug-in terms' uncertainty carried into an array posterior by imputation."""

import numpy as np

from bayescal.bayes.termspread import coefficient_draws, spread_values, term_shifts
from bayescal.simulate import simulate


def test_coefficient_draws_take_the_terms_columns_of_posterior_rows():
    rng = np.random.default_rng(0)
    draws = np.arange(40.0).reshape(10, 4)
    names = ["o_x", "nonlinearity.quadratic_x", "log_noise", "drift.drift_x_nT"]
    out = coefficient_draws(draws, names, 5, rng)
    assert len(out) == 5 and all(set(d) == {names[1], names[3]} for d in out)
    for d in out:   # both values come from the same posterior row
        row = int(d[names[1]]["mean"] - 1) // 4
        assert d[names[3]]["mean"] == draws[row, 3]


def test_shifts_are_the_least_squares_response_and_vanish_at_the_mean(cross_array):
    sim = simulate(cross_array, n=400, seed=3)
    names = cross_array.names
    x = sim.recording.stacked(names)
    F = np.full(len(x), 50000.0) if sim.recording.f_ref is None else sim.recording.f_ref
    d0 = np.zeros_like(x)
    bump = np.zeros_like(x)
    bump[:, 2] = [20.0, 0.0, -10.0]          # a draw whose correction of s3 is this constant
    sh = term_shifts(x, F, cross_array.ref_index, names, [d0, bump], d0)
    assert np.allclose(sh[0][0], 0.0) and np.allclose(sh[0][1], 0.0)
    # a constant correction taken off the readings is an offset: s3's fitted offset moves back
    assert np.allclose(sh[1][0][2], [-20.0, 0.0, 10.0], atol=0.05), sh[1][0]
    assert np.allclose(sh[1][0][[0, 1, 3]], 0.0, atol=0.05)


def test_spread_values_moves_draws_evenly_and_recomputes_the_derived():
    rng = np.random.default_rng(1)
    D, S = 400, 2
    vals = {"offset_nT": rng.normal(size=(D, S, 3)),
            "matrix": np.tile(np.eye(3), (D, S, 1, 1)) + rng.normal(size=(D, S, 3, 3)) * 1e-4,
            "noise_nT": np.ones((D, S))}
    shifts = [(np.full((S, 3), v), np.zeros((S, 3, 3))) for v in (-5.0, 5.0)]
    out = spread_values(vals, shifts, rng)
    d = out["offset_nT"] - vals["offset_nT"]
    assert set(np.unique(d)) == {-5.0, 5.0} and abs(np.mean(d)) < 1e-12   # half each
    assert np.all(out["offset_nT"].std(axis=0) > 4.0)                       # widened
    assert "scale" in out and out["scale"].shape == (D, S, 3)
    assert out["noise_nT"] is vals["noise_nT"]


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



def test_spread_values_keep_every_matrix_inside_the_support():
    """A shift that would give a draw det M <= 0 (a planar turn's undetermined column) is
    swapped for one that keeps det > 0; a draw with none stays as it was, never a crash."""
    rng = np.random.default_rng(2)
    D, S = 200, 2
    M = np.tile(np.eye(3), (D, S, 1, 1))
    M[:, 1, 2, 2] = np.linspace(0.1, 2.0, D)          # sensor 1's z scale, wide
    vals = {"offset_nT": np.zeros((D, S, 3)), "matrix": M, "noise_nT": np.ones((D, S))}
    flip = np.zeros((S, 3, 3))
    flip[1, 2, 2] = -1.0                               # det < 0 where M_zz < 1
    shifts = [(np.zeros((S, 3)), np.zeros((S, 3, 3))), (np.ones((S, 3)), flip),
              (np.full((S, 3), 2.0), np.zeros((S, 3, 3)))]
    out = spread_values(vals, shifts, rng)
    assert np.all(np.linalg.det(out["matrix"]) > 0)
    low = M[:, 1, 2, 2] < 1.0
    dz = out["matrix"][:, 1, 2, 2] - M[:, 1, 2, 2]
    assert np.all(dz[low] == 0.0) and np.any(dz[~low] == -1.0)      # the flip only where safe
    assert set(np.unique(out["offset_nT"][low])) <= {0.0, 2.0}
    assert np.all(np.isfinite(out["misalignment_deg"]))
    # every shift leaves the support: the draw is kept unshifted
    out = spread_values(vals, [(np.ones((S, 3)), flip - np.eye(3) * 5)], rng)
    assert np.all(out["matrix"] == M) and np.all(out["offset_nT"] == 0.0)

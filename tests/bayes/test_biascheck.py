"""The bias check: a replicate of the data built from the calibration itself."""

from __future__ import annotations

import numpy as np

from bayescal.bayes.biascheck import (
    calibrated_directions,
    corrected_values,
    estimate_bias,
    needs_check,
    replicate_readings,
)
from bayescal.calib.result import derived_quantities


def _calibration(S=3, seed=0):
    rng = np.random.default_rng(seed)
    off = rng.normal(0, 5000, (S, 3))
    M = np.eye(3)[None] + rng.normal(0, 0.03, (S, 3, 3))
    return off, M, np.array([100.0, 200.0, 300.0])[:S]


def _directions(n, rng, tilt_deg=None):
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    if tilt_deg is not None:     # a band about the horizontal
        z = np.sin(np.radians(tilt_deg)) * rng.uniform(-1, 1, n)
        h = np.sqrt(1 - z**2)
        a = rng.uniform(0, 2 * np.pi, n)
        u = np.column_stack([h * np.cos(a), h * np.sin(a), z])
    return u


def _readings(off, M, sig, u, F, rng):
    b = F * u[:, None, :] + rng.standard_normal((len(u), len(sig), 3)) * sig[None, :, None]
    return np.einsum("sab,nsb->nsa", np.linalg.inv(M), b) + off[None]


def test_replicate_keeps_the_datas_directions_and_the_models_noise():
    rng = np.random.default_rng(1)
    off, M, sig = _calibration()
    u = _directions(4000, rng)
    x = _readings(off, M, sig, u, 50000.0, rng)
    xr = replicate_readings(x, off, M, sig, 50000.0, np.random.default_rng(2))
    ur = calibrated_directions(xr, off, M, sig)
    ang = np.degrees(np.arccos(np.clip(np.sum(ur * calibrated_directions(x, off, M, sig),
                                              axis=1), -1, 1)))
    assert np.median(ang) < 0.5                       # the same field directions
    b = np.einsum("sab,nsb->nsa", M, xr - off[None])
    resid = b - 50000.0 * calibrated_directions(x, off, M, sig)[:, None, :]
    assert np.allclose(resid.std(axis=(0, 2)), sig, rtol=0.05)   # each sensor's own noise


def test_only_partial_coverage_is_checked():
    rng = np.random.default_rng(3)
    off, M, sig = _calibration()
    full = _readings(off, M, sig, _directions(3000, rng), 50000.0, rng)
    band = _readings(off, M, sig, _directions(3000, rng, tilt_deg=30), 50000.0, rng)
    assert not needs_check(full, off, M, sig)
    assert needs_check(band, off, M, sig)


def _values(D, off, M, sig, rng, sd=10.0):
    o = off[None] + rng.normal(0, sd, (D, *off.shape))
    m = M[None] + rng.normal(0, 1e-3, (D, *M.shape))
    return {"offset_nT": o, "matrix": m, "noise_nT": sig[None] + rng.normal(0, 1, (D, len(sig))),
            **derived_quantities(m)}


def test_a_bias_beyond_the_replicates_noise_is_found_and_removed():
    rng = np.random.default_rng(4)
    off, M, sig = _calibration()
    v = _values(2000, off, M, sig, rng)
    shifted = off.copy()
    shifted[:, 2] += 80.0                              # 8 sd on every z offset
    rep = _values(2000, shifted, M, sig, rng)
    est = estimate_bias(v, [rep], ["a", "b", "c"], free_field=False)
    assert est.significant and est.z_max > 6 and est.worst.startswith("offset_z")
    out = corrected_values(v, est)
    assert np.allclose(out["offset_nT"].mean(axis=0)[:, 2], off[:, 2] - 80.0, atol=1.0)
    assert np.allclose(out["offset_nT"].std(axis=0), np.sqrt(2) * v["offset_nT"].std(axis=0),
                       rtol=1e-6)
    assert np.allclose(out["scale"], derived_quantities(out["matrix"])["scale"])


def test_no_bias_is_no_correction():
    rng = np.random.default_rng(5)
    off, M, sig = _calibration()
    v = _values(2000, off, M, sig, rng)
    # a replicate whose mean differs by its own Monte Carlo error only (about 1 sd)
    rep = _values(2000, off + rng.normal(0, 10.0, off.shape), M, sig, rng)
    est = estimate_bias(v, [rep], ["a", "b", "c"], free_field=False)
    assert not est.significant and est.critical > 3


def _mems_tilt(cross_array):
    import copy

    from bayescal.simulate import simulate

    a = copy.deepcopy(cross_array)
    a.sensor_type = "mems"
    for s in a.sensors:
        s.sensor_type = "mems"
    sim = simulate(a, n=1500, noise_nT=400.0, attitudes="tilt30", seed=1, ranges="mems",
                   tilt_deg=30.0)
    return a, sim


def _z_rms(cal, sim, names):
    z = np.concatenate([(np.array(cal.sensors[s]["offset_nT"]["mean"]) - sim.truth.offsets[i])
                        / np.array(cal.sensors[s]["offset_nT"]["sd"])
                        for i, s in enumerate(names)])
    return float(np.sqrt(np.mean(z**2)))


def test_conditional_direction_density_needs_no_bias_check(cross_array):
    """The default density on a partial turn is conditional: unbiased without the check."""
    import bayescal

    a, sim = _mems_tilt(cross_array)
    cal, _ = bayescal.calibrate(sim.recording, a, seed=1, holdout=False)
    assert cal.diagnostics["direction_density"] == "conditional"
    assert cal.diagnostics["noise_frame"] == "raw"   # off a planar turn, per raw axis
    bc = cal.diagnostics["bias_check"]
    assert not bc["checked"] and "conditional" in bc["reason"]
    assert _z_rms(cal, sim, a.names) < 2.0             # 5.2 under the uniform density


def test_mems_tilt_turn_bias_is_found_and_corrected(cross_array):
    """MEMS noise on a +-30 deg turn, uniform density: unchecked, z offsets sit 4-5 sd off."""
    import bayescal

    a, sim = _mems_tilt(cross_array)
    cal, _ = bayescal.calibrate(sim.recording, a, seed=1, holdout=False, direction="uniform")
    bc = cal.diagnostics["bias_check"]
    assert bc["checked"] and bc["significant"] and bc["z_max"] > bc["critical_z"]
    assert any(w.startswith("bias: ") for w in cal.warnings)
    assert _z_rms(cal, sim, a.names) < 2.0             # 5.2 without the correction

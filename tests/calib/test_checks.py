"""Posterior predictive checks of the residuals: each says structure when there is some, and
nothing on clean data; spikes are told apart from misfit."""

from __future__ import annotations

import numpy as np
import pytest

from bayescal.calib.checks import (
    ALPHA,
    check_warnings,
    find_temperature,
    model_checks,
    spike_test,
)
from bayescal.calib.twostage import calibrate_ls


def _checks(rec, array, temperature=None, x=None):
    x = rec.stacked(array.names) if x is None else x
    F = np.full(len(x), array.field.total())
    ls = calibrate_ls(x, F, array.ref_index, array.names)
    return model_checks(rec.t, x, ls.offsets, ls.matrices, F, ls.noise, array.names,
                        temperature=temperature)


def _sphere(n, rng):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_clean_data_no_misfit_no_spikes(cross_sim, cross_array):
    """3000 clean epochs: every check passes and the spike test calls no epoch a spike."""
    mc = _checks(cross_sim.recording, cross_array)
    assert not mc["misfit"]
    assert mc["spikes"]["spike_epochs"] == 0
    for c in mc["sensors"].values():
        assert c["direction"]["verdict"] == "ok"
        assert c["time"]["drift_verdict"] == "ok"
        assert abs(c["time"]["lag1"]) < 4 / np.sqrt(3000)
    assert check_warnings(mc) == []


def test_spike_test_is_calibrated_for_the_number_of_epochs():
    """Family-wise 1 %: over 200 clean sets of 20,000 values, about 2 have a false spike."""
    rng = np.random.default_rng(0)
    hits = sum(spike_test(rng.normal(size=(20_000, 1)))["spike_epochs"] > 0 for _ in range(200))
    assert hits <= 8  # binomial(200, 0.01): P(> 8) ~ 1e-3
    e = rng.normal(size=(5000, 2))
    e[[10, 400, 4000], 1] += 12.0
    sp = spike_test(e)
    assert sp["spike_epochs"] == 3 and sp["epochs"] == [10, 400, 4000]
    assert sp["threshold_z"] > 4.5


def test_nonlinearity_is_misfit_not_spikes(cross_sim, cross_array):
    """An unmodelled axis nonlinearity of ~50 nT: misfit over direction, under 1 % spikes."""
    rec = cross_sim.recording
    F0 = cross_array.field.total()
    x = rec.stacked(cross_array.names).copy()
    rng = np.random.default_rng(3)
    for i in range(x.shape[1]):
        a, b = rng.uniform(-1, 1, (2, 3)) * 50.0
        u = x[:, i] / F0
        x[:, i] += a * u**2 + b * u**3
    mc = _checks(rec, cross_array, x=x)
    assert mc["misfit"]
    assert any(c["direction"]["verdict"] == "structured" for c in mc["sensors"].values())
    assert mc["spikes"]["fraction"] < 0.01
    w = check_warnings(mc)
    assert any(s.startswith("misfit:") and "over field direction" in s and "not spikes" in s
               for s in w)


def test_drift_and_temperature_are_found():
    """A residual drifting with temperature: drift over time and the temperature check say so."""
    from bayescal.calib.coverage import unit

    rng = np.random.default_rng(1)
    n = 4000
    t = np.arange(n) * 0.1
    temp = 20 + 5 * t / t[-1]
    F = 50000.0
    u = _sphere(n, rng)
    mag = F + rng.normal(0, 1.0, n) + 3.0 * (temp - temp.mean())  # 3 nT/degC
    x = (unit(u) * mag[:, None])[:, None, :]
    mc = model_checks(t, x, np.zeros((1, 3)), np.eye(3)[None], np.full(n, F), np.array([1.0]),
                      ["s1"], temperature=temp)
    c = mc["sensors"]["s1"]
    assert c["time"]["drift_verdict"] == "drift"
    assert c["temperature"]["verdict"] == "depends"
    assert c["temperature"]["slope_nT_per_degC"] == pytest.approx(3.0, rel=0.1)
    assert mc["misfit"]
    # the same without the temperature term: nothing
    x0 = (unit(u) * (F + rng.normal(0, 1.0, n))[:, None])[:, None, :]
    mc0 = model_checks(t, x0, np.zeros((1, 3)), np.eye(3)[None], np.full(n, F),
                       np.array([1.0]), ["s1"], temperature=temp)
    assert not mc0["misfit"] and mc0["sensors"]["s1"]["temperature"]["verdict"] == "ok"


def test_correlated_noise_is_said_but_not_called_direction_misfit():
    """AR(1) noise (rho 0.9): 'correlated', and the direction test allows for it."""
    rng = np.random.default_rng(2)
    n = 6000
    e = np.empty(n)
    e[0] = 0.0
    for k in range(1, n):
        e[k] = 0.9 * e[k - 1] + rng.normal(0, np.sqrt(1 - 0.81))
    F = 50000.0
    u = _sphere(n, rng)
    x = (u * (F + e)[:, None])[:, None, :]
    mc = model_checks(np.arange(n) * 0.1, x, np.zeros((1, 3)), np.eye(3)[None], np.full(n, F),
                      np.array([1.0]), ["s1"])
    c = mc["sensors"]["s1"]
    assert c["time"]["correlation_verdict"] == "correlated"
    assert c["time"]["lag1_destructured"] == pytest.approx(0.9, abs=0.03)
    assert c["time"]["sd_inflation"] == pytest.approx(np.sqrt(1.9 / 0.1), rel=0.15)
    assert c["direction"]["verdict"] == "ok"
    assert mc["spikes"]["spike_epochs"] == 0
    assert any(w.startswith("correlated:") for w in check_warnings(mc))


def test_find_temperature():
    assert find_temperature({"temp_C": np.ones(3)})[0] == "temp_C"
    assert find_temperature({"G_xx_true": np.ones(3)}) == (None, None)
    assert ALPHA == 0.01

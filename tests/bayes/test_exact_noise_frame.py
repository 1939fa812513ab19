"""Where the noise is added (per raw axis, or in the calibrated frame) on a full sphere.

The likelihood treats each sensor's noise as isotropic in the calibrated frame
(covariance ``s^2 I``); real sensors and the simulator add it per raw axis
(covariance ``s^2 M M^T`` once calibrated, a few per cent anisotropic for MEMS). On a
full sphere the signal fixes every matrix entry to ~1e-4 while the noise's shape
carries ~1 % information about it, so the frame must not move the posterior
(method.md section 9, "The noise frame"): the same noise realisation put in either
frame gives the same means to a small fraction of a posterior sd and the same sds.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from bayescal.io.arrayfile import read_array
from bayescal.io.draws import draws_from_posterior
from bayescal.pipeline import calibrate
from bayescal.simulate import draw_errors, simulate


def _mems_cross(root):
    a = copy.deepcopy(read_array(root / "data" / "cross4-demo.toml"))
    a.sensor_type = "mems"
    for s in a.sensors:
        s.sensor_type = "mems"
    return a


def _posterior(rec, array):
    cal, post = calibrate(rec, array, method="bayes", seed=3, max_seconds=60)
    d = draws_from_posterior(post, array.names)
    X = np.concatenate([d["offset_nT"].reshape(len(d["offset_nT"]), -1),
                        d["matrix"].reshape(len(d["matrix"]), -1)], axis=1)
    return cal, X


@pytest.fixture(scope="module")
def frames(request):
    array = _mems_cross(request.config.rootpath)
    rng = np.random.default_rng(11)
    errors = draw_errors(len(array.sensors), array.ref_index, "mems", noise_nT=None,
                         rng=rng, ranges="mems")
    noise = np.array([e.noise_nT for e in errors])
    sim = simulate(array, n=3000, noise_nT=noise, attitudes="sphere", seed=5, errors=errors)
    names = array.names
    x = sim.recording.stacked(names)
    Minv = np.linalg.inv(sim.truth.matrices)
    x0 = np.einsum("sab,nsb->nsa", Minv, sim.true_fields) + sim.truth.offsets[None]
    # the same noise realisation, e_cal = M^-1 e_raw: once calibrated it is isotropic
    xc = x0 + np.einsum("sab,nsb->nsa", Minv, x - x0)
    rec_cal = copy.deepcopy(sim.recording)
    for i, nm in enumerate(names):
        rec_cal.fields[nm] = xc[:, i, :]
    cal_raw, X_raw = _posterior(sim.recording, array)
    cal_cal, X_cal = _posterior(rec_cal, array)
    keep = np.std(X_raw, axis=0) > 0
    return sim, X_raw[:, keep], X_cal[:, keep], cal_raw, cal_cal


def test_the_data_are_anisotropic_in_the_calibrated_frame(frames):
    sim = frames[0]
    MMt = np.einsum("sab,scb->sac", sim.truth.matrices, sim.truth.matrices)
    ev = np.linalg.eigvalsh(MMt)
    assert np.max(ev[:, -1] / ev[:, 0]) > 1.05   # the two frames differ by > 5 % in variance


def test_noise_frame_does_not_move_the_sphere_posterior(frames):
    _, X_raw, X_cal, cal_raw, cal_cal = frames
    assert cal_raw.diagnostics["converged"] and cal_cal.diagnostics["converged"]
    sd = np.std(X_raw, axis=0)
    shift = np.abs(X_raw.mean(axis=0) - X_cal.mean(axis=0)) / sd
    ratio = np.std(X_cal, axis=0) / sd
    print(f"max |shift| {shift.max():.3f} sd, sd ratio {ratio.min():.3f}-{ratio.max():.3f}")
    assert shift.max() < 0.25
    assert np.all((ratio > 0.85) & (ratio < 1.15))

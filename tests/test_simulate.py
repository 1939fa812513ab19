"""The simulator: its truth, its attitudes, drift, spikes, and the dipole formulas."""

from __future__ import annotations

import numpy as np
import pytest

from bayescal.errors import InputError
from bayescal.simulate import (
    ATTITUDES,
    SensorErrors,
    _output_frame,
    attitude_sequence,
    dipole_field,
    dipole_gradient,
    draw_errors,
    simulate,
)


def test_truth_maps_raw_readings_onto_true_fields(cross_sim, cross_array):
    x = cross_sim.recording.stacked(cross_array.names)
    b = cross_sim.truth.correct(x)
    assert b.shape == cross_sim.true_fields.shape == (3000, 4, 3)
    err = b - cross_sim.true_fields
    # what is left is the white noise (1 nT per axis) seen through M_i (close to I)
    rms = np.sqrt(np.mean(err**2, axis=(0, 2)))
    assert np.all(np.abs(rms - 1.0) < 0.05), rms
    assert np.all(np.abs(err.mean(axis=0)) < 4 / np.sqrt(3000) * 1.1), err.mean(axis=0)
    # and the raw readings are far from the field (the errors are really there)
    assert np.sqrt(np.mean((x - cross_sim.true_fields) ** 2)) > 100.0


def test_true_fields_have_the_site_total(cross_sim):
    F = np.linalg.norm(cross_sim.true_fields, axis=2)
    np.testing.assert_allclose(F, 54000.0, rtol=1e-12)


def test_truth_matrices_and_frame(cross_sim, cross_array):
    M = cross_sim.truth.matrices
    ref = cross_array.ref_index
    Mr = M[ref]
    assert np.all(np.tril(Mr, -1) == 0.0), Mr
    assert np.all(np.diag(Mr) > 0)
    # the truth reconstructs from the physical errors: M_i C_i = frame (a rotation)
    C = np.array([e.matrix() for e in cross_sim.errors])
    for i in range(len(C)):
        np.testing.assert_allclose(M[i] @ C[i], cross_sim.frame, atol=1e-12)
    Q = cross_sim.frame
    np.testing.assert_allclose(Q @ Q.T, np.eye(3), atol=1e-14)
    assert np.isclose(np.linalg.det(Q), 1.0)
    O = np.array([e.offset() for e in cross_sim.errors])
    np.testing.assert_array_equal(cross_sim.truth.offsets, O)
    assert cross_sim.truth.method == "truth"


def test_reference_frame_is_the_papers():
    """z along the reference's z axis, y in the plane of its y and z axes."""
    e = SensorErrors(scale=np.array([1.02, 0.97, 1.01]), angles_deg=np.array([1.0, -2.0, 0.5]))
    C = e.matrix()  # reading = C B
    Q, U = _output_frame(C)
    np.testing.assert_allclose(U @ C, Q, atol=1e-14)  # M_ref = U maps readings to the frame
    assert np.all(np.tril(U, -1) == 0) and np.all(np.diag(U) > 0)
    # the sensor's z axis (third row of C: reading_z = c_z . B) is the output z axis
    cz = C[2] / np.linalg.norm(C[2])
    np.testing.assert_allclose(Q @ cz, [0.0, 0.0, 1.0], atol=1e-14)
    cy = Q @ (C[1] / np.linalg.norm(C[1]))
    assert abs(cy[0]) < 1e-14


def test_seeds_reproducible(cross_array):
    a = simulate(cross_array, n=200, seed=5, drift_nT=10.0, spikes=0.05)
    b = simulate(cross_array, n=200, seed=5, drift_nT=10.0, spikes=0.05)
    c = simulate(cross_array, n=200, seed=6, drift_nT=10.0, spikes=0.05)
    xa = a.recording.stacked(cross_array.names)
    np.testing.assert_array_equal(xa, b.recording.stacked(cross_array.names))
    np.testing.assert_array_equal(a.recording.f_ref, b.recording.f_ref)
    np.testing.assert_array_equal(a.truth.matrices, b.truth.matrices)
    np.testing.assert_array_equal(a.spikes, b.spikes)
    assert not np.allclose(xa, c.recording.stacked(cross_array.names))
    assert not np.allclose(a.truth.offsets, c.truth.offsets)


def test_given_errors_are_used(cross_sim, cross_array):
    again = simulate(cross_array, n=50, seed=99, errors=cross_sim.errors)
    np.testing.assert_array_equal(again.truth.matrices, cross_sim.truth.matrices)
    np.testing.assert_array_equal(again.truth.offsets, cross_sim.truth.offsets)
    with pytest.raises(InputError, match="3 sensor error sets for 4 sensors"):
        simulate(cross_array, n=50, errors=cross_sim.errors[:3])
    with pytest.raises(InputError):
        simulate(cross_array, n=0)


def test_draw_errors_reference_has_no_mount_rotation():
    errs = draw_errors(5, ref_index=2, rng=3, noise_nT=[1, 2, 3, 4, 5])
    assert len(errs) == 5
    assert np.all(errs[2].mount_rotvec_deg == 0.0)
    assert all(np.any(e.mount_rotvec_deg != 0.0) for i, e in enumerate(errs) if i != 2)
    assert [e.noise_nT for e in errs] == [1.0, 2.0, 3.0, 4.0, 5.0]
    for e in errs:
        np.testing.assert_array_equal(e.soft_iron, e.soft_iron.T)


@pytest.mark.parametrize("kind", ATTITUDES)
def test_attitude_sequences(kind):
    Q = attitude_sequence(kind, 500, rng=4)
    assert Q.shape == (500, 3, 3)
    np.testing.assert_allclose(Q @ np.swapaxes(Q, 1, 2), np.broadcast_to(np.eye(3), Q.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(Q), 1.0, atol=1e-12)
    zup = Q[:, :, 2]  # the platform's z axis in the world
    tilt = np.degrees(np.arccos(np.clip(zup[:, 2], -1, 1)))
    if kind == "sphere":
        assert tilt.max() > 150 and tilt.min() < 30  # turned upside down and upright
        assert np.all(np.abs(zup.mean(axis=0)) < 0.1)
    elif kind == "tilt30":
        # roll and pitch within +-30 deg: tilt at most acos(cos 30 cos 30) = 41.4 deg
        assert tilt.max() <= 41.41 and tilt.max() > 30.0
    elif kind == "planar":
        np.testing.assert_allclose(zup, np.broadcast_to([0.0, 0.0, 1.0], zup.shape), atol=1e-12)
        heading = np.degrees(np.arctan2(Q[:, 1, 0], Q[:, 0, 0]))
        assert np.ptp(heading) > 300
    else:
        np.testing.assert_array_equal(Q, np.broadcast_to(np.eye(3), Q.shape))


def test_unknown_attitudes():
    with pytest.raises(InputError, match="unknown attitude sequence"):
        attitude_sequence("loop", 10)


def test_recording_shape_and_metadata(cross_sim, cross_array):
    rec = cross_sim.recording
    assert rec.n == 3000 and rec.sensor_names == cross_array.names
    assert np.all(np.diff(rec.t) > 0)
    assert rec.f_ref is None  # no drift: no reference magnetometer column
    assert rec.metadata["attitudes"] == "sphere" and rec.metadata["seed"] == "1"
    assert cross_sim.true_tensor is None and cross_sim.spikes.size == 0


def test_drift_adds_f_ref(cross_array):
    sim = simulate(cross_array, n=2000, noise_nT=1.0, seed=8, drift_nT=30.0)
    f = sim.recording.f_ref
    assert f is not None and f.shape == (2000,)
    F = np.linalg.norm(sim.true_fields[:, 0], axis=1)  # the drifting true total field
    # F_ref is the drifting field plus 0.05 nT of reference noise
    assert np.std(f - F) == pytest.approx(0.05, rel=0.1)
    # one period of a 30 nT sine: sd 30/sqrt(2), range 60
    assert np.std(F) == pytest.approx(30 / np.sqrt(2), rel=0.02)
    assert np.ptp(F) == pytest.approx(60.0, rel=0.01)
    np.testing.assert_allclose(np.linalg.norm(sim.true_fields, axis=2),
                               np.broadcast_to(F[:, None], (2000, 4)), rtol=1e-12)


def test_spikes_count_and_size(cross_array):
    sim = simulate(cross_array, n=3000, noise_nT=1.0, seed=9, spikes=0.01, spike_nT=2000.0)
    assert sim.spikes.size == 30 and np.unique(sim.spikes).size == 30
    assert sim.truth.extra["simulation"]["spike_epochs"] == sim.spikes.tolist()
    x = sim.recording.stacked(cross_array.names)
    C = np.array([e.matrix() for e in sim.errors])
    O = np.array([e.offset() for e in sim.errors])
    b_p = np.einsum("ij,nsj->nsi", sim.frame.T, sim.true_fields)
    clean = np.einsum("sij,nsj->nsi", C, b_p) + O
    dev = np.abs(x - clean)  # noise, plus +-2000 nT on every axis of one sensor per spike
    spiked = np.all(dev > 1900, axis=2)
    assert spiked.sum() == 30
    np.testing.assert_array_equal(np.flatnonzero(spiked.any(axis=1)), sim.spikes)
    assert dev[~spiked].max() < 6.0  # everything else is 1 nT noise


def test_per_sensor_noise(cross_array):
    sim = simulate(cross_array, n=4000, noise_nT=[1.0, 2.0, 4.0, 8.0], seed=10)
    err = sim.truth.correct(sim.recording.stacked(cross_array.names)) - sim.true_fields
    rms = np.sqrt(np.mean(err**2, axis=(0, 2)))
    np.testing.assert_allclose(rms, [1.0, 2.0, 4.0, 8.0], rtol=0.05)
    np.testing.assert_array_equal(sim.truth.noise, [1.0, 2.0, 4.0, 8.0])


def test_dipole_gradient_matches_numerical_derivative():
    rng = np.random.default_rng(13)
    m = np.array([30.0, -50.0, 80.0])
    r = rng.normal(size=(20, 3))
    r *= rng.uniform(0.5, 5.0, (20, 1)) / np.linalg.norm(r, axis=1, keepdims=True)
    G = dipole_gradient(r, m)
    assert G.shape == (20, 3, 3)
    h = 1e-5
    num = np.empty_like(G)
    for j in range(3):
        dr = np.zeros(3)
        dr[j] = h * np.linalg.norm(r, axis=1).max()
        num[:, :, j] = (dipole_field(r + dr, m) - dipole_field(r - dr, m)) / (2 * dr[j])
    scale = np.abs(G).max(axis=(1, 2))[:, None, None]
    assert np.max(np.abs(G - num) / scale) < 1e-7
    # a source-free static field: symmetric and traceless
    np.testing.assert_allclose(G, np.swapaxes(G, 1, 2), atol=1e-12 * scale.max())
    assert np.max(np.abs(np.trace(G, axis1=1, axis2=2)) / scale[:, 0, 0]) < 1e-13


def test_dipole_field_known_values():
    # on the axis: B = 2 (mu0/4pi) m / r^3; at the equator: -(mu0/4pi) m / r^3; in nT
    m = np.array([0.0, 0.0, 10.0])
    np.testing.assert_allclose(dipole_field([0.0, 0.0, 2.0], m), [0, 0, 2 * 100 * 10 / 8])
    np.testing.assert_allclose(dipole_field([2.0, 0.0, 0.0], m), [0, 0, -100 * 10 / 8])


def test_survey_with_dipole_has_true_tensor(cross_sim, cross_array):
    dip = {"position_m": [0.0, 3.0, -1.0], "moment_Am2": [50.0, -80.0, 120.0]}
    sv = simulate(cross_array, n=500, seed=2, attitudes="survey", errors=cross_sim.errors,
                  dipole=dip)
    T = sv.true_tensor
    assert T.shape == (500, 3, 3)
    np.testing.assert_allclose(T, np.swapaxes(T, 1, 2), atol=1e-9)
    assert np.abs(np.trace(T, axis1=1, axis2=2)).max() < 1e-9
    assert np.abs(T).max() > 500  # a strong anomaly, about 100x the tensor noise
    for c in ("G_xx", "G_xy", "G_xz", "G_yy", "G_yz", "G_zz"):
        i, j = "xyz".index(c[2]), "xyz".index(c[3])
        np.testing.assert_array_equal(sv.recording.extra[f"{c}_true"], T[:, i, j])
    # the truth is the same calibration as for the sphere recording (same errors)
    np.testing.assert_array_equal(sv.truth.matrices, cross_sim.truth.matrices)


def test_draw_errors_from_hardware_ranges_stay_within_them():
    from bayescal.simulate import HARDWARE_RANGES

    for kind, r in HARDWARE_RANGES.items():
        errs = draw_errors(6, ref_index=1, sensor_type=kind, noise_nT=None, rng=7, ranges=True)
        for i, e in enumerate(errs):
            assert np.all(np.abs(e.scale - 1) <= r.scale)
            assert np.all(np.abs(e.angles_deg) <= r.nonorth_deg)
            assert np.all(np.abs(e.soft_iron) <= r.soft_iron) and np.allclose(e.soft_iron,
                                                                               e.soft_iron.T)
            assert np.all(np.abs(e.hard_iron_nT) <= r.hard_iron_nT)
            assert np.all(np.abs(e.bias_nT) <= r.bias_nT)
            assert r.noise_nT[0] <= e.noise_nT <= r.noise_nT[1]
            assert (np.all(e.mount_rotvec_deg == 0) if i == 1
                    else np.all(np.abs(e.mount_rotvec_deg) <= r.misalignment_deg))
        # not the priors: the offsets use the whole range (uniform), far past 1 prior sd for mems
        assert max(np.max(np.abs(e.bias_nT)) for e in errs) > 0.5 * r.bias_nT


def test_draw_errors_default_is_still_the_prior():
    a = draw_errors(3, rng=11)
    b = draw_errors(3, rng=11, ranges=None)
    assert all(np.array_equal(x.bias_nT, y.bias_nT) for x, y in zip(a, b, strict=True))

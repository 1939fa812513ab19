"""A simulated array with known truth (the paper's model per sensor).

Each sensor reads ``x = C_SF C_NO (I + K) R_m B_p + C_SF C_NO B_HI + B_m0 + w``
where ``B_p`` is the field at the sensor in the platform frame, R_m the
sensor's mounting rotation, K soft iron, B_HI hard iron, B_m0 bias and w white
noise. The platform turns through an attitude sequence in the geomagnetic
field, optionally next to a magnetic dipole fixed in the world, so the true
tensor is known analytically. The truth is written in the calibration-JSON
shape, in the output frame of the contract (the reference sensor's frame).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from bayescal.bayes.priors import Priors, priors_for
from bayescal.calib.geometry import c_no, rotation_matrix, split_rotation_upper
from bayescal.calib.result import Calibration
from bayescal.calib.tensor import TENSOR_COLUMNS
from bayescal.errors import InputError
from bayescal.io.recording import Recording

__all__ = [
    "ATTITUDES",
    "GOOD_BUILD",
    "HARDWARE_RANGES",
    "HardwareRanges",
    "SensorErrors",
    "Simulation",
    "attitude_sequence",
    "dipole_field",
    "dipole_gradient",
    "draw_errors",
    "simulate",
]

ATTITUDES = ("sphere", "tilt30", "planar", "survey")
MU0_4PI_NT = 100.0  # mu0 / 4 pi in nT m^3 / (A m^2)



@dataclass
class SensorErrors:
    """The physical errors of one simulated sensor.

    Attributes
    ----------
    scale : ndarray (3,)
    angles_deg : ndarray (3,)
        psi, theta, phi of C_NO.
    soft_iron : ndarray (3, 3)
        Symmetric K.
    hard_iron_nT, bias_nT : ndarray (3,)
    mount_rotvec_deg : ndarray (3,)
        Rotation from the platform frame to the sensor frame.
    noise_nT : float
    """

    scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    angles_deg: np.ndarray = field(default_factory=lambda: np.zeros(3))
    soft_iron: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    hard_iron_nT: np.ndarray = field(default_factory=lambda: np.zeros(3))
    bias_nT: np.ndarray = field(default_factory=lambda: np.zeros(3))
    mount_rotvec_deg: np.ndarray = field(default_factory=lambda: np.zeros(3))
    noise_nT: float = 1.0

    def matrix(self):
        """C: raw reading = C B_platform + O."""
        csfno = np.diag(self.scale) @ c_no(*self.angles_deg)
        return csfno @ (np.eye(3) + self.soft_iron) @ rotation_matrix(self.mount_rotvec_deg)

    def offset(self):
        """O = C_SF C_NO B_HI + B_m0."""
        return np.diag(self.scale) @ c_no(*self.angles_deg) @ self.hard_iron_nT + self.bias_nT


@dataclass(frozen=True)
class HardwareRanges:
    """Ranges of real sensors' errors, for simulated truth (NOT the model's priors).

    Every error is drawn uniformly within +-its half-width (a bounded, flat
    distribution, deliberately not the priors' normals), the noise sd
    log-uniformly within ``noise_nT``. The values and their sources are in
    docs/method.md section 7.

    Attributes
    ----------
    bias_nT, hard_iron_nT : float
        Half-widths of the sensor's own zero-field offset and of the platform's
        hard iron, per axis (nT).
    scale : float
        Half-width of k - 1.
    nonorth_deg : float
        Half-width of each of psi, theta, phi.
    soft_iron : float
        Half-width of each entry of the symmetric K.
    misalignment_deg : float
        Half-width of each component of the mounting rotation vector.
    noise_nT : (float, float)
        Range of the noise sd per axis (log-uniform).
    """

    bias_nT: float
    hard_iron_nT: float
    scale: float
    nonorth_deg: float
    soft_iron: float
    misalignment_deg: float
    noise_nT: tuple


#: Realistic hardware, per sensor type (docs/method.md section 7 gives the sources).
HARDWARE_RANGES = {
    "fluxgate": HardwareRanges(bias_nT=50.0, hard_iron_nT=400.0, scale=0.02, nonorth_deg=0.5,
                               soft_iron=0.01, misalignment_deg=1.0, noise_nT=(0.3, 3.0)),
    "mems": HardwareRanges(bias_nT=30000.0, hard_iron_nT=20000.0, scale=0.05, nonorth_deg=1.0,
                           soft_iron=0.03, misalignment_deg=2.0, noise_nT=(100.0, 500.0)),
}


#: The errors :func:`draw_errors` draws by default (normal, per sensor type): a good build,
#: the sizes of the earlier default priors. Deliberately not the model's priors (which are
#: wider, to contain real hardware) and not the hardware ranges (``ranges=``).
GOOD_BUILD = {
    "fluxgate": Priors(offset_sd_nT=100.0, scale_sd=0.01, nonorth_sd_deg=0.2, soft_iron_sd=1e-3,
                       misalignment_sd_deg=0.5, noise_median_nT=1.0),
    "mems": Priors(offset_sd_nT=5000.0, scale_sd=0.05, nonorth_sd_deg=1.0, soft_iron_sd=0.02,
                   misalignment_sd_deg=2.0, noise_median_nT=100.0),
}


def _draw_from_ranges(n_sensors, ref_index, r, noise_nT, rng):
    """Errors drawn uniformly within the hardware ranges ``r``."""
    u = lambda h, size: rng.uniform(-h, h, size)  # noqa: E731
    if noise_nT is None:
        lo, hi = np.log(r.noise_nT[0]), np.log(r.noise_nT[1])
        noise = np.exp(rng.uniform(lo, hi, n_sensors))
    else:
        noise = np.broadcast_to(np.asarray(noise_nT, float), (n_sensors,))
    out = []
    for i in range(n_sensors):
        a = u(r.soft_iron, (3, 3))
        out.append(SensorErrors(
            scale=1.0 + u(r.scale, 3),
            angles_deg=u(r.nonorth_deg, 3),
            soft_iron=np.triu(a) + np.triu(a, 1).T,
            hard_iron_nT=u(r.hard_iron_nT, 3),
            bias_nT=u(r.bias_nT, 3),
            mount_rotvec_deg=(np.zeros(3) if i == ref_index else u(r.misalignment_deg, 3)),
            noise_nT=float(noise[i]),
        ))
    return out


def draw_errors(n_sensors, ref_index=0, sensor_type="fluxgate", priors=None, noise_nT=1.0,
                rng=None, ranges=None):
    """Draw every sensor's errors: a good build, given priors, or hardware ranges.

    The reference sensor has no mounting rotation: its frame defines the platform's.

    Parameters
    ----------
    n_sensors, ref_index : int
    sensor_type : str
        Chooses the default priors (and the default ranges, see ``ranges``).
    priors : Priors, optional
        Draw from these normals; :data:`GOOD_BUILD` of the sensor type when None.
    noise_nT : float or sequence of float or None
        Noise sd per sensor; None with ``ranges`` draws it from the ranges.
    rng : seed or Generator
    ranges : HardwareRanges or str or True, optional
        Draw from realistic hardware instead of the priors (uniform within the
        ranges): a :class:`HardwareRanges`, a key of :data:`HARDWARE_RANGES`, or
        True for ``HARDWARE_RANGES[sensor_type]``. Used by the honesty study so
        that the truth does not come from the model's own assumptions.

    Returns
    -------
    list of SensorErrors
    """
    rng = np.random.default_rng(rng)
    if ranges is not None and ranges is not False:
        if ranges is True:
            ranges = sensor_type
        if isinstance(ranges, str):
            try:
                ranges = HARDWARE_RANGES[ranges]
            except KeyError:
                raise InputError(f"unknown hardware ranges {ranges!r} "
                                 f"(one of {', '.join(HARDWARE_RANGES)})") from None
        return _draw_from_ranges(n_sensors, ref_index, ranges, noise_nT, rng)
    p = priors or GOOD_BUILD.get(sensor_type) or priors_for(sensor_type)
    noise = np.broadcast_to(np.asarray(1.0 if noise_nT is None else noise_nT, float),
                            (n_sensors,))
    out = []
    for i in range(n_sensors):
        a = rng.normal(0.0, p.soft_iron_sd, (3, 3))
        k = np.triu(a) + np.triu(a, 1).T
        off = rng.normal(0.0, p.offset_sd_nT / np.sqrt(2), (2, 3))
        out.append(SensorErrors(
            scale=1.0 + rng.normal(0.0, p.scale_sd, 3),
            angles_deg=rng.normal(0.0, p.nonorth_sd_deg, 3),
            soft_iron=k,
            hard_iron_nT=off[0],
            bias_nT=off[1],
            mount_rotvec_deg=(np.zeros(3) if i == ref_index
                              else rng.normal(0.0, p.misalignment_sd_deg, 3)),
            noise_nT=float(noise[i]),
        ))
    return out


def attitude_sequence(kind, n, rng=None, tilt_deg=30.0):
    """Platform attitudes (rotations platform -> world), shape (n, 3, 3).

    ``sphere``: uniformly random; ``tilt30``: any heading, roll and pitch within
    +-``tilt_deg``; ``planar``: heading only; ``survey``: level and heading 0
    (the platform translates instead, see :func:`simulate`).
    """
    rng = np.random.default_rng(rng)
    if kind == "sphere":
        return Rotation.random(n, random_state=rng).as_matrix()
    heading = rng.uniform(0.0, 360.0, n)
    if kind == "tilt30":
        tilt = rng.uniform(-tilt_deg, tilt_deg, (n, 2))
        angles = np.column_stack([heading, tilt])
        return Rotation.from_euler("ZYX", angles, degrees=True).as_matrix()
    if kind == "planar":
        return Rotation.from_euler("Z", heading[:, None], degrees=True).as_matrix()
    if kind == "survey":
        return np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    raise InputError(f"unknown attitude sequence {kind!r} (one of {', '.join(ATTITUDES)})")


def dipole_field(r, moment):
    """Field (nT) of a dipole of moment (A m^2) at displacements r (..., 3) in m."""
    r = np.asarray(r, float)
    d = np.linalg.norm(r, axis=-1, keepdims=True)
    mr = np.sum(r * moment, axis=-1, keepdims=True)
    return MU0_4PI_NT * (3.0 * mr * r / d**5 - np.asarray(moment) / d**3)


def dipole_gradient(r, moment):
    """Gradient tensor dB_i/dr_j (nT/m) of a dipole at displacements r (..., 3)."""
    r = np.asarray(r, float)
    m = np.asarray(moment, float)
    d2 = np.sum(r * r, axis=-1)[..., None, None]
    mr = np.sum(r * m, axis=-1)[..., None, None]
    eye = np.eye(3)
    outer = lambda a, b: a[..., :, None] * b[..., None, :]  # noqa: E731
    return 3.0 * MU0_4PI_NT / d2**2.5 * (mr * eye + outer(m, r) + outer(r, m)
                                         - 5.0 * mr * outer(r, r) / d2)


@dataclass
class Simulation:
    """What :func:`simulate` returns.

    Attributes
    ----------
    recording : Recording
    truth : Calibration
        The true offsets and correction matrices in the output frame.
    errors : list of SensorErrors
    true_fields : ndarray (N, S, 3)
        Noise-free field at each sensor in the output frame.
    true_tensor : ndarray (N, 3, 3) or None
        The analytic tensor at the array centre in the output frame (dipole only).
    frame : ndarray (3, 3)
        Output frame from the platform frame: ``B_out = frame @ B_platform``.
    spikes : ndarray of int
        Epochs that carry a spike.
    """

    recording: Recording
    truth: Calibration
    errors: list
    true_fields: np.ndarray
    true_tensor: np.ndarray | None
    frame: np.ndarray
    spikes: np.ndarray


def _output_frame(C_ref):
    """Rotation Q with U_ref C_ref = Q (the reference sensor's own orthogonal frame)."""
    R, U = split_rotation_upper(np.linalg.inv(C_ref))
    return R.T, U


def simulate(array, n=3000, noise_nT=1.0, attitudes="sphere", seed=0, errors=None,
             drift_nT=0.0, spikes=0.0, spike_nT=2000.0, dipole=None, sample_rate_hz=10.0,
             field_total_nT=None, tilt_deg=30.0, survey_length_m=10.0, f_ref_noise_nT=0.05,
             ranges=None):
    """Simulate a recording of an array turned in the geomagnetic field.

    Parameters
    ----------
    array : ArrayConfig
        Sensors, positions, reference, the site field (``[field]`` total,
        inclination, declination) and the sensor type (for drawn errors).
    n : int
        Number of epochs.
    noise_nT : float or sequence of float
        White noise sd per axis, per sensor.
    attitudes : str
        One of :data:`ATTITUDES`.
    seed : int
        Seed of everything random.
    errors : list of SensorErrors or None
        The sensors' errors; when None, drawn as :func:`draw_errors` does (a good build, the
        array file's [priors] when given, or ``ranges``).
    drift_nT : float
        Amplitude of a diurnal-like drift of the total field; when nonzero the
        recording has an ``F_ref`` column (the drifting field plus
        ``f_ref_noise_nT`` of reference noise).
    spikes : float
        Fraction of epochs in which one sensor reads ``+-spike_nT`` off on every axis.
    dipole : dict or None
        ``{"position_m": [x, y, z], "moment_Am2": [mx, my, mz]}`` in the world
        frame, relative to the centre the array turns about.
    field_total_nT : float or None
        True total field; the array file's value by default.
    survey_length_m : float
        With ``attitudes="survey"``, the array moves along world x over this length.
    ranges : HardwareRanges or str or True, optional
        Draw the errors (when ``errors`` is None) from realistic hardware ranges
        instead of the priors (see :func:`draw_errors`).

    Returns
    -------
    Simulation
    """
    if n < 1:
        raise InputError(f"--n must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    S = len(array.sensors)
    ref = array.ref_index
    if errors is None:
        # a good build by default; the array file's [priors] when it gives some
        p = priors_for(array.sensor_type, array.priors, array.path) if array.priors else None
        errors = draw_errors(S, ref, array.sensor_type, p, noise_nT, rng, ranges=ranges)
    elif len(errors) != S:
        raise InputError(f"{len(errors)} sensor error sets for {S} sensors")
    F0 = float(array.field.total() if field_total_nT is None else field_total_nT)
    inc, dec = np.radians([array.field.inclination_deg, array.field.declination_deg])
    b_world = F0 * np.array([np.cos(inc) * np.cos(dec), np.cos(inc) * np.sin(dec), np.sin(inc)])
    t = np.arange(n) / float(sample_rate_hz)
    Q = attitude_sequence(attitudes, n, rng, tilt_deg)
    trans = np.zeros((n, 3))
    if attitudes == "survey":
        trans[:, 0] = np.linspace(-survey_length_m / 2, survey_length_m / 2, n)
    F = np.full(n, F0)
    if drift_nT:
        span = max(t[-1], 1.0)
        phase = rng.uniform(0, 2 * np.pi)
        F = F0 + drift_nT * np.sin(2 * np.pi * t / span + phase)
    pos = array.positions
    b_w = np.broadcast_to(b_world * (F / F0)[:, None, None].reshape(n, 1, 1), (n, S, 3)).copy()
    if dipole is not None:
        rd = np.asarray(dipole["position_m"], float)
        m = np.asarray(dipole["moment_Am2"], float)
        r_world = np.einsum("nij,sj->nsi", Q, pos) + trans[:, None, :]
        b_w = b_w + dipole_field(r_world - rd, m)
    b_p = np.einsum("nji,nsj->nsi", Q, b_w)  # Q^T b_w
    C = np.array([e.matrix() for e in errors])
    O = np.array([e.offset() for e in errors])
    x = np.einsum("sij,nsj->nsi", C, b_p) + O[None]
    sig = np.array([e.noise_nT for e in errors])
    x = x + rng.normal(size=x.shape) * sig[None, :, None]
    spike_idx = np.array([], dtype=int)
    if spikes:
        k = round(spikes * n)
        spike_idx = np.sort(rng.choice(n, size=k, replace=False))
        who = rng.integers(0, S, size=k)
        sign = rng.choice([-1.0, 1.0], size=(k, 3))
        x[spike_idx, who, :] += spike_nT * sign
    frame, U_ref = _output_frame(C[ref])
    M = np.array([frame @ np.linalg.inv(Ci) for Ci in C])
    M[ref] = U_ref
    true_fields = np.einsum("ij,nsj->nsi", frame, b_p)
    true_tensor = None
    extra = {}
    if dipole is not None:
        centre = trans - rd
        g_w = dipole_gradient(centre, m)
        g_p = np.einsum("nji,njk,nkl->nil", Q, g_w, Q)
        true_tensor = np.einsum("ij,njk,lk->nil", frame, g_p, frame)
        for c in TENSOR_COLUMNS:
            i, j = "xyz".index(c[2]), "xyz".index(c[3])
            extra[f"{c}_true"] = true_tensor[:, i, j]
    meta = {"array": array.name, "simulated": "bayescal simulate", "seed": str(seed),
            "attitudes": attitudes, "noise_nT": ",".join(f"{s:g}" for s in sig)}
    rec = Recording(t=t, fields={s: x[:, i, :] for i, s in enumerate(array.names)},
                    f_ref=(F + rng.normal(0.0, f_ref_noise_nT, n)) if drift_nT else None,
                    metadata=meta, extra=extra)
    truth = Calibration.from_point(
        array.name, array.reference, array.names, pos, O, M, F0, noise=sig,
        diagnostics={"method": "truth"},
    )
    truth.extra = {"simulation": {
        "seed": seed, "n": n, "attitudes": attitudes, "drift_nT": drift_nT, "spikes": spikes,
        "spike_nT": spike_nT, "spike_epochs": spike_idx.tolist(), "dipole": dipole,
        "frame": frame.tolist(),
        "sensors": {s: {"scale": e.scale.tolist(), "nonorthogonality_deg": e.angles_deg.tolist(),
                        "soft_iron": e.soft_iron.tolist(), "hard_iron_nT": e.hard_iron_nT.tolist(),
                        "bias_nT": e.bias_nT.tolist(),
                        "mount_rotvec_deg": e.mount_rotvec_deg.tolist(), "noise_nT": e.noise_nT}
                    for s, e in zip(array.names, errors, strict=True)},
    }}
    return Simulation(recording=rec, truth=truth, errors=errors, true_fields=true_fields,
                      true_tensor=true_tensor, frame=frame, spikes=spike_idx)

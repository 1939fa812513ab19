"""The bias check: does the posterior sit where a replicate of the data says it should.

The array model integrates each epoch's unknown field direction out under a
uniform density on the sphere (:mod:`bayescal.bayes.exact`). When the
attitudes cover only part of the sphere (a tilt of +-30 deg or less, a
turntable) that density is wrong, and with noise that is not small against
the field (MEMS: 100s of nT) the wrong density biases the fit along the ridge
the attitudes leave weakly determined: in the honesty study a 4-sensor MEMS
cross turned +-30 deg over 3000 epochs had every z offset 1,600 nT (9
posterior sd) and every z scale 3 % off, with a converged, PSIS-checked
posterior. This is the errors-in-variables bias of fitting an ellipsoid to a
partial arc, of order noise^2 / field amplified by the ridge, and it grows
against the posterior's width with the number of epochs.

The check is a parametric bootstrap on the data's own geometry:
:func:`replicate_readings` builds a recording from the posterior-mean
calibration, the calibrated field directions of the real epochs and the
posterior noise; the same engine calibrates it; the shift of the replicate's
posterior mean from the calibration it was built from estimates the bias
(:func:`estimate_bias`). Where the shift is beyond what the replicate's own
Monte Carlo error explains (family-wise over every parameter),
:func:`corrected_values` moves the draws back by it and widens them by the
bias estimate's own uncertainty (factor ``sqrt(1 + 1/R)`` for ``R``
replicates). Every run with partial coverage is checked; the verdict goes to
``diagnostics["bias_check"]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from bayescal.calib.coverage import coverage_fraction
from bayescal.calib.result import derived_quantities

__all__ = ["COVERAGE_FULL", "FAMILY_P", "BiasEstimate", "calibrated_directions",
           "corrected_values", "estimate_bias", "needs_check", "replicate_readings"]

#: Field-direction coverage (fraction of the sphere's cells) above which the uniform
#: direction density is right and no check is made.
COVERAGE_FULL = 0.9
#: Family-wise false-alarm probability of the test over every parameter.
FAMILY_P = 0.01
#: The parameters whose draws are checked and corrected.
CHECKED = ("offset_nT", "matrix", "noise_nT", "field_total_nT")


def calibrated_directions(x, offsets, matrices, noise):
    """Unit field directions of each epoch under a calibration: the noise-weighted mean field.

    Parameters
    ----------
    x : ndarray (N, S, 3)
        Raw readings, nT.
    offsets : ndarray (S, 3)
    matrices : ndarray (S, 3, 3)
    noise : ndarray (S,)
        Noise sds, nT (the weights).

    Returns
    -------
    ndarray (N, 3)
    """
    b = np.einsum("sab,nsb->nsa", np.asarray(matrices, float),
                  np.asarray(x, float) - np.asarray(offsets, float)[None])
    w = 1.0 / np.asarray(noise, float) ** 2
    bbar = np.einsum("s,nsa->na", w, b) / w.sum()
    return bbar / np.linalg.norm(bbar, axis=1, keepdims=True)


def needs_check(x, offsets, matrices, noise, full=COVERAGE_FULL):
    """Whether the attitudes leave the sphere partly uncovered (the check is needed)."""
    u = calibrated_directions(x, offsets, matrices, noise)
    return coverage_fraction(u[np.all(np.isfinite(u), axis=1)]) < full


def replicate_readings(x, offsets, matrices, noise, F, rng):
    """Readings the model itself would give at the data's own field directions.

    Parameters
    ----------
    x : ndarray (N, S, 3)
        The real raw readings (for their calibrated directions).
    offsets, matrices, noise
        The calibration the replicate is built from (posterior means).
    F : ndarray (N,) or float
        Total field per epoch (``F_ref``) or the site field.
    rng : numpy.random.Generator

    Returns
    -------
    ndarray (N, S, 3)
        ``x_ik = M_i^-1 (F_k n_k + e_ik) + O_i``, ``e_ik ~ N(0, noise_i^2 I)``.
    """
    u = calibrated_directions(x, offsets, matrices, noise)
    N, S = np.shape(x)[:2]
    F = np.broadcast_to(np.asarray(F, float), (N,))
    b = F[:, None, None] * u[:, None, :] + rng.standard_normal((N, S, 3)) * np.asarray(
        noise, float)[None, :, None]
    return np.einsum("sab,nsb->nsa", np.linalg.inv(matrices), b) + np.asarray(offsets)[None]


@dataclass
class BiasEstimate:
    """The bias of the posterior mean, estimated from replicates.

    Attributes
    ----------
    bias : dict of str to ndarray
        Replicate posterior mean minus the calibration it was built from, per
        checked quantity (averaged over replicates).
    z : dict of str to ndarray
        ``bias / sd`` (the posterior sd of the real calibration).
    z_max : float
        The largest ``|z|``, and where: ``worst``.
    critical : float
        The family-wise critical ``|z|`` for the number of parameters and replicates.
    significant : bool
    replicates : int
    """

    bias: dict
    z: dict
    z_max: float
    worst: str
    critical: float
    significant: bool
    replicates: int
    summary: dict = field(default_factory=dict)


def _mean_sd(values, key):
    v = np.asarray(values[key], float)
    return v.mean(axis=0), v.std(axis=0, ddof=1)


def estimate_bias(values, replicate_values, names, free_field=True, family_p=FAMILY_P,
                  determined=None):
    """Compare the replicates' posterior means with the calibration they were built from.

    Parameters
    ----------
    values : dict of str to ndarray
        Draws of the real calibration (``offset_nT`` (D, S, 3), ``matrix``, ...).
    replicate_values : list of dict
        Draws of each replicate's calibration.
    names : list of str
        Sensor names (for ``worst``).
    free_field : bool
        The site field was a parameter (else it is not checked).
    family_p : float
    determined : dict of str to ndarray of bool, optional
        Per checked quantity, the entries the data determine (posterior sd well
        below the prior's). Elsewhere the replicate's shift is the prior's pull,
        not a bias of the fit: neither tested nor corrected (bias 0).

    Returns
    -------
    BiasEstimate
    """
    R = len(replicate_values)
    keys = [k for k in CHECKED if k != "field_total_nT" or free_field]
    bias, z = {}, {}
    z_max, worst, n_par = 0.0, "", 0
    for k in keys:
        m, sd = _mean_sd(values, k)
        reps = np.mean([np.asarray(rv[k], float).mean(axis=0) for rv in replicate_values], axis=0)
        b = reps - m
        free = sd > 0
        if determined is not None and k in determined:
            free = free & np.asarray(determined[k], bool)
            b = np.where(free, b, 0.0)
        with np.errstate(all="ignore"):
            zk = np.where(free, b / np.where(free, sd, 1.0), 0.0)
        bias[k], z[k] = b, zk
        n_par += int(np.sum(free))
        if np.any(free):
            j = int(np.argmax(np.where(free, np.abs(zk), -1.0)))
            if abs(float(np.ravel(zk)[j])) > z_max:
                z_max = abs(float(np.ravel(zk)[j]))
                worst = _label(k, np.unravel_index(j, np.shape(zk)), names)
    # each replicate's mean scatters about its expectation by about one posterior sd
    critical = float(stats.norm.isf(family_p / (2 * max(n_par, 1))) * np.sqrt(1.0 / R))
    return BiasEstimate(bias=bias, z=z, z_max=z_max, worst=worst, critical=critical,
                        significant=bool(z_max > critical), replicates=R)


def _label(key, idx, names):
    if key == "field_total_nT":
        return "field_total_nT"
    s = names[idx[0]] if idx else ""
    if key == "offset_nT":
        return f"offset_{'xyz'[idx[1]]} of {s}"
    if key == "matrix":
        return f"matrix_{'xyz'[idx[1]]}{'xyz'[idx[2]]} of {s}"
    return f"{key} of {s}"


def corrected_values(values, est, extra_sd=None):
    """The draws moved back by the estimated bias and widened by its uncertainty.

    Parameters
    ----------
    values : dict of str to ndarray
    est : BiasEstimate

    extra_sd : dict of str to ndarray, optional
        Per quantity, a further uncertainty of the correction (nT or
        dimensionless, as the quantity), added in quadrature to the spread.

    Returns
    -------
    dict of str to ndarray
        A copy of ``values``; the checked quantities shifted by ``-bias`` and
        spread about their mean by ``sqrt(1 + 1/R)``, the derived quantities
        (scale, non-orthogonality, misalignment) recomputed from the matrices.
    """
    out = dict(values)
    widen = np.sqrt(1.0 + 1.0 / est.replicates)
    for k, b in est.bias.items():
        v = np.asarray(values[k], float)
        m = v.mean(axis=0)
        f = widen
        if extra_sd is not None and k in extra_sd:
            sd = v.std(axis=0, ddof=1)
            with np.errstate(all="ignore"):
                f = np.sqrt(widen**2 + np.where(sd > 0, (extra_sd[k] / sd) ** 2, 0.0))
        new = m - b + f * (v - m)
        if k == "noise_nT":
            new = np.maximum(new, 1e-12)
        out[k] = new
    out.update(derived_quantities(out["matrix"]))
    return out


#: A parameter counts as determined by the data when its posterior sd is below this
#: fraction of its prior sd.
DETERMINED_RATIO = 0.3


def _determined(values, diagnostics, array):
    """Per checked quantity, the entries whose posterior sd is well below the prior's."""
    from bayescal.bayes.priors import Priors

    chosen = diagnostics.get("sensor_type_chosen") or {}
    S = len(array.names)
    sd_o, sd_d, sd_m = np.full((S, 3), np.inf), np.full(S, np.inf), np.full(S, np.inf)
    for i, s in enumerate(array.names):
        p = (chosen.get(s) or {}).get("priors")
        if p:
            pr = Priors(**p)
            sd_o[i] = pr.offset_sd_nT
            sd_d[i], sd_m[i] = pr.entry_sd()
    prior_M = np.where(np.eye(3, dtype=bool)[None], sd_d[:, None, None], sd_m[:, None, None])
    out = {}
    for k, prior in (("offset_nT", sd_o), ("matrix", prior_M)):
        sd = np.asarray(values[k], float).std(axis=0, ddof=1)
        out[k] = sd < DETERMINED_RATIO * prior
    out["field_total_nT"] = np.asarray(
        np.std(values["field_total_nT"]) < DETERMINED_RATIO * array.field.sd_nT)
    return out


def _centre(values, F, free):
    """The calibration a replicate is built from: draws' means, and the field per epoch."""
    m = [np.asarray(values[k], float).mean(axis=0) for k in ("offset_nT", "matrix", "noise_nT")]
    F_rep = np.full(len(F), float(np.mean(values["field_total_nT"]))) if free else F
    return (*m, F_rep)


def check_and_correct(post, x, F, array, sample, seed=0, replicates=1, force=False,
                      iterations=3):
    """Run the bias check on a posterior and return it, corrected where the check calls for it.

    Parameters
    ----------
    post : PosteriorResult
        The real calibration (:func:`bayescal.bayes.engine.sample_posterior`).
    x : ndarray (N, S, 3)
    F : ndarray (N,)
        The total field the calibration used per epoch.
    array : ArrayConfig
    sample : callable
        ``sample(readings, seed) -> PosteriorResult``: the same engine, same options.
    seed : int
    replicates : int
    force : bool
        Check even when the attitudes cover the sphere.
    iterations : int
        At most this many rounds when the bias is significant: each later
        round re-estimates the bias at the corrected calibration (one replicate
        each) until it changes by less than one posterior sd.

    Returns
    -------
    post : PosteriorResult
        ``post`` itself, or a copy with corrected draws and calibration.
    report : dict
        For ``diagnostics["bias_check"]``.
    warnings : list of str
    """
    from dataclasses import replace

    from bayescal.calib.result import Calibration

    q = post.values
    free = post.calibration.field_total.get("sd") is not None
    centre = _centre(q, F, free)
    if not force and not needs_check(x, *centre[:3]):
        return post, {"checked": False, "reason": "the attitudes cover the sphere"}, []
    chosen_model = str(post.diagnostics.get("chosen_model", "base"))
    if not chosen_model.startswith("base"):
        # the replicate is calibrated by the seed paper's model: its shift is not the bias of
        # a model with more terms
        return post, {"checked": False,
                      "reason": f"the chosen model '{chosen_model}' is not the seed paper's"}, []
    if post.diagnostics.get("field_model") == "planar":
        return post, {"checked": False,
                      "reason": "a planar turn: its field model is the turn's"}, []
    if not post.diagnostics.get("converged", True):
        # an unconverged posterior is reported as such; a replicate would not converge either
        return post, {"checked": False, "reason": "the posterior did not converge"}, []
    rng = np.random.default_rng([seed, 0xB1A5])
    reps = []
    for r in range(replicates):
        reps.append(sample(replicate_readings(x, *centre, rng), seed + 1 + r).values)
    det = _determined(q, post.diagnostics, array)
    est = estimate_bias(q, reps, array.names, free_field=free, determined=det)
    report = {"checked": True, "replicates": replicates, "z_max": round(est.z_max, 2),
              "worst": est.worst, "critical_z": round(est.critical, 2),
              "significant": est.significant, "corrected": est.significant}
    if not est.significant:
        return post, report, []
    values = corrected_values(q, est)
    # the bias at the corrected calibration, not at the biased one: iterate to the point whose
    # replicate comes back where the real calibration is (a few rounds; each one replicate)
    rounds, settled, last = 1, iterations <= 1, None
    for _ in range(iterations - 1):
        xr = replicate_readings(x, *_centre(values, F, free), rng)
        rep = sample(xr, seed + 100 + rounds).values
        est_k = estimate_bias(values, [rep], array.names, free_field=free, determined=det)
        last = {k: np.abs(est_k.bias[k] - est.bias[k]) for k in est.bias}
        change = max(float(np.max(last[k] / np.where(sd > 0, sd, np.inf)))
                     for k in est.bias for sd in [np.asarray(q[k], float).std(axis=0, ddof=1)])
        est, rounds = est_k, rounds + 1
        settled = change < 1.0
        # not settled: what the last round still moved is uncertainty of the correction
        values = corrected_values(q, est, None if settled else last)
        if settled:
            break
    report["rounds"] = rounds
    report["settled"] = bool(settled)
    field_known = None if free else float(np.mean(F))
    cal = Calibration.from_draws(array.name, array.reference, array.names, array.positions,
                                 values, field_known=field_known)
    cal.diagnostics = post.calibration.diagnostics
    k = report["worst"]
    warn = (f"bias: the attitudes cover only part of the sphere and the noise is large enough "
            f"to bias the fit along what they leave weakly determined: a replicate built from "
            f"the calibration itself came back {report['z_max']:.1f} posterior sd off ({k}; "
            f"critical {report['critical_z']:.1f}); the draws were moved back by the replicate's "
            f"shift and widened {np.sqrt(1 + 1 / replicates):.2f}x for its uncertainty"
            + ("" if settled else f"; the correction had not settled after {rounds} rounds "
               "and the draws were widened by what its last round still moved")
            + ". Record more of the sphere to remove it")
    attrs = {**post.attrs, "bias_corrected": 1}
    return replace(post, calibration=cal, values=values, attrs=attrs), report, [warn]

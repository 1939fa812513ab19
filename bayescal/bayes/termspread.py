"""The uncertainty of an array's plug-in correction terms, carried into its posterior.

When a sensor of an array needs correction terms (drift, nonlinearity,
temperature, eddy currents: :mod:`bayescal.bayes.terms`), the array posterior
is sampled on the readings less those terms at their one-sensor posterior
means (``pipeline._array_models``). That posterior is conditional on the
terms: it treats their coefficients as known. The terms' own uncertainty is
added here, in the way multiple imputation does it, at the cost of a
least-squares fit per imputation instead of a posterior:

1. K draws of each sensor's coefficients from its one-sensor posterior give K
   corrections ``delta_k`` of the readings, against the mean correction
   ``delta_0`` the posterior was sampled with;
2. the array's least-squares fit (:func:`bayescal.calib.twostage.calibrate_ls`,
   the same estimator the posterior is seeded from) of the readings less
   ``delta_k - delta_0`` moves by ``s_k`` (offsets and matrices) from its fit
   of the readings as sampled: the response of the calibration to that draw
   of the terms, with the noise held fixed;
3. draw ``j`` of the posterior is moved by ``s_{k(j)}``, the K shifts spread
   evenly over the draws in a seeded random order (independent of chains, so
   R-hat is unchanged), and the derived quantities are recomputed.

The draws then follow ``p(theta | y, beta)`` mixed over ``p(beta | y_s)``, to
first order in the shifts (they are small against the field). The approximation
is checked: the spread the terms add is reported per quantity
(:func:`spread_report`), as a share of the posterior sd.
"""

from __future__ import annotations

import numpy as np

from bayescal.calib.result import derived_quantities
from bayescal.calib.twostage import calibrate_ls

__all__ = ["coefficient_draws", "spread_report", "spread_values", "term_shifts"]

#: Imputations of the terms (least-squares fits; each costs about as much as the seed's).
IMPUTATIONS = 16


def coefficient_draws(draws, names, k, rng):
    """``k`` draws of a sensor's term coefficients from its one-sensor posterior.

    Parameters
    ----------
    draws : ndarray (D, P)
        Equally weighted posterior draws of the sensor model.
    names : list of str
        The parameter names (``"term.label"`` for a term's coefficients).
    k : int
    rng : numpy.random.Generator

    Returns
    -------
    list of dict
        Per draw ``{"term.label": {"mean": value}}``: the shape of a
        calibration's ``coefficients`` (``diagnostics["model_selection"][s]``).
    """
    draws = np.asarray(draws, float)
    rows = rng.choice(len(draws), size=k, replace=len(draws) < k)
    cols = [(j, n) for j, n in enumerate(names) if "." in n]
    return [{n: {"mean": float(draws[r, j])} for j, n in cols} for r in rows]


def term_shifts(x, F, ref, names, deltas, delta0):
    """The least-squares calibration's response to each draw of the terms.

    Parameters
    ----------
    x : ndarray (N, S, 3)
        The readings as the posterior saw them (less ``delta0``).
    F : ndarray (N,)
    ref : int
    names : list of str
    deltas : list of ndarray (N, S, 3)
        The corrections of the terms at each draw of their coefficients.
    delta0 : ndarray (N, S, 3)
        The correction at the coefficients' posterior means (already taken off ``x``).

    Returns
    -------
    list of (ndarray (S, 3), ndarray (S, 3, 3))
        Per draw, the shift of the offsets (nT) and of the matrices.
    """
    with np.errstate(all="ignore"):
        base = calibrate_ls(x, F, ref, names)
        out = []
        for d in deltas:
            ls = calibrate_ls(x - (np.asarray(d, float) - delta0), F, ref, names)
            out.append((ls.offsets - base.offsets, ls.matrices - base.matrices))
    return out


def spread_values(values, shifts, rng):
    """The posterior draws moved by the terms' shifts (module docstring, step 3).

    Parameters
    ----------
    values : dict of str to ndarray
        Posterior draws (:data:`bayescal.io.posterior.VARIABLES`), ``(D, ...)``.
    shifts : list of (ndarray (S, 3), ndarray (S, 3, 3))
    rng : numpy.random.Generator

    Returns
    -------
    dict of str to ndarray
        A copy, ``offset_nT`` and ``matrix`` moved and the derived quantities
        (scale, non-orthogonality, misalignment) recomputed. Every moved matrix keeps
        det > 0 (a shift that would leave the support is swapped for another).
    """
    out = dict(values)
    D = len(values["offset_nT"])
    k = np.resize(np.arange(len(shifts)), D)
    rng.shuffle(k)
    M = np.asarray(values["matrix"], float)
    sO = np.stack([s[0] for s in shifts])
    sM = np.stack([s[1] for s in shifts])
    # the support: a shift that would leave some matrix with det <= 0 (an undetermined
    # column, e.g. a planar turn's) is replaced by one of the draw's shifts that keeps every
    # det > 0, chosen at random; a draw with none stays unshifted
    with np.errstate(all="ignore"):
        inside = np.all(np.linalg.det(M[:, None] + sM[None]) > 0, axis=2)   # (D, K)
    bad = ~inside[np.arange(D), k]
    for j in np.flatnonzero(bad):
        ok = np.flatnonzero(inside[j])
        k[j] = rng.choice(ok) if len(ok) else -1
    dO = np.where((k >= 0)[:, None, None], sO[k], 0.0)
    dM = np.where((k >= 0)[:, None, None, None], sM[k], 0.0)
    out["offset_nT"] = np.asarray(values["offset_nT"], float) + dO
    out["matrix"] = M + dM
    out.update(derived_quantities(out["matrix"]))
    return out


def spread_report(before, after, names):
    """How much the terms' uncertainty widened the posterior, per sensor.

    Returns
    -------
    dict
        Per sensor ``{"offset_sd_ratio": max over axes of sd after / before,
        "matrix_sd_ratio": the same over the matrix entries that vary}``.
    """
    out = {}
    for i, s in enumerate(names):
        row = {}
        for key, label in (("offset_nT", "offset_sd_ratio"), ("matrix", "matrix_sd_ratio")):
            b = np.asarray(before[key], float)[:, i].reshape(len(before[key]), -1).std(axis=0)
            a = np.asarray(after[key], float)[:, i].reshape(len(after[key]), -1).std(axis=0)
            ok = b > 0
            row[label] = round(float(np.max(a[ok] / b[ok])), 3) if ok.any() else 1.0
        out[s] = row
    return out


def spread_posterior(post, recording, array, F, delta0, choice, terms, seed=0,
                     k=IMPUTATIONS):
    """An array posterior sampled with plug-in terms, widened by the terms' uncertainty.

    Parameters
    ----------
    post : PosteriorResult
        The array posterior of the readings less ``delta0``.
    recording : Recording
        The recording the terms were fitted to (the calibration's units).
    array : ArrayConfig
    F : ndarray (N,)
        The total field the posterior used per epoch.
    delta0 : ndarray (N, S, 3)
        The terms' correction at their posterior means.
    choice : ModelChoice
        The sensors' model selection (:func:`bayescal.bayes.choose.choose_models`).
    terms : dict of str to str
        Sensor to chosen model, for the sensors whose terms were taken off.
    seed : int
    k : int
        Number of imputations.

    Returns
    -------
    PosteriorResult
        A copy with the moved draws, the calibration summarising them and
        ``diagnostics["term_spread"]`` (``imputations``, per sensor the sd ratios).
    """
    from dataclasses import replace

    from bayescal.bayes.choose import chosen_correction
    from bayescal.calib.result import Calibration

    rng = np.random.default_rng([seed, 0x7E2A])
    names = array.names
    draws = {s: coefficient_draws(choice.per_sensor[s].posterior.draws,
                                  choice.per_sensor[s].posterior.model.names, k, rng)
             for s in terms}
    deltas = []
    for j in range(k):
        sel = {s: {**v, "coefficients": draws[s][j]} if s in terms else v
               for s, v in choice.diagnostics.items()}
        deltas.append(chosen_correction({"model_selection": sel, "array_terms": terms},
                                        recording, names, factor=1.0)[0])
    x = recording.stacked(names) - delta0
    shifts = term_shifts(x, F, array.ref_index, names, deltas, delta0)
    values = spread_values(post.values, shifts, rng)
    free = post.calibration.field_total.get("sd") is not None
    cal = Calibration.from_draws(array.name, array.reference, names, array.positions, values,
                                 field_known=None if free else float(np.mean(F)))
    cal.diagnostics = post.calibration.diagnostics
    diag = dict(post.diagnostics)
    diag["term_spread"] = {"imputations": int(k), "method": "least-squares response",
                           "sensors": spread_report(post.values, values, names)}
    return replace(post, calibration=cal, values=values, diagnostics=diag)

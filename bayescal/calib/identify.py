"""What the data determine, and what they leave to the prior.

A rotation in a uniform field determines a calibration only along the field
directions it visits: a planar turn about z (turntable, ship, car) keeps every
sensor's z reading constant, so the z scale and the z offset are not
determined separately, only the calibrated vertical field
``k_z (x_z - O_z)`` (strictly ``(M (xbar - O))_z`` at the mean reading); the
x and y offsets likewise trade with ``M_xz``, ``M_yz``.

This module finds those combinations from the Fisher information of the
residuals at a calibration (the least-squares seed or the posterior mean)
against the prior:

- :func:`fisher_information`: ``J^T J`` of whitened per-epoch residuals (the
  reference's total-field residual, every other sensor's vector difference from
  the reference) in the flat parameter vector of :func:`parameter_names`;
- :func:`identifiability`: the eigen-directions of the prior-whitened
  information, each with its posterior sd against its prior sd (a Laplace
  prediction), the per-parameter ratios, and the named "quiet axis"
  combinations; with posterior draws, every sd is also *measured* from the
  draws, so the prediction is checked each time it is used.

Pure functions of arrays.
"""

from __future__ import annotations

import numpy as np

__all__ = ["draws_matrix", "fisher_information", "identifiability", "parameter_names",
           "prior_sd_vector"]

AXES = "xyz"
DETERMINED = 0.3      # posterior sd / prior sd below this: determined by the data
UNDETERMINED = 0.7    # above this: left to the prior
QUIET = 0.1           # a reading axis whose sd is below this fraction of F is "quiet"


def _entries(i, ref):
    """Matrix entries (r, c) of sensor i in the parameter vector."""
    if i == ref:
        return [(r, c) for r in range(3) for c in range(3) if c >= r]
    return [(r, c) for r in range(3) for c in range(3)]


def parameter_names(names, ref, free_field):
    """Names of the flat parameter vector: offsets, matrix entries, the field.

    Returns
    -------
    list of (str, str, tuple)
        ``(sensor, label, index)`` with label ``"offset z"`` or ``"matrix zz"``
        (or ``"field"``) and index ``("offset", i, a)``, ``("matrix", i, r, c)``
        or ``("field",)``.
    """
    out = []
    S = len(names)
    for i in range(S):
        out += [(names[i], f"offset {AXES[a]}", ("offset", i, a)) for a in range(3)]
    for i in range(S):
        out += [(names[i], f"matrix {AXES[r]}{AXES[c]}", ("matrix", i, r, c))
                for r, c in _entries(i, ref)]
    if free_field:
        out.append(("", "field", ("field",)))
    return out


def prior_sd_vector(params, offset_sd, entry_sd, field_sd=None):
    """Prior sd of every parameter of :func:`parameter_names`.

    Parameters
    ----------
    params : list
        From :func:`parameter_names`.
    offset_sd : sequence of float (S,)
        Per sensor, nT.
    entry_sd : sequence of (float, float) (S,)
        Per sensor, the prior sd of the diagonal and off-diagonal entries of M.
    field_sd : float, optional
    """
    sd = []
    for _, _, idx in params:
        if idx[0] == "offset":
            sd.append(offset_sd[idx[1]])
        elif idx[0] == "matrix":
            sd.append(entry_sd[idx[1]][0] if idx[2] == idx[3] else entry_sd[idx[1]][1])
        else:
            sd.append(field_sd)
    return np.asarray(sd, float)


def fisher_information(x, F, offsets, matrices, noise, ref, free_field, n_max=2000):
    """Fisher information of the calibration's parameters, from whitened residuals.

    Residuals per epoch: the reference's ``(|M_ref (x_ref - O_ref)| - F) / s_ref``
    and, for every other sensor, ``(M_i (x_i - O_i) - M_ref (x_ref - O_ref)) /
    sqrt(s_i^2 + s_ref^2)``. Evaluated on at most ``n_max`` evenly spaced epochs
    and scaled up to all of them.

    Parameters
    ----------
    x : ndarray (N, S, 3)
    F : ndarray (N,) or float
    offsets : ndarray (S, 3)
    matrices : ndarray (S, 3, 3)
    noise : ndarray (S,)
    ref : int
    free_field : bool
        Include the total field as a parameter.

    Returns
    -------
    ndarray (P, P)
        In the order of :func:`parameter_names`.
    """
    x = np.asarray(x, float)
    N, S, _ = x.shape
    F = np.broadcast_to(np.asarray(F, float), (N,))
    idx = np.arange(N) if N <= n_max else np.linspace(0, N - 1, n_max).astype(int)
    xs = x[idx]
    n = len(idx)
    O = np.asarray(offsets, float)
    M = np.asarray(matrices, float)
    s = np.asarray(noise, float)
    # column offsets in the parameter vector
    col_off = [3 * i for i in range(S)]
    col_mat, k = [], 3 * S
    for i in range(S):
        col_mat.append(k)
        k += len(_entries(i, ref))
    P = k + (1 if free_field else 0)
    d = xs - O[None]                                   # (n, S, 3)
    b = np.einsum("sab,nsb->nsa", M, d)                # (n, S, 3)
    blocks = []
    # reference: scalar residual
    J = np.zeros((n, P))
    bref = b[:, ref]
    u = bref / np.linalg.norm(bref, axis=1, keepdims=True)
    J[:, col_off[ref]:col_off[ref] + 3] = -(u @ M[ref]) / s[ref]
    for j, (r, c) in enumerate(_entries(ref, ref)):
        J[:, col_mat[ref] + j] = u[:, r] * d[:, ref, c] / s[ref]
    if free_field:
        J[:, -1] = -1.0 / s[ref]
    blocks.append(J)
    # other sensors: vector difference from the reference
    for i in range(S):
        if i == ref:
            continue
        sd = np.hypot(s[i], s[ref])
        Ji = np.zeros((n, 3, P))
        Ji[:, :, col_off[i]:col_off[i] + 3] = -M[i][None] / sd
        Ji[:, :, col_off[ref]:col_off[ref] + 3] = M[ref][None] / sd
        for j, (r, c) in enumerate(_entries(i, ref)):
            Ji[:, r, col_mat[i] + j] = d[:, i, c] / sd
        for j, (r, c) in enumerate(_entries(ref, ref)):
            Ji[:, r, col_mat[ref] + j] = -d[:, ref, c] / sd
        blocks.append(Ji.reshape(3 * n, P))
    Jall = np.concatenate(blocks, axis=0)
    return (Jall.T @ Jall) * (N / n)


def draws_matrix(params, offsets, matrices, field=None):
    """Posterior draws as rows of the flat parameter vector.

    Parameters
    ----------
    params : list
        From :func:`parameter_names`.
    offsets : ndarray (D, S, 3)
    matrices : ndarray (D, S, 3, 3)
    field : ndarray (D,), optional

    Returns
    -------
    ndarray (D, P)
    """
    cols = []
    for _, _, idx in params:
        if idx[0] == "offset":
            cols.append(offsets[:, idx[1], idx[2]])
        elif idx[0] == "matrix":
            cols.append(matrices[:, idx[1], idx[2], idx[3]])
        else:
            cols.append(np.full(len(offsets), np.nan) if field is None else field)
    return np.column_stack(cols)


def _label(p):
    s, lab, _ = p
    return f"{s} {lab}" if s else lab


def _combination_text(coef, weight, params, max_terms=3):
    """``"s1 offset z + 880 s1 matrix zz"``: a linear functional, leading term 1.

    ``coef`` are the physical coefficients, already scaled so that the leading
    term's is 1; ``weight`` orders the terms (their share of the prior sd).
    """
    order = np.argsort(-np.abs(weight))
    txt = ""
    for n, j in enumerate(order[:max_terms]):
        if n and abs(weight[j]) < 0.2 * abs(weight[order[0]]):
            break
        c = coef[j]
        mag = abs(c)
        lab = _label(params[j])
        part = lab if abs(mag - 1.0) < 1e-9 else f"{mag:.3g} {lab}"
        sign = "-" if c < 0 else "+"
        txt += f" {sign} {part}" if txt else (f"-{part}" if c < 0 else part)
    return txt


def _measured_sd(coef, D):
    """Sd over draws of the linear functional ``D @ coef`` (NaN without draws)."""
    if D is None:
        return None
    ok = np.isfinite(coef) & (coef != 0)
    v = D[:, ok] @ coef[ok]
    return float(np.std(v, ddof=1)) if len(v) > 1 else None


def identifiability(H, prior_sd, params, draws=None, x=None, F=None, point=None, ref=0,
                    max_combinations=12):
    """Which combinations the data determine, and which they leave to the prior.

    Parameters
    ----------
    H : ndarray (P, P)
        Fisher information (:func:`fisher_information`).
    prior_sd : ndarray (P,)
        Prior sd of every parameter (:func:`prior_sd_vector`).
    params : list
        From :func:`parameter_names`.
    draws : ndarray (D, P), optional
        Posterior draws (:func:`draws_matrix`): every posterior sd is then also
        measured from them (``posterior_sd``), beside the Laplace prediction
        (``predicted_sd``).
    x, F : ndarray, optional
        The readings (N, S, 3) and total field: with ``point`` they name the
        quiet-axis combinations ``k_a (x_a - O_a)``.
    point : (ndarray (S, 3), ndarray (S, 3, 3)), optional
        The calibration at which H was taken.
    ref : int
    max_combinations : int
        At most this many of the least determined eigen-directions are listed.

    Returns
    -------
    dict
        ``parameters``: per parameter ``{sensor, parameter, prior_sd, predicted_sd,
        posterior_sd, ratio, status}``; ``combinations``: the poorly determined
        eigen-directions ``{combination, prior_sd, predicted_sd, posterior_sd,
        ratio, status, parameters}``; ``determined``: the named combinations the
        data fix where single parameters are not (quiet axes), same keys;
        ``summary``: counts and the worst measured ratio of an undetermined
        direction (``undetermined_ratio_min``: 1 means as wide as the prior).
        ``ratio`` is posterior sd / prior sd (measured when draws are given).
    """
    L = np.asarray(prior_sd, float)
    P = len(L)
    ok = np.isfinite(L) & (L > 0)
    Hw = np.zeros((P, P))
    Hw[np.ix_(ok, ok)] = (L[ok, None] * H[np.ix_(ok, ok)] * L[None, ok])
    lam, V = np.linalg.eigh(Hw)
    lam = np.maximum(lam, 0.0)
    post_w = (V / (1.0 + lam)) @ V.T                     # posterior cov, whitened
    pred_sd = L * np.sqrt(np.clip(np.diag(post_w), 0, None))
    D = None if draws is None else np.asarray(draws, float)

    def status(r):
        return ("determined" if r < DETERMINED else "undetermined" if r > UNDETERMINED
                else "weak")

    parameters = []
    for j, p in enumerate(params):
        if not ok[j]:
            continue
        meas = None if D is None else float(np.std(D[:, j], ddof=1))
        r = (meas if meas is not None else pred_sd[j]) / L[j]
        parameters.append({"sensor": p[0], "parameter": p[1], "prior_sd": float(L[j]),
                           "predicted_sd": float(pred_sd[j]), "posterior_sd": meas,
                           "ratio": float(r), "status": status(r)})
    combos = []
    order = np.argsort(lam)                               # least determined first
    for j in order[:max_combinations]:
        ratio_pred = 1.0 / np.sqrt(1.0 + lam[j])
        if ratio_pred < DETERMINED:
            break
        v = V[:, j]
        coef = np.where(ok, v / np.where(ok, L, 1.0), 0.0)  # functional in physical units
        lead = int(np.argmax(np.abs(v)))
        c = coef / coef[lead]
        prior = float(np.sqrt(np.sum((c * L) ** 2)))
        pred = prior * ratio_pred
        meas = _measured_sd(c, D)
        r = (meas if meas is not None else pred) / prior
        combos.append({"combination": _combination_text(c, c * L, params), "prior_sd": prior,
                       "predicted_sd": float(pred), "posterior_sd": meas, "ratio": float(r),
                       "predicted_ratio": float(ratio_pred), "status": status(r),
                       "parameters": [_label(params[k]) for k in np.argsort(-np.abs(v))[:3]]})
    determined = []
    if x is not None and point is not None:
        determined = _quiet_axes(H, L, post_w, params, D, x, F, point, ref)
    und = [c for c in combos if c["predicted_ratio"] > UNDETERMINED]
    summary = {
        "parameters": len(parameters),
        "determined": sum(p["status"] == "determined" for p in parameters),
        "weak": sum(p["status"] == "weak" for p in parameters),
        "undetermined": sum(p["status"] == "undetermined" for p in parameters),
        "undetermined_directions": len(und),
        "undetermined_ratio_min": (min(c["ratio"] for c in und) if und else None),
        "measured": D is not None,
    }
    return {"parameters": parameters, "combinations": combos, "determined": determined,
            "summary": summary}


def _quiet_axes(H, L, post_w, params, D, x, F, point, ref):
    """Named combinations ``(M_i (xbar_i - O_i))_a`` of the axes whose reading barely moves."""
    O, M = (np.asarray(v, float) for v in point)
    x = np.asarray(x, float)
    Fm = float(np.mean(F))
    pos = {p[2]: j for j, p in enumerate(params)}
    out = []
    S = x.shape[1]
    for i in range(S):
        xbar = x[:, i].mean(axis=0)
        spread = x[:, i].std(axis=0)
        name = params[pos[("offset", i, 0)]][0]
        for a in range(3):
            if spread[a] > QUIET * Fm:
                continue
            # b_a = sum_c M[a, c] (xbar_c - O_c): gradient in parameter space
            g = np.zeros(len(params))
            for c in range(3):
                g[pos[("offset", i, c)]] = -M[i, a, c]
                key = ("matrix", i, a, c)
                if key in pos:
                    g[pos[key]] = xbar[c] - O[i, c]
            prior = float(np.sqrt(np.sum((g * L) ** 2)))
            gw = g * L
            pred = float(np.sqrt(max(gw @ post_w @ gw, 0.0)))
            meas = None
            if D is not None:
                Oi = D[:, [pos[("offset", i, c)] for c in range(3)]]
                row = np.column_stack([D[:, pos[("matrix", i, a, c)]] if ("matrix", i, a, c) in pos
                                       else np.zeros(len(D)) for c in range(3)])
                meas = float(np.std(np.sum(row * (xbar[None] - Oi), axis=1), ddof=1))
            r = (meas if meas is not None else pred) / prior
            ax = AXES[a]
            singles = {}
            for lab in (f"offset {ax}", f"matrix {ax}{ax}"):
                key = ("offset", i, a) if lab.startswith("offset") else ("matrix", i, a, a)
                j = pos.get(key)
                if j is not None:
                    sd = (float(np.std(D[:, j], ddof=1)) if D is not None
                          else float(L[j] * np.sqrt(post_w[j, j])))
                    singles[lab] = {"prior_sd": float(L[j]), "posterior_sd": sd,
                                    "ratio": sd / float(L[j])}
            out.append({"sensor": name,
                        "combination": f"{name}: k_{ax} (x_{ax} - O_{ax}) = (M (xbar - O))_{ax}",
                        "reading_sd_nT": float(spread[a]), "mean_reading_nT": float(xbar[a]),
                        "prior_sd": prior, "predicted_sd": pred, "posterior_sd": meas,
                        "ratio": float(r), "status": ("determined" if r < DETERMINED else
                                                      "weak" if r <= UNDETERMINED
                                                      else "undetermined"),
                        "singles": singles})
    return out


def identify_calibration(x, F, cal, priors, free_field, field_sd=None, values=None):
    """:func:`identifiability` of a calibration, for ``diagnostics["identifiability"]``.

    Parameters
    ----------
    x : ndarray (N, S, 3)
        The calibration recording's raw readings.
    F : ndarray (N,)
    cal : Calibration
        Its ``offsets``, ``matrices``, ``noise``, ``names`` and ``reference``.
    priors : list
        Per sensor, objects with ``offset_sd_nT`` and ``entry_sd()`` (Priors).
    free_field : bool
        The total field was a parameter (not recorded per epoch).
    field_sd : float, optional
    values : dict, optional
        Posterior draws (``offset_nT`` (D, S, 3), ``matrix`` (D, S, 3, 3),
        ``field_total_nT`` (D,)): the posterior sds are then measured.

    Returns
    -------
    dict
        As :func:`identifiability`, JSON-ready.
    """
    names = list(cal.names)
    ref = names.index(cal.reference)
    params = parameter_names(names, ref, free_field)
    noise = np.asarray(cal.noise, float)
    noise = np.where(np.isfinite(noise) & (noise > 0), noise, 1.0)
    H = fisher_information(x, F, cal.offsets, cal.matrices, noise, ref, free_field)
    L = prior_sd_vector(params, [p.offset_sd_nT for p in priors],
                        [p.entry_sd() for p in priors], field_sd)
    D = None
    if values is not None and "offset_nT" in values and "matrix" in values:
        D = draws_matrix(params, np.asarray(values["offset_nT"]), np.asarray(values["matrix"]),
                         None if not free_field else np.asarray(values.get("field_total_nT")))
    return identifiability(H, L, params, draws=D, x=x, F=F, point=(cal.offsets, cal.matrices),
                           ref=ref)

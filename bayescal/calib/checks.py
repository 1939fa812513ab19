"""Posterior predictive checks of a calibration's total-field residuals.

The model behind every calibration says that, calibrated, each sensor's
total-field residual ``r = |M (x - O)| - F`` is white Gaussian noise of sd
``sigma`` (the posterior's noise), apart from rare spikes. These checks ask
whether the recording agrees, each with a statistic, its distribution under the
model, a p-value and a verdict:

- **direction**: the mean residual in each of the 72 equal-area cells of the
  field's direction (:mod:`bayescal.calib.coverage`). Under the model
  ``T = sum_c n_c (m_c - m)^2 / sigma^2`` is chi-square with ``K - 1`` degrees
  of freedom (K cells with at least :data:`MIN_CELL` epochs). An unmodelled
  nonlinearity, soft iron beyond the model or a field that is not uniform shows
  here, as a map on the sphere. Correlated noise makes cell means vary more:
  T is scaled by ``(1 - rho) / (1 + rho)``, rho the lag-1 autocorrelation of
  the direction-free residual (below).
- **time**: the lag-1 autocorrelation of the residual in time order
  (``rho1 sqrt(N)`` is standard normal under the model), computed both on the
  residual and on what is left once the direction structure (cell means) is
  removed, and drift: the same chi-square over 20 consecutive blocks of the
  direction-free residual, with each block's count reduced by the correlation
  (``n (1 - rho) / (1 + rho)``), plus a straight-line trend in nT/s.
- **temperature** (when the recording has a temperature column): the
  correlation of the direction-free residual with temperature, its slope in
  nT/degC, tested with the same effective sample size.
- **spikes**: an epoch is a spike when its direction-free residual is more than
  ``z*`` robust sds (1.4826 MAD) from zero, and so is its departure from the
  mean of its two neighbours in time (a spike is isolated; a slow, correlated
  wander is not), ``z*`` the two-sided normal
  quantile at family-wise level :data:`ALPHA` over every epoch and sensor
  (Bonferroni), so that clean data call, with probability 0.99, no epoch a spike
  however long the recording.

Every verdict uses the level ``ALPHA / n_tests`` (Bonferroni over the checks
and the sensors), so a calibration whose model holds gets a ``misfit``
warning with probability at most :data:`ALPHA`. Pure functions of arrays.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from bayescal.calib.coverage import N_CELLS, cell_index, unit

__all__ = ["ALPHA", "MIN_CELL", "TEMPERATURE_NAMES", "check_warnings", "direction_check",
           "find_temperature", "model_checks", "spike_test", "time_check"]

ALPHA = 0.01        #: family-wise level of every test (misfit and spikes)
MIN_CELL = 5        #: epochs a direction cell needs to take part in the direction check
N_BLOCKS = 20       #: consecutive blocks of the drift check
TEMPERATURE_NAMES = ("temperature", "temp", "temp_c", "temperature_c", "t_c", "temp_degc",
                     "temperature_degc")


def find_temperature(extra):
    """The temperature column of a recording's extra columns, or ``(None, None)``.

    Parameters
    ----------
    extra : dict of str to ndarray
        :attr:`Recording.extra <bayescal.io.recording.Recording.extra>`.

    Returns
    -------
    name : str or None
    values : ndarray (N,) or None
    """
    for k, v in (extra or {}).items():
        if str(k).lower() in TEMPERATURE_NAMES:
            return str(k), np.asarray(v, float)
    return None, None


def _cell_means(cells, r, keep):
    """Per-cell count and mean of ``r`` over the kept epochs; the mean per epoch."""
    n = np.bincount(cells[keep], minlength=N_CELLS).astype(float)
    s = np.bincount(cells[keep], weights=r[keep], minlength=N_CELLS)
    m = np.divide(s, n, out=np.zeros(N_CELLS), where=n > 0)
    return n, m, m[cells]


def direction_check(u, r, sigma, keep=None, level=ALPHA, eff=1.0):
    """Structure of the residual over field direction (chi-square of cell means).

    Parameters
    ----------
    u : ndarray (N, 3)
        Calibrated field directions.
    r : ndarray (N,)
        Total-field residual (nT).
    sigma : float
        The model's noise sd (nT).
    keep : ndarray of bool (N,), optional
        Epochs to use (spikes left out).
    level : float
        The test's level.
    eff : float
        Effective share of independent epochs, ``(1 - rho) / (1 + rho)`` for a
        lag-1 autocorrelation rho of the direction-free residual: correlated
        noise makes a cell's mean vary more than ``sigma^2 / n``.

    Returns
    -------
    dict
        ``statistic`` (T), ``dof``, ``p_value``, ``verdict`` (``"structured"`` or
        ``"ok"``), ``structure_rms_nT`` (the rms of the cell means beyond what
        the noise gives), ``cells`` (K), ``cell_mean_nT`` and ``cell_n`` (72 each,
        NaN where empty), ``cell_z`` (cell mean over its noise sd).
    """
    keep = np.ones(len(r), bool) if keep is None else np.asarray(keep, bool)
    cells = cell_index(unit(u))
    n, m, _ = _cell_means(cells, r, keep)
    use = n >= MIN_CELL
    K = int(use.sum())
    out = {"cells": K, "cell_n": [int(v) for v in n],
           "cell_mean_nT": [float(v) if k else float("nan") for v, k in zip(m, n > 0,
                                                                             strict=True)]}
    if K < 2 or not (np.isfinite(sigma) and sigma > 0):
        out.update(statistic=float("nan"), dof=max(K - 1, 0), p_value=float("nan"),
                   verdict="not tested", structure_rms_nT=float("nan"),
                   cell_z=[float("nan")] * N_CELLS)
        return out
    mbar = np.sum(n[use] * m[use]) / np.sum(n[use])
    ss = float(np.sum(n[use] * (m[use] - mbar) ** 2))
    T = eff * ss / sigma**2
    dof = K - 1
    p = float(stats.chi2.sf(T, dof))
    excess = max(0.0, ss - dof * sigma**2 / eff) / float(np.sum(n[use]))
    z = np.where(n > 0, (m - mbar) * np.sqrt(eff * n) / sigma, np.nan)
    out.update(statistic=float(T), dof=int(dof), p_value=p, effective_share=float(eff),
               verdict="structured" if p < level else "ok",
               structure_rms_nT=float(np.sqrt(excess)), cell_z=[float(v) for v in z])
    return out


def _lag1(e):
    e = e - e.mean()
    d = float(np.dot(e, e))
    return float(np.dot(e[1:], e[:-1]) / d) if d > 0 else 0.0


def time_check(t, r, sigma, destructured, keep=None, level=ALPHA):
    """Correlation in time and drift of the residual.

    Parameters
    ----------
    t : ndarray (N,)
        Time (s), increasing.
    r : ndarray (N,)
        Residual (nT).
    sigma : float
        The model's noise sd (nT).
    destructured : ndarray (N,)
        The residual less its direction-cell mean.
    keep : ndarray of bool (N,), optional
    level : float

    Returns
    -------
    dict
        ``lag1`` and ``lag1_destructured`` (autocorrelations), ``lag1_z``,
        ``lag1_p``, ``correlation_verdict`` (``"correlated"`` or ``"ok"``, from
        the direction-free residual), ``sd_inflation`` (``sqrt((1 + rho) /
        (1 - rho))``: how much too narrow white-noise uncertainties are),
        ``drift_statistic``, ``drift_dof``, ``drift_p``, ``drift_verdict``
        (``"drift"`` or ``"ok"``), ``trend_nT_per_s`` and ``trend_total_nT``.
    """
    keep = np.ones(len(r), bool) if keep is None else np.asarray(keep, bool)
    tt, rr, ee = np.asarray(t, float)[keep], np.asarray(r, float)[keep], destructured[keep]
    N = len(rr)
    out = {"epochs": int(N)}
    if N < 3 * N_BLOCKS:
        out.update(lag1=float("nan"), lag1_destructured=float("nan"), lag1_z=float("nan"),
                   lag1_p=float("nan"), correlation_verdict="not tested",
                   sd_inflation=float("nan"), drift_statistic=float("nan"), drift_dof=0,
                   drift_p=float("nan"), drift_verdict="not tested",
                   trend_nT_per_s=float("nan"), trend_total_nT=float("nan"))
        return out
    rho, rho_e = _lag1(rr), _lag1(ee)
    z = rho_e * np.sqrt(N)
    p = float(stats.norm.sf(z))
    infl = float(np.sqrt((1 + rho_e) / (1 - rho_e))) if rho_e < 1 else float("inf")
    eff = max(1e-3, (1 - max(rho_e, 0.0)) / (1 + max(rho_e, 0.0)))
    blocks = np.array_split(np.arange(N), N_BLOCKS)
    nb = np.array([len(b) for b in blocks], float) * eff
    mb = np.array([ee[b].mean() for b in blocks])
    mbar = np.sum(nb * mb) / np.sum(nb)
    T = float(np.sum(nb * (mb - mbar) ** 2) / sigma**2) if sigma > 0 else float("nan")
    pd = float(stats.chi2.sf(T, N_BLOCKS - 1)) if np.isfinite(T) else float("nan")
    slope = float(np.polyfit(tt - tt.mean(), ee, 1)[0]) if np.ptp(tt) > 0 else 0.0
    out.update(lag1=rho, lag1_destructured=rho_e, lag1_z=float(z), lag1_p=p,
               correlation_verdict="correlated" if p < level else "ok", sd_inflation=infl,
               drift_statistic=T, drift_dof=N_BLOCKS - 1, drift_p=pd,
               drift_verdict="drift" if pd < level else "ok", trend_nT_per_s=slope,
               trend_total_nT=slope * float(np.ptp(tt)))
    return out


def temperature_check(temp, destructured, lag1, keep=None, level=ALPHA):
    """Dependence of the direction-free residual on temperature.

    Returns
    -------
    dict
        ``correlation``, ``slope_nT_per_degC``, ``range_degC``, ``p_value`` (a
        t test with the sample size reduced by the lag-1 correlation),
        ``verdict`` (``"depends"`` or ``"ok"``).
    """
    keep = np.ones(len(destructured), bool) if keep is None else np.asarray(keep, bool)
    T, e = np.asarray(temp, float)[keep], np.asarray(destructured, float)[keep]
    ok = np.isfinite(T)
    T, e = T[ok], e[ok]
    if len(T) < 10 or np.ptp(T) <= 0:
        return {"correlation": float("nan"), "slope_nT_per_degC": float("nan"),
                "range_degC": float(np.ptp(T)) if len(T) else float("nan"),
                "p_value": float("nan"), "verdict": "not tested"}
    c = float(np.corrcoef(T, e)[0, 1])
    rho = max(0.0, float(lag1)) if np.isfinite(lag1) else 0.0
    n_eff = max(3.0, len(T) * (1 - rho) / (1 + rho))
    tstat = c * np.sqrt((n_eff - 2) / max(1e-12, 1 - c * c))
    p = float(2 * stats.t.sf(abs(tstat), n_eff - 2))
    return {"correlation": c, "slope_nT_per_degC": float(np.polyfit(T, e, 1)[0]),
            "range_degC": float(np.ptp(T)), "p_value": p,
            "verdict": "depends" if p < level else "ok"}


def spike_test(e, alpha=ALPHA):
    """Epochs whose direction-free residual is improbable for any epoch of the recording.

    Parameters
    ----------
    e : ndarray (N, S)
        Residuals less their direction-cell means (nT).
    alpha : float
        Family-wise level over all ``N * S`` values (Bonferroni).

    Returns
    -------
    dict
        ``threshold_z`` (z*), ``scale_nT`` (robust sd per sensor),
        ``spike_epochs`` (count), ``fraction``, ``epochs`` (the first 50 indices),
        ``mask`` (ndarray of bool (N,), not for JSON).
    """
    e = np.atleast_2d(np.asarray(e, float).T).T
    N, S = e.shape
    med = np.median(e, axis=0)
    scale = 1.4826 * np.median(np.abs(e - med), axis=0)
    scale = np.where(scale > 0, scale, np.std(e, axis=0) + 1e-12)
    zstar = float(stats.norm.isf(alpha / (2.0 * N * S)))
    mask = np.any(np.abs(e - med) > zstar * scale, axis=1)
    idx = np.flatnonzero(mask)
    return {"threshold_z": zstar, "family_alpha": alpha,
            "scale_nT": [float(v) for v in scale], "spike_epochs": int(mask.sum()),
            "fraction": float(mask.mean()) if N else 0.0, "epochs": [int(i) for i in idx[:50]],
            "mask": mask}


def _isolation(e):
    """Each epoch's departure from the mean of its two neighbours in time (N, S)."""
    p = np.concatenate([e[1:2], e, e[-2:-1]], axis=0) if len(e) > 2 else np.vstack([e, e, e])
    return e - 0.5 * (p[:-2] + p[2:])[: len(e)]


def model_checks(t, x, offsets, matrices, F, noise, names, temperature=None, alpha=ALPHA):
    """Every check of a calibration against its recording.

    Parameters
    ----------
    t : ndarray (N,)
    x : ndarray (N, S, 3)
        Raw readings (nT).
    offsets, matrices : ndarray (S, 3), (S, 3, 3)
        The calibration (point estimate).
    F : ndarray (N,)
        The total field the calibration used per epoch.
    noise : ndarray (S,)
        The model's noise sd per sensor (nT).
    names : list of str
    temperature : ndarray (N,), optional
    alpha : float
        Family-wise level.

    Returns
    -------
    dict
        ``alpha``, ``level`` (per test), ``spikes`` (:func:`spike_test`, no
        mask), ``misfit`` (bool), ``sensors`` {name: {``direction``, ``time``,
        ``temperature``, ``noise_nT``, ``residual_rms_nT``}}.
    """
    x = np.asarray(x, float)
    N, S = x.shape[:2]
    F = np.broadcast_to(np.asarray(F, float), (N,))
    b = np.einsum("sij,nsj->nsi", matrices, x - offsets[None])
    r = np.linalg.norm(b, axis=2) - F[:, None]
    n_tests = S * (3 + (temperature is not None))
    level = alpha / n_tests
    cells = [cell_index(unit(b[:, i])) for i in range(S)]
    # direction-free residual, robust: cell medians first (spikes do not move them)
    e = np.empty_like(r)
    for i in range(S):
        med = np.zeros(N_CELLS)
        for c in np.unique(cells[i]):
            med[c] = np.median(r[cells[i] == c, i])
        e[:, i] = r[:, i] - med[cells[i]]
    # a spike is beyond the threshold both in level and against its two neighbours: an
    # isolated departure, where a slow (correlated) wander is not
    spikes = spike_test(e, alpha)
    iso = spike_test(_isolation(e), alpha)
    mask = spikes.pop("mask") & iso.pop("mask")
    spikes.update(spike_epochs=int(mask.sum()), fraction=float(mask.mean()),
                  epochs=[int(k) for k in np.flatnonzero(mask)[:50]],
                  isolation_scale_nT=iso["scale_nT"])
    keep = ~mask
    out = {"alpha": alpha, "level": level, "tests": n_tests, "epochs": int(N), "spikes": spikes,
           "sensors": {}}
    misfit = False
    for i, s in enumerate(names):
        sig = float(noise[i]) if np.isfinite(noise[i]) else float(np.std(r[keep, i]))
        _, _, mc = _cell_means(cells[i], r[:, i], keep)
        ei = r[:, i] - mc
        tc = time_check(t, r[:, i], sig, ei, keep, level)
        rho = max(0.0, tc.get("lag1_destructured", 0.0)) if np.isfinite(
            tc.get("lag1_destructured", np.nan)) else 0.0
        d = direction_check(b[:, i], r[:, i], sig, keep, level, eff=(1 - rho) / (1 + rho))
        one = {"noise_nT": sig, "residual_rms_nT": float(np.sqrt(np.mean(r[keep, i] ** 2))),
               "direction": d, "time": tc}
        if temperature is not None:
            one["temperature"] = temperature_check(temperature, ei,
                                                   tc.get("lag1_destructured", 0.0), keep, level)
        misfit |= (d["verdict"] == "structured" or tc["drift_verdict"] == "drift"
                   or one.get("temperature", {}).get("verdict") == "depends")
        out["sensors"][s] = one
    out["misfit"] = bool(misfit)
    return out


def _p(p):
    return "p < 1e-16" if p < 1e-16 else f"p = {p:.2g}"


def check_warnings(checks):
    """``misfit`` and ``spikes`` warnings (plain words) from :func:`model_checks`."""
    warns = []
    sp = checks["spikes"]
    for s, c in checks["sensors"].items():
        parts = []
        d, tc, tp = c["direction"], c["time"], c.get("temperature", {})
        if d["verdict"] == "structured":
            parts.append(f"over field direction (chi2 {d['statistic']:.4g} on {d['dof']} dof, "
                         f"{_p(d['p_value'])}; structure rms {d['structure_rms_nT']:.3g} nT "
                         f"against noise {c['noise_nT']:.3g} nT)")
        if tc.get("drift_verdict") == "drift":
            parts.append(f"over time (drift chi2 {tc['drift_statistic']:.4g} on "
                         f"{tc['drift_dof']} dof, {_p(tc['drift_p'])}; trend "
                         f"{tc['trend_total_nT']:+.3g} nT over the recording)")
        if tp.get("verdict") == "depends":
            parts.append(f"with temperature ({tp['slope_nT_per_degC']:+.3g} nT/degC, "
                         f"r = {tp['correlation']:+.2f}, {_p(tp['p_value'])})")
        if parts:
            warns.append(
                f"misfit: sensor {s}: the calibrated residual is structured beyond noise "
                + "; ".join(parts) + f". Lag-1 autocorrelation {tc['lag1']:.2f}"
                f" ({tc['lag1_destructured']:.2f} once the direction structure is removed). "
                f"This is not spikes (the spike test calls {sp['spike_epochs']} of "
                f"{checks['epochs']} epochs spikes): the model leaves something out (nonlinearity, "
                "temperature, timing, a field that is not uniform), and its uncertainties, "
                f"which assume white noise, are too narrow (by about {tc['sd_inflation']:.2g}x "
                "from the correlation alone, more where the structure biases the fit)")
        elif tc.get("correlation_verdict") == "correlated":
            warns.append(
                f"correlated: sensor {s}: the residual's lag-1 autocorrelation is "
                f"{tc['lag1_destructured']:.2f} ({_p(tc['lag1_p'])}); the uncertainties, which "
                f"assume white noise, are about {tc['sd_inflation']:.2g}x too narrow")
    return warns

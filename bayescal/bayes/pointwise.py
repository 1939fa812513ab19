"""Pointwise (per-epoch) log likelihoods of a posterior's draws, for PSIS-LOO.

``posterior.nc`` stores them (group ``log_likelihood``) so that a user can run
``arviz.loo`` on a calibration; :func:`pointwise_loo` is bayescal's own PSIS-LOO
of the same numbers (``diagnostics["loo"]`` of ``calibration.json``).

- **Arrays** (:func:`array_loglik`): the density of an epoch's ``3 S`` readings
  under the array model of :mod:`bayescal.bayes.exact` (method.md section 7):
  ``b_ik = M_i (x_ik - O_i) ~ N(B_k, s_i^2 I)`` with ``|B_k| = F_k`` and a
  uniform direction, integrated over the direction::

      log p(x_k) = sum_i log det M_i - (3 S / 2) log 2 pi - 3 sum_i log s_i
                   - 1/2 sum_i w_i |b_ik - bbar_k|^2 - W r_k^2 / 2 - log(2 W F_k^2)

  (``w_i = 1 / s_i^2``, ``W = sum w_i``, ``bbar_k`` the noise-weighted mean,
  ``r_k = (|bbar_k|^2 - F_k^2) / 2 F_k``): exactly the per-epoch terms whose
  sum :meth:`ExactModel.log_likelihood <bayescal.bayes.exact.ExactModel.log_likelihood>`
  computes from moments, with its constants, so that it is a density of the
  readings in nT. The robust likelihood's weights (spikes) are not applied:
  a down-weighted epoch shows as a poorly predicted one (a high Pareto k).
- **One sensor** (:func:`sensor_loglik`): the chosen model's own pointwise
  density (:meth:`SensorModel.loglik_pointwise
  <bayescal.bayes.sensor_model.SensorModel.loglik_pointwise>`, the one its
  PSIS-LOO model selection uses), of the raw normal displacement of each
  reading (one number per epoch; with AR(1) residuals, given the epoch before).

The stored size is bounded (:data:`MAX_VALUES` draws x epochs): with more, an
evenly spaced subset of the epochs is kept (every draw is kept, so the
``log_likelihood`` group matches the ``posterior`` group) and the result says so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bayescal.bayes.exact import radial_precision, raw_precisions

__all__ = ["MAX_VALUES", "Pointwise", "array_loglik", "epoch_subset", "pointwise_loo",
           "sensor_loglik"]

#: At most this many draws x epochs are stored (float32: 8 MB).
MAX_VALUES = 2_000_000
_BLOCK = 2_000_000   # draws x epochs x sensors per block of the computation


@dataclass
class Pointwise:
    """Per-epoch log likelihoods of the draws, and the epochs they are of.

    Attributes
    ----------
    loglik : ndarray (D, n)
        Log density of each stored epoch's datum under each draw.
    epochs : ndarray of int (n,)
        Indices of the stored epochs in the recording.
    n_epochs : int
        Epochs in the recording (N).
    datum : str
        What the density is of (one line, for the file's attributes).
    datum_dims : int
        Dimensions of one epoch's datum (3 S readings, or 1 displacement): a
        change of units by a factor g adds ``-datum_dims log g`` per epoch.
    """

    loglik: np.ndarray
    epochs: np.ndarray
    n_epochs: int
    datum: str
    datum_dims: int

    @property
    def thinned(self):
        """True when only a subset of the epochs is stored."""
        return len(self.epochs) < self.n_epochs


def epoch_subset(n_epochs, n_draws, max_values=MAX_VALUES):
    """Indices of the epochs to store: all, or an evenly spaced subset within ``max_values``."""
    keep = max(1, min(n_epochs, max_values // max(1, n_draws)))
    if keep >= n_epochs:
        return np.arange(n_epochs)
    return np.unique(np.linspace(0, n_epochs - 1, keep).round().astype(int))


def array_loglik(x, F, offsets, matrices, noise, field=None, noise_frame="calibrated",
                 directions=None):
    """Per-epoch log density of the readings under the array model, per draw.

    Parameters
    ----------
    x : ndarray (n, S, 3)
        Raw readings (nT) of the epochs.
    F : ndarray (n,)
        Total field per epoch (``F_ref`` or the site value); ignored when ``field`` is given.
    offsets : ndarray (D, S, 3)
    matrices : ndarray (D, S, 3, 3)
    noise : ndarray (D, S)
        Noise sd per sensor (nT).
    field : ndarray (D,), optional
        Each draw's total field, when it is a parameter.
    noise_frame : {"calibrated", "raw"}
        The posterior's noise model (``diagnostics["noise_frame"]``): isotropic in the
        calibrated frame, or per raw axis (:class:`bayescal.bayes.exact.ExactModel`).
    directions : ndarray (3, 3), optional
        With raw-axis noise, the recording's field directions' scatter
        (:func:`bayescal.bayes.exact.direction_scatter`) that weights the radial
        residual's variance.

    Returns
    -------
    ndarray (D, n)
    """
    x = np.asarray(x, float)
    n, S, _ = x.shape
    off, M = np.asarray(offsets, float), np.asarray(matrices, float)
    sig = np.asarray(noise, float)
    D = len(off)
    _, logdet = np.linalg.slogdet(M)
    const = (logdet.sum(axis=1) - 1.5 * S * np.log(2 * np.pi) - 3.0 * np.log(sig).sum(axis=1)
             - np.log(2.0))                                      # (D,)
    raw = noise_frame == "raw"
    if raw:   # the model's precisions (D, S, 3, 3), 1/nT^2, and radial weight
        P = raw_precisions(M, sig)
        Ptot = P.sum(axis=1)
        wr = radial_precision(Ptot, np.eye(3) / 3.0 if directions is None
                              else np.asarray(directions, float))
        const += 0.5 * np.log(wr) - 0.5 * np.linalg.slogdet(Ptot)[1]
    else:
        w = 1.0 / sig**2                                         # (D, S)
        wr = w.sum(axis=1)
        const -= np.log(wr)
    out = np.empty((D, n))
    step = max(1, _BLOCK // max(1, n * S))
    xt = np.ascontiguousarray(x.transpose(1, 0, 2))              # (S, n, 3)
    for a in range(0, D, step):
        sl = slice(a, min(D, a + step))
        Md = M[sl]
        b = xt[None] @ Md.transpose(0, 1, 3, 2) - np.einsum("dsab,dsb->dsa", Md,
                                                           off[sl])[:, :, None, :]
        if raw:
            pb = np.einsum("dsab,dsnb->dna", P[sl], b)
            bbar = np.linalg.solve(Ptot[sl, None], pb[..., None])[..., 0]
            dv = b - bbar[:, None]
            dev = np.einsum("dsna,dsab,dsnb->dn", dv, P[sl], dv)
        else:
            bbar = np.einsum("ds,dsna->dna", w[sl], b) / wr[sl, None, None]
            dev = np.einsum("ds,dsn->dn", w[sl], np.sum((b - bbar[:, None]) ** 2, axis=3))
        Fk = (np.broadcast_to(np.asarray(F, float), (n,))[None] if field is None
              else np.asarray(field, float)[sl, None])
        r = (np.sum(bbar**2, axis=2) - Fk**2) / (2.0 * Fk)
        out[sl] = (const[sl, None] - 0.5 * dev - 0.5 * wr[sl, None] * r**2
                   - 2.0 * np.log(Fk))
    return out


def sensor_loglik(model, draws, epochs=None):
    """Per-epoch log density of one sensor's model (:class:`SensorModel`), per draw.

    Computed on every epoch (an AR(1) density needs the epoch before) in blocks
    of draws, and only ``epochs`` kept.

    Returns
    -------
    ndarray (D, n)
    """
    th = np.atleast_2d(draws)
    N = model.data.n
    idx = np.arange(N) if epochs is None else np.asarray(epochs, int)
    out = np.empty((len(th), len(idx)))
    step = max(1, _BLOCK // max(1, N))
    for a in range(0, len(th), step):
        out[a:a + step] = model.loglik_pointwise(th[a:a + step])[:, idx]
    return out


def pointwise_loo(pw):
    """PSIS-LOO (bayescal's own) of stored pointwise log likelihoods (JSON-ready).

    Parameters
    ----------
    pw : Pointwise

    Returns
    -------
    dict
        ``elpd`` (sum over the stored epochs, the number ``arviz.loo`` gives on
        ``posterior.nc``), ``se``, ``p_loo``, ``epochs_stored``, ``epochs``
        (N), ``elpd_per_epoch``, ``elpd_all_epochs`` (scaled to N when thinned),
        ``khat_above_0.7`` (share of epochs), ``datum``.
    """
    from scipy import special

    from bayescal.bayes.selection import psis_loo

    ll = np.asarray(pw.loglik, float)
    good = np.all(np.isfinite(ll), axis=0)
    if not good.any():
        return {"elpd": None, "reason": "no finite pointwise log likelihood"}
    ll = ll[:, good]
    elpd_i, k = psis_loo(ll)
    n = len(elpd_i)
    lpd = special.logsumexp(ll, axis=0) - np.log(len(ll))
    out = {"elpd": float(np.sum(elpd_i)),
           "se": float(np.sqrt(n * np.var(elpd_i))) if n > 1 else 0.0,
           "p_loo": float(np.sum(lpd - elpd_i)), "epochs_stored": int(n),
           "epochs": int(pw.n_epochs), "elpd_per_epoch": float(np.mean(elpd_i)),
           "elpd_all_epochs": float(np.mean(elpd_i) * pw.n_epochs),
           "khat_above_0.7": float(np.mean(np.asarray(k) > 0.7)), "datum": pw.datum}
    if not good.all():
        out["epochs_not_finite"] = int((~good).sum())
    return out

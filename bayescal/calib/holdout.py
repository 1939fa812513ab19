"""Held-out validation: calibrate on part of a recording, predict the rest.

The recording is cut into :data:`N_BLOCKS` consecutive blocks of epochs; the
even blocks train, the odd ones are held out (interleaved blocks, not
alternate rows, so that neighbouring, correlated epochs do not sit on both
sides). The fast least-squares calibration (:func:`calibrate_ls`, robust loss)
of the training blocks predicts each held-out epoch's total field
``|M (x - O)|``; the 90 % predictive band is ``F +- z sd`` with ``sd`` the
training residual's sd combined with the calibration's own uncertainty at that
epoch (from the posterior draws of the full calibration, scaled up by
``sqrt(N / N_train)`` to the training set's size; left out without draws).

An honest model puts 85-95 % of held-out epochs inside the band, and the
held-out residual is close to the in-sample one; a held-out residual well
above the in-sample one means the calibration fits what it saw but does not
generalise (overfitting, or attitudes of the held-out blocks never trained on).
Pure functions of arrays.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from bayescal.calib.twostage import calibrate_ls

__all__ = ["MIN_EPOCHS", "N_BLOCKS", "block_split", "holdout", "holdout_warnings"]

N_BLOCKS = 10      #: consecutive blocks; even ones train, odd ones are held out
MIN_EPOCHS = 200   #: fewer epochs than this: no held-out validation


def block_split(n, n_blocks=N_BLOCKS):
    """Boolean masks (train, test) of interleaved consecutive blocks of ``n`` epochs."""
    block = np.minimum((np.arange(n) * n_blocks) // max(n, 1), n_blocks - 1)
    train = block % 2 == 0
    return train, ~train


def holdout(x, F, ref_index, names, level=0.9, draws=None, n_blocks=N_BLOCKS, max_draws=100,
            max_epochs=3000, seed=0, determined=True):
    """Held-out residual and predictive-band coverage of the total field.

    Parameters
    ----------
    x : ndarray (N, S, 3)
        Raw readings (nT).
    F : ndarray (N,)
        The total field per epoch (``F_ref``, or the calibration's site field).
    ref_index : int
    names : list of str
    level : float
        The predictive band's probability.
    draws : tuple of ndarray, optional
        ``(offsets (D, S, 3), matrices (D, S, 3, 3)[, field (D,) or None])``
        posterior draws of the full calibration: the calibration's uncertainty
        per epoch (each draw's total field, when sampled, is the one its
        matrices are scaled to).
    n_blocks, max_draws, max_epochs, seed :
        Blocks; the draws and held-out epochs used for the calibration's
        uncertainty (a fixed, seeded subsample, so the cost is bounded).
    determined : bool
        False when the attitudes do not determine a least-squares calibration
        (poor coverage): the result says so, as its numbers are then those of
        an ill-posed fit (a planar turn is fitted, and predicted in its own
        plane, far better than the calibration knows the sensor).

    Returns
    -------
    dict or None
        None for fewer than :data:`MIN_EPOCHS` epochs. Else ``blocks``,
        ``train_epochs``, ``test_epochs``, ``level``, and per sensor
        ``in_sample_rms_nT`` (training fit on training epochs),
        ``held_out_rms_nT``, ``ratio``, ``band_coverage`` (share of held-out
        epochs inside the band), ``band_halfwidth_nT`` (mean) and
        ``verdict`` (``"honest"``, ``"too narrow"`` or ``"too wide"``); and the
        pooled ``band_coverage``.
    """
    x = np.asarray(x, float)
    N = x.shape[0]
    if N < MIN_EPOCHS:
        return None
    F = np.broadcast_to(np.asarray(F, float), (N,))
    train, test = block_split(N, n_blocks)
    ls = calibrate_ls(x[train], F[train], ref_index, names, loss="soft_l1")

    def resid(mask, off, mats):
        b = np.einsum("sij,nsj->nsi", mats, x[mask] - off[None])
        return np.linalg.norm(b, axis=2) - F[mask][:, None]

    r_tr, r_te = resid(train, ls.offsets, ls.matrices), resid(test, ls.offsets, ls.matrices)
    sd_tr = np.std(r_tr, axis=0, ddof=1)
    var_cal = np.zeros(r_te.shape)
    if draws is not None:
        O, M = (np.asarray(a, float) for a in draws[:2])
        Fd = None if len(draws) < 3 or draws[2] is None else np.asarray(draws[2], float)
        rng = np.random.default_rng(seed)
        di = rng.choice(len(O), size=min(max_draws, len(O)), replace=False)
        ti = np.flatnonzero(test)
        # the held-out epochs' calibration variance, on a subsample, assigned per epoch
        sub = np.linspace(0, len(ti) - 1, min(max_epochs, len(ti))).astype(int)
        xs = x[ti[sub]]
        B = np.einsum("dsij,dnsj->dnsi", M[di], xs[None] - O[di][:, None])
        mag = np.linalg.norm(B, axis=3)
        if Fd is not None:  # each draw's residual against its own field (they scale together)
            mag = mag - Fd[di][:, None, None]
        v = np.var(mag, axis=0, ddof=1) * (N / train.sum())
        nearest = np.minimum(np.searchsorted(sub, np.arange(len(ti))), len(sub) - 1)
        var_cal = v[nearest]
    z = stats.norm.isf((1.0 - level) / 2.0)
    half = z * np.sqrt(sd_tr[None] ** 2 + var_cal)
    inside = np.abs(r_te) <= half
    out = {"blocks": int(n_blocks), "train_epochs": int(train.sum()),
           "test_epochs": int(test.sum()), "level": level,
           "uncertainty": "noise + calibration draws" if draws is not None else "noise only",
           "determined": bool(determined), "sensors": {}}
    for i, s in enumerate(names):
        cov = float(inside[:, i].mean())
        rin = float(np.sqrt(np.mean(r_tr[:, i] ** 2)))
        rout = float(np.sqrt(np.mean(r_te[:, i] ** 2)))
        verdict = ("honest" if level - 0.05 <= cov <= level + 0.05 else
                   "too narrow" if cov < level - 0.05 else "too wide")
        out["sensors"][s] = {"in_sample_rms_nT": rin, "held_out_rms_nT": rout,
                             "ratio": rout / rin if rin > 0 else float("nan"),
                             "band_coverage": cov,
                             "band_halfwidth_nT": float(np.mean(half[:, i])), "verdict": verdict}
    out["band_coverage"] = float(inside.mean())
    return out


def holdout_warnings(h):
    """Warnings (plain words) from :func:`holdout`: a band that is not honest, or overfitting."""
    if not h:
        return []
    warns = []
    for s, v in h["sensors"].items():
        lv = 100 * h["level"]
        if v["verdict"] != "honest" or v["ratio"] > 1.5:
            warns.append(
                f"holdout: sensor {s}: calibrated on {h['train_epochs']} epochs (interleaved "
                f"blocks), the {h['test_epochs']} held-out ones have a residual of "
                f"{v['held_out_rms_nT']:.3g} nT (in sample {v['in_sample_rms_nT']:.3g} nT) and "
                f"{100 * v['band_coverage']:.1f} % of them lie inside the {lv:.0f} % predictive "
                f"band of |B| ({v['verdict']}; {lv - 5:.0f}-{lv + 5:.0f} % when honest)"
                + ("" if h.get("determined", True) else
                   "; the attitudes do not determine the least-squares fit of half the "
                   "recording, so these are the numbers of an ill-posed fit"))
    return warns

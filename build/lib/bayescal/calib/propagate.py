"""Propagation: posterior draws pushed through every epoch of a recording.

Each posterior draw is one complete calibration of the array. Applied to an
epoch, the draws give a distribution of each tensor element: the calibration
part of its uncertainty, the same error at every epoch of a survey. The
sensors' noise adds a separate, per-epoch part. Both are reported apart, and
the credible band combines them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from bayescal.calib.tensor import TENSOR_COLUMNS, six_elements, tensor_columns, tensor_operator

__all__ = ["TensorBands", "propagate"]


@dataclass
class TensorBands:
    """The tensor of a recording with its uncertainty.

    Attributes
    ----------
    fields : ndarray (N, S, 3)
        Calibrated fields (posterior-mean calibration), nT.
    tensor : ndarray (N, 3, 3)
        Tensor of those fields, nT/m.
    lo, hi : ndarray (N, 6)
        Credible band of each element of :data:`TENSOR_COLUMNS` at ``level``:
        calibration draws and noise together.
    cal_sd : ndarray (N, 6) or None
        Calibration part (sd over draws); None without draws.
    noise_sd : ndarray (6,)
        Noise part (sd per epoch from the sensors' noise).
    level : float
    draws : int
        Number of posterior draws used (0 without a posterior).
    method : str
        The tensor operator's method (``cross`` or ``lsq``).
    """

    fields: np.ndarray
    tensor: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    cal_sd: np.ndarray | None
    noise_sd: np.ndarray
    level: float
    draws: int
    method: str

    def columns(self):
        """Columns ``G_xx``, ``G_xx_lo``, ``G_xx_hi``, ``G_xx_cal_sd``, ``G_xx_noise_sd``, ..."""
        out = {}
        g = tensor_columns(self.tensor)
        for j, c in enumerate(TENSOR_COLUMNS):
            out[c] = g[c]
            out[f"{c}_lo"] = self.lo[:, j]
            out[f"{c}_hi"] = self.hi[:, j]
            if self.cal_sd is not None:
                out[f"{c}_cal_sd"] = self.cal_sd[:, j]
            out[f"{c}_noise_sd"] = np.full(len(self.lo), self.noise_sd[j])
        return out


def propagate(cal, readings, draws=None, level=90.0, n_draws=400, seed=0, chunk=2000):
    """Calibrated fields and tensor bands of raw readings.

    Parameters
    ----------
    cal : Calibration
        Point calibration (posterior mean) and sensor positions.
    readings : ndarray (N, S, 3)
        Raw readings in the calibration's sensor order.
    draws : Draws or None
        Posterior draws (``offset_nT``, ``matrix``, ``noise_nT``); None for a
        least-squares calibration, whose band is then the noise part alone.
    level : float
        Credible level in percent.
    n_draws : int
        At most this many posterior draws are used (chosen with ``seed``).
    seed : int
        Seeds the choice of draws and the noise samples of the band.

    Returns
    -------
    TensorBands
    """
    x = np.asarray(readings, float)
    op = tensor_operator(cal.positions)
    fields = cal.correct(x)
    tensor = op(fields)
    T = op.matrix                                     # (5, 3S)
    rng = np.random.default_rng(seed)
    q = (1.0 - level / 100.0) / 2.0
    noise = cal.noise
    if draws is not None and draws.has("noise_nT"):
        noise = draws["noise_nT"].mean(axis=0)
    noise_sd = op.noise_sd(noise)
    N = len(x)
    if draws is None or not draws.sampled:
        z = stats.norm.ppf(1.0 - q)
        g6 = np.stack(list(tensor_columns(tensor).values()), axis=1)
        return TensorBands(fields, tensor, g6 - z * noise_sd, g6 + z * noise_sd, None,
                           noise_sd, level, 0, op.method)
    idx = draws.subsample(n_draws, seed)
    O = draws["offset_nT"][idx]
    M = draws["matrix"][idx]
    D = len(idx)
    # noise of the tensor: T e with e ~ N(0, s_i^2 I) per sensor
    cov5 = (T * np.repeat(noise**2, 3)[None]) @ T.T
    L5 = np.linalg.cholesky(cov5 + 1e-30 * np.eye(5))
    lo = np.empty((N, 6))
    hi = np.empty((N, 6))
    cal_sd = np.empty((N, 6))
    for s0 in range(0, N, chunk):
        xs = x[s0:s0 + chunk]
        b = np.einsum("dsab,dnsb->dnsa", M, xs[None] - O[:, None])
        g5 = b.reshape(D, len(xs), -1) @ T.T           # (D, n, 5)
        g6 = six_elements(g5)
        cal_sd[s0:s0 + chunk] = g6.std(axis=0, ddof=1)
        e5 = rng.standard_normal(g5.shape) @ L5.T
        tot = six_elements(g5 + e5)
        lo[s0:s0 + chunk] = np.quantile(tot, q, axis=0)
        hi[s0:s0 + chunk] = np.quantile(tot, 1.0 - q, axis=0)
    return TensorBands(fields, tensor, lo, hi, cal_sd, noise_sd, level, D, op.method)

"""The calibration result: per-sensor offsets and correction matrices with summaries.

A :class:`Calibration` holds, per sensor, the offset O_i and the correction
matrix M_i (``B = M_i (x - O_i)``, in the reference sensor's frame) as point
estimates, and for each reported quantity its mean, sd and 90 % HDI (sd and
HDI are ``None`` for ``--method ls``). Its file is :mod:`bayescal.io.calibfile`;
posterior draws live beside it in ``posterior.nc`` (:mod:`bayescal.io.posterior`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bayescal.calib.geometry import rotation_vector_deg, scale_nonorth, split_rotation_upper

__all__ = ["QUANTITIES", "Calibration", "derived_quantities", "draw_summary", "point_summary"]

QUANTITIES = ("offset_nT", "matrix", "scale", "nonorthogonality_deg", "misalignment_deg",
              "noise_nT")


def derived_quantities(matrices):
    """Scale, non-orthogonality (deg) and misalignment (deg) of correction matrices.

    Parameters
    ----------
    matrices : ndarray, shape (..., S, 3, 3)

    Returns
    -------
    dict
        ``scale`` (..., S, 3), ``nonorthogonality_deg`` (..., S, 3) as psi,
        theta, phi, and ``misalignment_deg`` (..., S, 3), the rotation vector of R_i.
    """
    R, U = split_rotation_upper(matrices)
    k, ang = scale_nonorth(U)
    return {"scale": k, "nonorthogonality_deg": ang, "misalignment_deg": rotation_vector_deg(R)}


def draw_summary(draws, prob=0.9):
    """``mean``, ``sd`` and ``hdi90`` of draws (D, ...) over the first axis (ArviZ's HDI)."""
    from arviz_stats.base.array import array_stats

    a = np.asarray(draws, float)
    hdi = np.asarray(array_stats.hdi(np.moveaxis(a, 0, -1), prob=prob, axis=-1))
    return {"mean": a.mean(axis=0), "sd": a.std(axis=0, ddof=1), "hdi90": hdi}


def point_summary(value):
    """A summary with a mean only (``sd`` and ``hdi90`` null), as ``--method ls`` gives."""
    return {"mean": np.asarray(value, float), "sd": None, "hdi90": None}


@dataclass
class Calibration:
    """A calibration of an array.

    Attributes
    ----------
    array : str
    reference : str
    names : list of str
    positions : ndarray, shape (S, 3)
        Sensor positions (m), needed for the tensor.
    offsets : ndarray, shape (S, 3)
        Point estimate (posterior mean) of each O_i, nT.
    matrices : ndarray, shape (S, 3, 3)
        Point estimate of each M_i.
    field_total : dict
        Summary of the site's total field (``mean``, ``sd``, ``hdi90``).
    sensors : dict of str to dict
        Per sensor, a summary dict per quantity of :data:`QUANTITIES`.
    residuals : dict
    diagnostics : dict
    warnings : list of str
    path : str or None
    """

    array: str
    reference: str
    names: list
    positions: np.ndarray
    offsets: np.ndarray
    matrices: np.ndarray
    field_total: dict
    sensors: dict
    residuals: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    path: str | None = None
    extra: dict = field(default_factory=dict)

    @property
    def method(self):
        """``"bayes"`` or ``"ls"`` (or ``"truth"`` for a simulator's truth)."""
        return self.diagnostics.get("method", "ls")

    @property
    def run_id(self):
        """The id of the calibrate run that made it (``extra["run_id"]``), or None."""
        v = self.extra.get("run_id")
        return None if v is None else str(v)

    @property
    def converged(self):
        """False only when a posterior was sampled and did not converge."""
        return bool(self.diagnostics.get("converged", True))

    @property
    def noise(self):
        """Point estimate of each sensor's noise sd (nT), shape (S,); NaN if unknown."""
        out = []
        for s in self.names:
            m = self.sensors[s].get("noise_nT", {}).get("mean")
            out.append(np.nan if m is None else float(m))
        return np.array(out)

    def correct(self, readings):
        """Calibrated fields ``M_i (x - O_i)`` of raw readings (N, S, 3)."""
        x = np.asarray(readings, float) - self.offsets[None]
        return np.einsum("sij,nsj->nsi", self.matrices, x)

    @classmethod
    def from_draws(cls, array, reference, names, positions, values, field_known=None, **kw):
        """A calibration summarising posterior draws.

        Parameters
        ----------
        array, reference : str
        names : list of str
        positions : ndarray (S, 3)
        values : dict of str to ndarray
            Draws (D, ...) of at least ``offset_nT``, ``matrix``, ``noise_nT``,
            ``field_total_nT`` and the :func:`derived_quantities`.
        field_known : float, optional
            The total field when it was known per epoch (``F_ref``): its summary
            is then that mean with no sd.
        **kw
            Further :class:`Calibration` fields.
        """
        sensors = {s: {q: draw_summary(values[q][:, i]) for q in QUANTITIES}
                   for i, s in enumerate(names)}
        ftot = (draw_summary(values["field_total_nT"]) if field_known is None
                else {"mean": float(field_known), "sd": None, "hdi90": None})
        return cls(array=array, reference=reference, names=list(names),
                   positions=np.asarray(positions, float),
                   offsets=values["offset_nT"].mean(axis=0),
                   matrices=values["matrix"].mean(axis=0), field_total=ftot, sensors=sensors, **kw)

    @classmethod
    def from_point(cls, array, reference, names, positions, offsets, matrices, field_total,
                   noise=None, **kw):
        """A calibration from point estimates only (sd and HDI null)."""
        offsets = np.asarray(offsets, float)
        matrices = np.asarray(matrices, float)
        der = derived_quantities(matrices)
        sensors = {}
        for i, s in enumerate(names):
            q = {"offset_nT": point_summary(offsets[i]), "matrix": point_summary(matrices[i])}
            for key, v in der.items():
                q[key] = point_summary(v[i])
            q["noise_nT"] = point_summary(np.nan if noise is None else noise[i])
            sensors[s] = q
        return cls(array=array, reference=reference, names=list(names),
                   positions=np.asarray(positions, float), offsets=offsets, matrices=matrices,
                   field_total=point_summary(field_total), sensors=sensors, **kw)

"""The point calibration a Bayesian run reports: the posterior mean, unless it is off the ridge.

A calibration file's ``offsets`` and ``matrices`` are what ``apply`` and every
export use. The posterior mean is the right point where the posterior is
about Gaussian. Where the data leave a combination undetermined, the
posterior is a curved ridge: on a turn about one axis, say, the out-of-plane
offset ranges over the prior's width, and the in-plane parameters follow it
along a curve that keeps every draw's total field right. The mean of a
curve is not on it. Its calibrated total field can then be several times
worse than any draw's (seen on a one-sensor turn about z: 536 nT at the mean
against about 171 nT per draw).

:func:`ridge_point` checks that every time. When the mean's total-field
residual is more than ``tol`` times a typical draw's for some sensor, the
point calibration becomes the draw of highest posterior density. That draw
is on the ridge. The summaries and intervals stay the posterior's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PointChoice", "choose_point", "point_warning", "ridge_point"]

#: The mean's residual may exceed a typical (median) draw's by this factor. On the ridge the
#: mean's residual is below a draw's (a draw adds its own spread); 1.1 kept a planar array's
#: mean a few per cent off the ridge (held-out field 1.04-1.12 against 1.00 for the truth).
TOL = 1.02


@dataclass
class PointChoice:
    """Which point calibration to report.

    Attributes
    ----------
    index : int or None
        The draw to report (None: the posterior mean).
    mean_rms_nT : ndarray (S,)
        Each sensor's total-field residual at the posterior mean.
    draw_rms_nT : ndarray (S,)
        Each sensor's median over draws of its residual.
    worst : int
        The sensor where the mean is worst against the draws.
    """

    index: int | None
    mean_rms_nT: np.ndarray
    draw_rms_nT: np.ndarray
    worst: int

    def as_dict(self, names, chosen_rms=None, field=None, offsets=None, matrices=None):
        """The choice for ``calibration.json`` diagnostics (``point_estimate``).

        For a draw, its ``offset_nT`` and ``matrix`` per sensor (given as ``offsets``
        (S, 3) and ``matrices`` (S, 3, 3)): the calibration file's sensor means are
        the posterior's, and its reader takes the point from here.
        """
        out = {"kind": "posterior mean" if self.index is None else "highest-density draw",
               "tolerance": TOL,
               "mean_tmi_rms_nT": dict(zip(names, map(float, self.mean_rms_nT), strict=True)),
               "median_draw_tmi_rms_nT": dict(zip(names, map(float, self.draw_rms_nT),
                                                   strict=True))}
        if self.index is not None:
            out["draw"] = int(self.index)
            if chosen_rms is not None:
                out["chosen_tmi_rms_nT"] = dict(zip(names, map(float, chosen_rms), strict=True))
            if field is not None:
                out["field_total_nT"] = float(field)
            if offsets is not None and matrices is not None:
                out["offset_nT"] = {s: np.asarray(o, float).tolist()
                                    for s, o in zip(names, offsets, strict=True)}
                out["matrix"] = {s: np.asarray(m, float).tolist()
                                 for s, m in zip(names, matrices, strict=True)}
        return out


def ridge_point(mean_rms, draw_rms, log_prob, tol=TOL):
    """The point calibration: the posterior mean, or the highest-density draw off a ridge.

    Parameters
    ----------
    mean_rms : ndarray (S,)
        Each sensor's total-field residual (nT rms) under the posterior mean calibration.
    draw_rms : ndarray (D, S)
        The same per posterior draw, on the same readings.
    log_prob : ndarray (D,) or None
        Each draw's log posterior density (up to a constant). None or a
        different length: the draw of median residual is taken instead.
    tol : float
        The factor by which the mean's residual may exceed the median draw's.

    Returns
    -------
    PointChoice
    """
    mean_rms = np.asarray(mean_rms, float).reshape(-1)
    draw_rms = np.asarray(draw_rms, float).reshape(len(draw_rms), -1)
    med = np.nanmedian(draw_rms, axis=0)
    ratio = np.where(med > 0, mean_rms / np.where(med > 0, med, 1.0), 1.0)
    worst = int(np.nanargmax(ratio)) if np.any(np.isfinite(ratio)) else 0
    if not np.all(np.isfinite(mean_rms)) or not np.any(ratio > tol):
        return PointChoice(None, mean_rms, med, worst)
    k = _highest_density(log_prob, len(draw_rms))
    if k is None:   # no densities: the draw whose total residual is the median
        tot = np.nansum(draw_rms / np.where(med > 0, med, 1.0), axis=1)
        k = int(np.argsort(tot)[len(tot) // 2])
    return PointChoice(k, mean_rms, med, worst)


def _highest_density(log_prob, D):
    """The index of the draw of highest finite log density, or None (none, or not D of them)."""
    lp = None if log_prob is None else np.asarray(log_prob, float).reshape(-1)
    if lp is None or len(lp) != D or not np.any(np.isfinite(lp)):
        return None
    return int(np.argmax(np.where(np.isfinite(lp), lp, -np.inf)))


def choose_point(readings, F, offsets, matrices, values, log_prob, tensor_op=None,
                 field_free=False):
    """The point calibration of a posterior, checked on the readings it was fitted to.

    Parameters
    ----------
    readings : ndarray (N, S, 3)
        The readings the residuals are taken on (less any chosen model's terms).
    F : ndarray (N,) or float
        The total field they should have.
    offsets, matrices : ndarray (S, 3), (S, 3, 3)
        The posterior mean calibration.
    values : dict of str to ndarray
        The posterior draws: ``offset_nT`` (D, S, 3), ``matrix`` (D, S, 3, 3) and,
        with ``field_free``, ``field_total_nT`` (D,). The draws' residuals are
        taken here, on the same readings as the mean's (at most 64 draws and
        4000 epochs), so the comparison is like for like.
    log_prob : ndarray or None
        The draws' log densities, in the order of ``values`` (any shape of D entries).
    tensor_op : callable, optional
        As :func:`bayescal.calib.twostage.residuals` takes it.
    field_free : bool
        The total field is a parameter (``values["field_total_nT"]`` (D,)), not
        known per epoch: a draw's residual is then taken at its own total field
        (``F`` is moved by the draw's difference from the mean), as it was
        fitted; at the mean field a draw on a ridge that trades the field
        against an undetermined offset would look far off.

    Returns
    -------
    choice : PointChoice
        ``index`` None when the mean is kept.
    offsets, matrices : ndarray
        The point calibration to report.
    res : dict
        :func:`bayescal.calib.twostage.residuals` of that point.
    field : float or None
        The chosen draw's total field when ``field_free`` and a draw was chosen.
    """
    from bayescal.calib.twostage import residuals

    res = residuals(readings, offsets, matrices, F, tensor_op=tensor_op)
    was = res["tmi_rms_nT"]["calibrated"]
    if "offset_nT" not in values or "matrix" not in values:
        return PointChoice(None, was, was, 0), offsets, matrices, res, None
    Fd = np.asarray(values.get("field_total_nT", np.zeros(0)), float).reshape(-1)
    D = len(values["offset_nT"])
    field_free = field_free and len(Fd) == D
    F = np.broadcast_to(np.asarray(F, float), (len(readings),))

    def draw_F(k):
        return F if not field_free else F + (Fd[k] - float(np.mean(Fd)))

    # the draws' residuals the same way as the mean's (each at its own field), on at most
    # 64 draws and 4000 epochs: the like-for-like comparison the choice rests on
    ep = np.unique(np.linspace(0, len(readings) - 1, min(len(readings), 4000)).astype(int))
    ks = np.unique(np.linspace(0, D - 1, min(D, 64)).astype(int))
    sub = readings[ep]
    mean_sub = was if len(ep) == len(readings) else residuals(
        sub, offsets, matrices, F[ep])["tmi_rms_nT"]["calibrated"]
    draw_sub = np.array([residuals(sub, values["offset_nT"][k], values["matrix"][k],
                                   draw_F(k)[ep])["tmi_rms_nT"]["calibrated"] for k in ks])
    choice = ridge_point(mean_sub, draw_sub, None)
    if choice.index is None:
        return choice, offsets, matrices, res, None
    k = _highest_density(log_prob, D)
    choice.index = k = int(ks[choice.index]) if k is None else k
    off_k = np.asarray(values["offset_nT"][k], float)
    M_k = np.asarray(values["matrix"][k], float)
    field = float(Fd[k]) if field_free else None
    res_k = residuals(readings, off_k, M_k, draw_F(k), tensor_op=tensor_op)
    got = res_k["tmi_rms_nT"]["calibrated"]
    if not np.all(np.isfinite(got)) or np.sum(got) >= np.sum(was):
        # the draw is no better where it counts: keep the mean (and say it was checked)
        return PointChoice(None, choice.mean_rms_nT, choice.draw_rms_nT, choice.worst), \
            offsets, matrices, res, None
    return choice, off_k, M_k, res_k, field


def point_warning(name, choice, chosen_rms, field=None):
    """The warning that the point calibration is a draw, not the posterior mean."""
    i = choice.worst
    at = "" if field is None else f", at its total field {field:.0f} nT"
    return (f"point: the posterior mean calibration is off the posterior's curved ridge "
            f"({name}: total-field residual {choice.mean_rms_nT[i]:.3g} nT at the mean against "
            f"{choice.draw_rms_nT[i]:.3g} nT for a typical draw): the calibration's offsets and "
            f"matrices are its highest-density draw ({chosen_rms[i]:.3g} nT{at}), in "
            "calibration.json's diagnostics.point_estimate, which apply and export use; the "
            "sensors' means, sds and intervals are the posterior's")

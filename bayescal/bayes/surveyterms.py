"""The chosen sensor-model terms of a calibration, evaluated on another recording (a survey).

A calibration whose chosen model has correction terms (:mod:`bayescal.bayes.terms`:
a one-sensor array's ``diagnostics["chosen_model"]``, or an array's plug-in
``diagnostics["array_terms"]``) maps a reading by ``b = M (x - O - delta)``.
:func:`survey_terms` reads what ``delta`` needs from the calibration's
diagnostics (each term's coefficients, posterior mean and sd, and the
normalisation it took from the calibration recording, ``term_constants``) and
:meth:`SurveyTerms.correction` evaluates ``delta`` and its variance on any block
of readings under that fixed normalisation. The policies (docs/interfaces.md,
``apply``):

- ``nonlinearity``: applied.
- ``temperature``: applied when the survey has the temperature column the
  calibration used (``<sensor>_temp_C`` or ``temp_C``); else not applied, with a warning.
- ``eddy``: applied, ``dx/dt`` from the survey's own time column (central
  differences, each block with its neighbour epochs: the same whatever the blocks).
- ``drift``: not extrapolated: a drift fitted over the calibration recording says
  nothing of the offset at another time; the offset at the calibration's mean
  time is used (the fitted offset; the drift's size over the recording is said).
- The F_ref offset of a one-sensor model is a property of the reference, not of
  the sensor: not applied.

A calibration written before the normalisation was stored (no
``term_constants``) gets what needs none (``eddy``); ``nonlinearity`` and
``temperature`` are not applied, with a warning to calibrate again.

The variance of ``delta`` is ``sum_p sd_p^2 f_p^2`` per axis: the coefficients'
posterior sds as independent (their correlations with each other and with the
offset and matrix are not stored).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bayescal.bayes.terms import TERMS, SensorData
from bayescal.errors import InputError

__all__ = ["SensorTerms", "SurveyTerms", "survey_terms"]

#: Terms that need the normalisation of the calibration recording.
NEEDS_CONSTANTS = ("nonlinearity", "temperature")


@dataclass
class SensorTerms:
    """One sensor's terms to apply.

    Attributes
    ----------
    index : int
        The sensor's place in the calibration's sensor order.
    name : str
    terms : list of (str, ndarray, ndarray, dict)
        ``(term, mean (P,), sd (P,), constants)`` of each term applied.
    temperature_column : str or None
    """

    index: int
    name: str
    terms: list
    temperature_column: str | None = None


@dataclass
class SurveyTerms:
    """The terms :func:`survey_terms` found to apply, and what was said about the others.

    Attributes
    ----------
    sensors : list of SensorTerms
        Sensors with at least one term applied.
    factor : float
        The units factor the terms were fitted at (readings times it).
    applied : list of str
        ``"s1: nonlinearity"``-style lines.
    notes : list of str
        The policies in words (for the output's metadata and stderr).
    warnings : list of str
        Terms of the chosen model that are not applied, and why.
    """

    sensors: list = field(default_factory=list)
    factor: float = 1.0
    applied: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    warnings: list = field(default_factory=list)

    @property
    def eddy(self):
        """True when some sensor's eddy-current term is applied (needs neighbour epochs)."""
        return any(t[0] == "eddy" for s in self.sensors for t in s.terms)

    @property
    def columns(self):
        """The survey columns the terms read besides the sensors and ``t``."""
        return sorted({s.temperature_column for s in self.sensors if s.temperature_column})

    def correction(self, x, t, columns, before=None, after=None):
        """The corrections and their variances on a block of readings.

        Parameters
        ----------
        x : ndarray (n, S, 3)
            Raw readings, the calibration's sensor order.
        t : ndarray (n,)
        columns : dict of str to ndarray (n,)
            The block's other columns (the temperature is read from them).
        before, after : (float, ndarray (S, 3)) or None
            The epoch just before and just after the block (``t`` and readings),
            for ``dx/dt`` at its ends; None at the survey's ends (one-sided there).

        Returns
        -------
        delta : ndarray (n, S, 3)
            Subtract from ``x`` before the offset and matrix.
        var : ndarray (n, S, 3)
            Variance of ``delta`` from the coefficients' posterior sds.
        """
        x = np.asarray(x, float)
        t = np.asarray(t, float)
        n = len(x)
        g = self.factor
        delta = np.zeros(x.shape)
        var = np.zeros(x.shape)
        for st in self.sensors:
            i = st.index
            temp = None if st.temperature_column is None else np.asarray(
                columns[st.temperature_column], float)
            data = SensorData(x=x[:, i] * g if g != 1.0 else x[:, i], t=t, F=np.zeros(n),
                              temperature=temp)
            for name, mean, sd, k in st.terms:
                if name == "eddy":
                    lo = 0 if before is None else 1
                    xs, ts = [x[:, i]], [t]
                    if before is not None:
                        xs.insert(0, np.reshape(before[1][i], (1, 3)))
                        ts.insert(0, [before[0]])
                    if after is not None:
                        xs.append(np.reshape(after[1][i], (1, 3)))
                        ts.append([after[0]])
                    te = np.concatenate(ts)
                    xe = np.concatenate(xs)
                    ext = SensorData(x=xe * g if g != 1.0 else xe, t=te, F=np.zeros(len(te)))
                    f = TERMS[name].features_at(ext, k)[lo:lo + n]
                else:
                    f = TERMS[name].features_at(data, k)
                delta[:, i] += mean @ f                  # (P,) @ (n, P, 3) -> (n, 3)
                var[:, i] += (sd * sd) @ (f * f)
        if g == 1.0:
            return delta, var
        return delta / g, var / g**2


def _number_list(v, size, what):
    try:
        a = np.asarray(v, float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"calibration.json: {what} is not numeric: {str(v)[:60]}") from None
    if a.size != size or not np.all(np.isfinite(a)):
        raise InputError(f"calibration.json: {what} must be {size} finite numbers")
    return a


def _constants(raw, term, where):
    """A term's stored normalisation, checked (numbers of the right size)."""
    shapes = {"nonlinearity": {"centre": 3, "half_range": 3, "mean_z2": 3},
              "temperature": {"T_mean": 1, "x_mean": 3}, "drift": {"t_mean": 1, "t_span": 1},
              "eddy": {}}[term]
    if not isinstance(raw, dict):
        raise InputError(f"calibration.json: {where} must be an object")
    out = {}
    for key, size in shapes.items():
        if key not in raw:
            raise InputError(f"calibration.json: {where} has no {key!r}")
        a = _number_list(raw[key], size, f"{where}.{key}")
        out[key] = float(a[0]) if size == 1 else a
    if term == "nonlinearity" and np.any(out["half_range"] <= 0):
        raise InputError(f"calibration.json: {where}.half_range must be > 0")
    return out


def survey_terms(diagnostics, names, columns):
    """The terms of a calibration to apply to a survey, by the policies of this module.

    Parameters
    ----------
    diagnostics : dict
        The calibration's diagnostics (``chosen_model``, ``array_terms``,
        ``model_selection``, ``units``).
    names : list of str
        The calibration's sensors, in order.
    columns : list of str
        The survey's columns.

    Returns
    -------
    SurveyTerms or None
        None when the calibration has no correction terms.

    Raises
    ------
    InputError
        A stored coefficient or normalisation that is not numbers of the right size.
    """
    from bayescal.bayes.choose import chosen_models, term_coefficients, term_names

    diagnostics = diagnostics or {}
    which = {s: m for s, m in chosen_models(diagnostics, list(names)).items() if term_names(m)}
    if not which:
        return None
    sel = diagnostics["model_selection"]
    g = (diagnostics.get("units") or {}).get("applied_factor")
    out = SurveyTerms(factor=float(g) if g else 1.0)
    for s, model in which.items():
        info = sel[s]
        coef = info.get("coefficients") or {}
        consts = info.get("term_constants")
        st = SensorTerms(index=list(names).index(s), name=s, terms=[])
        for t in term_names(model):
            term = TERMS[t]
            where = f"diagnostics.model_selection.{s}"
            mean, sd = term_coefficients(coef, term), term_coefficients(coef, term, "sd")
            if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(sd))):
                raise InputError(f"calibration.json: {where}.coefficients of {t} are not finite")
            if t == "drift":
                out.notes.append(
                    f"{s}: drift not extrapolated: the offset at the calibration's mean time "
                    "is used (a drift fitted over the calibration recording says nothing of "
                    "the offset at another time; it moved by "
                    + ", ".join(f"{abs(v):.3g}" for v in mean) + " nT (x, y, z) over that "
                    "recording)")
                continue
            k = None if not isinstance(consts, dict) else consts.get(t)
            if k is None and t in NEEDS_CONSTANTS:
                out.warnings.append(
                    f"{s}: the {t} correction of the calibration's model '{model}' is NOT "
                    "applied: this calibration.json predates the stored normalisation of its "
                    "terms (term_constants); calibrate again to apply it")
                continue
            k = _constants(k if k is not None else {}, t, f"{where}.term_constants.{t}")
            if t == "temperature":
                col = info.get("temperature_column")
                if not isinstance(col, str) or col not in columns:
                    want = col if isinstance(col, str) else f"{s}_temp_C or temp_C"
                    out.warnings.append(
                        f"{s}: the temperature correction was NOT applied: the survey has no "
                        f"{want} column (the calibration's model '{model}' has one)")
                    continue
                st.temperature_column = col
            st.terms.append((t, mean, sd, k))
        if st.terms:
            out.sensors.append(st)
            out.applied.append(f"{s}: {'+'.join(t[0] for t in st.terms)}")
        if len(names) == 1 and (coef.get("fref_offset_nT") or {}).get("mean") is not None:
            out.notes.append(f"{s}: the model's F_ref offset is a property of the reference "
                             "magnetometer, not a sensor correction: not applied")
    if any(t[0] == "eddy" for st in out.sensors for t in st.terms):
        out.notes.append("eddy: dx/dt from the survey's t column (central differences, "
                         "one-sided at the survey's first and last epochs)")
    return out

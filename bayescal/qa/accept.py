"""Acceptance test of a calibrated build against a specification (interfaces.md 6).

A spec is a TOML file with ``[acceptance] probability`` and a
``[requirements]`` table of limits. Each requirement applies to every sensor
(or to the array, for the tensor) and holds in a posterior draw when it holds
for all of them at once; its probability is the fraction of draws in which it
holds, and it passes when that probability is at least the spec's.

What each requirement compares with its limit, per draw:

========================== ==================================================
``offset_abs_max_nT``      |O| on each axis of each sensor
``scale_error_max``        |k - 1| on each axis of each sensor
``nonorthogonality_max_deg`` |psi|, |theta|, |phi| of each sensor
``misalignment_max_deg``   the misalignment rotation angle of each sensor
                           (the norm of its rotation vector: the total angle
                           between its frame and the reference's, whatever
                           the axis; 0 for the reference)
``noise_nT_max``           each sensor's noise sd
``tmi_rms_nT_max``         each sensor's calibrated total-field residual RMS
``tensor_rms_nT_per_m_max`` the calibrated uniform-field tensor RMS
========================== ==================================================

A least-squares result has no draws: the point estimate is tested and the
"probability" is 1 or 0, labelled as such. A posterior that did not converge
cannot pass.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bayescal.errors import InputError
from bayescal.io.draws import draws_from_point
from bayescal.io.specfile import (
    DEFAULT_PROBABILITY,
    REQUIREMENTS,
    Spec,
    read_spec,
    spec_from_dict,
)

__all__ = ["DEFAULT_PROBABILITY", "REQUIREMENTS", "Acceptance", "RequirementResult", "Spec",
           "evaluate", "format_acceptance", "read_spec", "spec_from_dict"]

_VARIABLE = {"offset_abs_max_nT": "offset_nT", "scale_error_max": "scale",
             "nonorthogonality_max_deg": "nonorthogonality_deg",
             "misalignment_max_deg": "misalignment_deg", "noise_nT_max": "noise_nT",
             "tmi_rms_nT_max": "tmi_rms_nT", "tensor_rms_nT_per_m_max": "tensor_rms_nT_per_m"}
_COMPONENTS = {"offset_nT": "xyz", "scale": "xyz", "nonorthogonality_deg": ("psi", "theta", "phi")}


@dataclass
class RequirementResult:
    """One requirement's outcome.

    Attributes
    ----------
    key, what, unit : str
    limit : float
    probability : float
        Fraction of draws in which it holds for every sensor at once (1 or 0
        for a point estimate).
    sampled : bool
        False when ``probability`` comes from a point estimate.
    measured : float
        The worst value over sensors and components, from the same draws as
        ``probability``: its posterior median over the draws (the point
        estimate's for least squares). A requirement whose ``measured`` is over
        its limit never passes.
    where : str
        Where that worst value is (the sensor and component that is worst in
        most draws).
    quantile : float or None
        The spec-probability quantile of the worst value over the draws: the
        requirement passes about when it is <= the limit.
    per_sensor : dict of str to float
        Probability that it holds, per sensor (``"array"`` for the tensor).
    passed : bool
    note : str
    """

    key: str
    what: str
    unit: str
    limit: float
    probability: float
    sampled: bool
    measured: float
    where: str
    quantile: float | None
    per_sensor: dict
    passed: bool
    note: str = ""


@dataclass
class Acceptance:
    """The outcome of an acceptance test (see :func:`evaluate`)."""

    loaded: object
    spec: Spec
    results: list
    converged: bool
    sampled: bool
    notes: list = field(default_factory=list)

    @property
    def passed(self):
        """True when every requirement passes and the calibration converged."""
        return self.converged and all(r.passed for r in self.results)


def _values(draws, key, names):
    """The compared values (D, S or 1, K) and their labels [(who, component)]."""
    var = _VARIABLE[key]
    if not draws.has(var):
        return None, None
    v = np.asarray(draws[var], float)
    if key == "misalignment_max_deg":
        v = np.linalg.norm(v, axis=-1)
    elif key == "scale_error_max":
        v = np.abs(v - 1.0)
    else:
        v = np.abs(v)
    if REQUIREMENTS[key][2] == "array":
        return v.reshape(len(v), 1, 1), [("array", "")]
    comps = _COMPONENTS.get(var, ("",))
    if v.ndim == 2:
        v = v[:, :, None]
    return v, [(s, c) for s in names for c in comps]


def _one(key, limit, draws, point, names, prob):
    what, unit, _ = REQUIREMENTS[key]
    note = ""
    pv, labels = _values(point, key, names)
    if pv is None:
        raise InputError(f"requirement {key}: the calibration has no "
                         f"{_VARIABLE[key]} to test it on"
                         + (" (the tensor needs at least 4 sensors not all on one line)"
                            if key.startswith("tensor") else ""))
    v, sampled = (None, False)
    if draws.sampled:
        v, _ = _values(draws, key, names)
        sampled = v is not None
        if not sampled:
            note = "the posterior lacks this variable: point estimate used"
    if not sampled:
        v = pv
    # one source: the value printed and the probability tested both come from v
    flat = v.reshape(len(v), -1)
    worst = flat.max(axis=1)  # NaN in a draw makes its worst NaN: it never holds
    finite = np.isfinite(worst)
    measured = float(np.median(worst)) if finite.all() else float("nan")
    arg = np.argmax(np.where(np.isnan(flat), np.inf, flat), axis=1)
    j = int(np.bincount(arg, minlength=flat.shape[1]).argmax())
    where = " ".join(x for x in labels[j] if x)
    holds = v <= limit  # NaN never holds
    who = ["array"] if v.shape[1] == 1 and REQUIREMENTS[key][2] == "array" else list(names)
    per = {w: float(np.mean(np.all(holds[:, i], axis=-1))) for i, w in enumerate(who)}
    p = float(np.mean(np.all(holds.reshape(len(v), -1), axis=1)))
    q = float(np.quantile(worst, prob)) if sampled and finite.all() else None
    if not np.isfinite(measured):
        note = note or "no value available: cannot hold"
    # a value over its limit cannot pass, whatever the probability says
    passed = bool(p >= prob and np.isfinite(measured) and measured <= limit)
    return RequirementResult(key=key, what=what, unit=unit, limit=limit, probability=p,
                             sampled=sampled, measured=measured, where=where, quantile=q,
                             per_sensor=per, passed=passed, note=note)


def evaluate(loaded, spec):
    """Test a calibrate output (:class:`~bayescal.draws.LoadedResult`) against a spec.

    Returns
    -------
    Acceptance

    Raises
    ------
    InputError
        When a requirement needs something the calibration does not have
        (the tensor of an array of fewer than 4 sensors).
    """
    cal = loaded.calibration
    point = draws_from_point(cal)
    notes = list(loaded.notes)
    results = [_one(k, lim, loaded.draws, point, cal.names, spec.probability)
                for k, lim in spec.requirements.items()]
    converged = not (cal.method == "bayes" and not cal.converged)
    if not converged:
        notes.append("the calibration did not converge, so it cannot pass whatever the "
                     "probabilities say: run calibrate again with more epochs or more steps")
    if not loaded.draws.sampled:
        notes.append("no posterior draws (least squares): each requirement is tested on the "
                     "point estimate, so the probability is not available (1 or 0 from the "
                     "point estimate)")
    return Acceptance(loaded=loaded, spec=spec, results=results, converged=converged,
                      sampled=loaded.draws.sampled, notes=notes)


def down3(p):
    """A probability to three decimals, rounded down, so a FAIL at 0.9499 never reads 0.950."""
    return f"{np.floor(p * 1000.0 + 1e-9) / 1000.0:.3f}"


def probability_text(r):
    """A requirement's probability as text, labelled when it is a point estimate."""
    if r.sampled:
        return f"P={down3(r.probability)}"
    return f"P={r.probability:.0f} (point estimate; probability not available)"


def format_acceptance(acc):
    """The text printed by ``bayescal accept``."""
    cal = acc.loaded.calibration
    d = acc.loaded.draws
    how = f"{cal.method}, {d.n} draws" if d.sampled else f"{cal.method}, point estimate"
    lines = [f"acceptance of {acc.loaded.folder} ({cal.array}, {how})",
             f"spec {acc.spec.path}: each requirement must hold for every sensor at once with "
             f"probability >= {acc.spec.probability:g}", ""]
    w = max(len(r.key) for r in acc.results)
    for r in acc.results:
        lim = f"<= {r.limit:g} {r.unit}".rstrip()
        meas = f"worst {r.measured:.4g} {r.unit}".rstrip() + (f" ({r.where})" if r.where else "")
        lines.append(f"{'PASS' if r.passed else 'FAIL'}  {r.key:<{w}}  {lim:<16} {meas:<30} "
                     f"{probability_text(r)}" + (f"  [{r.note}]" if r.note else ""))
    lines.append("")
    for n in acc.notes:
        lines.append(f"note: {n}")
    if not acc.converged:
        lines.append("overall: FAIL (the calibration did not converge)")
    else:
        nf = sum(not r.passed for r in acc.results)
        lines.append("overall: PASS" if acc.passed else
                     f"overall: FAIL ({nf} of {len(acc.results)} requirements failed)")
    return "\n".join(lines)

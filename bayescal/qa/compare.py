"""Compare two calibrated array builds: which is better, on each figure of merit, and how sure.

Each figure of merit is a function of one posterior draw (lower is better):
every sensor's noise sd and the worst of them, the tensor noise floor (what
the sensors' noise leaves in the tensor), the largest |offset|, the largest
|non-orthogonality angle| and the largest misalignment (the rotation angle of
a sensor's frame onto the reference's, the norm of its rotation vector). The
calibrated tensor RMS of each build's own recording is left out on purpose:
it depends on that recording's noise realisation, not only on the build.

The probability that build A is better is estimated by pairing draws of the
two independent posteriors at random (seeded): ``P = P(metric_A < metric_B)``,
ties counting one half. The verdict uses :data:`THRESHOLD`:

- ``A better (P=...)`` when P >= 0.95,
- ``B better (P=...)`` when P <= 0.05 (the P shown is then that B is better, 1 - P),
- ``no clear difference`` in between.

The P shown is rounded down to two decimals, so it never overstates (0.995
reads 0.99).

So two builds of the same hardware show "no clear difference" on most
figures, but, like any 90 % two-sided rule, on about one figure in ten by
chance. Without posterior draws (``--method ls``) the point values are
compared and the probabilities are unavailable.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bayescal.calib.tensor import tensor_operator
from bayescal.errors import InputError
from bayescal.io.draws import load_result

__all__ = ["THRESHOLD", "Comparison", "FigureResult", "compare", "figures_of_merit",
           "format_comparison", "prob_lower", "same_array"]

THRESHOLD = 0.95


@dataclass
class FigureResult:
    """One figure of merit of both builds.

    Attributes
    ----------
    key, label, unit : str
    a, b : ndarray
        Draws of the figure (one value each without a posterior).
    p_a_better : float or None
        P(figure_A < figure_B), None when the probabilities are unavailable.
    verdict : str
    """

    key: str
    label: str
    unit: str
    a: np.ndarray
    b: np.ndarray
    p_a_better: float | None
    verdict: str

    @staticmethod
    def _summary(v):
        if len(v) == 1:
            return float(v[0]), float(v[0]), float(v[0])
        lo, m, hi = np.quantile(v, [0.05, 0.5, 0.95])
        return float(m), float(lo), float(hi)

    @property
    def summary_a(self):
        """Median and 90 % interval (5 %, 95 %) of A's draws."""
        return self._summary(self.a)

    @property
    def summary_b(self):
        """Median and 90 % interval (5 %, 95 %) of B's draws."""
        return self._summary(self.b)


@dataclass
class Comparison:
    """The comparison of two builds (see :func:`compare`)."""

    a: object  # LoadedResult
    b: object
    figures: list
    probabilities: bool
    seed: int
    notes: list = field(default_factory=list)


def _tensor_floor(loaded):
    d = loaded.draws
    if d.has("tensor_noise_floor_nT_per_m"):
        return d["tensor_noise_floor_nT_per_m"]
    if not d.has("noise_nT"):
        return None
    try:
        op = tensor_operator(loaded.calibration.positions)
    except InputError:
        return None
    noise = d["noise_nT"]
    if not np.all(np.isfinite(noise)):
        return None
    return np.array([np.sqrt(np.mean(op.noise_sd(n) ** 2)) for n in noise])


def figures_of_merit(loaded, sensors=None):
    """The figures of merit of one build, per draw.

    Parameters
    ----------
    loaded : LoadedResult
    sensors : list of (label, index), optional
        The sensors to report noise for, with their labels (default: all, by name).

    Returns
    -------
    dict of str to (label, unit, ndarray (D,))
    """
    d = loaded.draws
    names = loaded.calibration.names
    sensors = sensors if sensors is not None else [(s, i) for i, s in enumerate(names)]
    out = {}
    if d.has("noise_nT") and np.all(np.isfinite(d["noise_nT"])):
        for lab, i in sensors:
            out[f"noise:{lab}"] = (f"noise sd {lab}", "nT", d["noise_nT"][:, i])
        out["noise_worst"] = ("noise sd, worst sensor", "nT", d["noise_nT"].max(axis=1))
    floor = _tensor_floor(loaded)
    if floor is not None:
        out["tensor_floor"] = ("tensor noise floor", "nT/m", floor)
    out["offset_max"] = ("max |offset|", "nT", np.abs(d["offset_nT"]).reshape(d.n, -1).max(1))
    if d.has("nonorthogonality_deg"):
        out["nonorth_max"] = ("max |non-orthogonality|", "deg",
                              np.abs(d["nonorthogonality_deg"]).reshape(d.n, -1).max(1))
    if d.has("misalignment_deg"):
        out["misalignment_max"] = ("max misalignment angle", "deg",
                                   np.linalg.norm(d["misalignment_deg"], axis=-1).max(1))
    return out


def prob_lower(a, b, n_pairs=4000, seed=0):
    """P(a < b) from draws of two independent posteriors, pairing draws at random.

    Ties count one half. ``n_pairs`` random pairs are drawn with ``seed``.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    rng = np.random.default_rng(seed)
    x = a[rng.integers(len(a), size=n_pairs)]
    y = b[rng.integers(len(b), size=n_pairs)]
    return float(np.mean(x < y) + 0.5 * np.mean(x == y))


def _verdict(p, a, b):
    if p is None:
        if np.isclose(a[0], b[0], rtol=1e-9, atol=0.0):
            return "equal (point values)"
        return ("A lower" if a[0] < b[0] else "B lower") + " (point values, no probability)"
    if p >= THRESHOLD:
        return f"A better (P={_down(p)})"
    if p <= 1.0 - THRESHOLD:
        return f"B better (P={_down(1.0 - p)})"
    return "no clear difference"


def _down(p):
    """A probability to two decimals, rounded down: 0.995 reads 0.99, never 1.00."""
    return f"{np.floor(p * 100.0 + 1e-9) / 100.0:.2f}"


def _pair_sensors(ca, cb):
    if set(ca.names) == set(cb.names):
        return [(s, i) for i, s in enumerate(ca.names)], [(s, cb.names.index(s))
                                                          for s in ca.names]
    if len(ca.names) == len(cb.names):
        labs = [f"{x}/{y}" for x, y in zip(ca.names, cb.names, strict=True)]
        return [(lab, i) for i, lab in enumerate(labs)], [(lab, i) for i, lab in enumerate(labs)]
    return [], []


GEOMETRY_TOL_M = 1e-3  #: sensor positions of two builds of one array agree to this (m)


def same_array(ca, cb, where=None):
    """Refuse two calibrations that are not builds of the same array (InputError, exit 2).

    Builds of one array have as many sensors, and the sensors sit at the same
    positions (to :data:`GEOMETRY_TOL_M`), in the order of the array file or
    matched by name. Figures of merit of different arrays (one sensor against
    four; a cross against a ring) are not comparable: their noise floors and
    worst-sensor figures measure different things.
    """
    na, nb = len(ca.names), len(cb.names)
    if na != nb:
        raise InputError(f"not builds of the same array: A ({ca.array}) has {na} sensor"
                         f"{'s' if na != 1 else ''}, B ({cb.array}) has {nb}; compare "
                         "builds of one array design", where)
    pa = np.asarray(ca.positions, float)
    pb = np.asarray(cb.positions, float)
    if set(ca.names) == set(cb.names):
        pb = pb[[cb.names.index(s) for s in ca.names]]
    if pa.shape == pb.shape and np.max(np.abs(pa - pb), initial=0.0) > GEOMETRY_TOL_M:
        k = int(np.argmax(np.max(np.abs(pa - pb), axis=1)))
        raise InputError(f"not builds of the same array: sensor {ca.names[k]} sits at "
                         f"{pa[k].tolist()} m in A and {pb[k].tolist()} m in B", where)


def compare(path_a, path_b, seed=0, n_pairs=4000):
    """Compare two calibrate output folders.

    Parameters
    ----------
    path_a, path_b : str
        Folders (or their ``calibration.json``).
    seed : int
        Seed of the random pairing of draws.
    n_pairs : int
        Number of random pairs of draws per figure.

    Returns
    -------
    Comparison

    Raises
    ------
    InputError
        When a folder is missing or unreadable, or the two are not builds of
        the same array (:func:`same_array`).
    """
    A, B = load_result(path_a), load_result(path_b)
    same_array(A.calibration, B.calibration, path_b)
    notes = A.notes + B.notes
    sa, sb = _pair_sensors(A.calibration, B.calibration)
    for lab, r in (("A", A), ("B", B)):
        if r.calibration.method == "bayes" and not r.calibration.converged:
            notes.append(f"{lab} did not converge: its probabilities are not to be trusted")
    fa, fb = figures_of_merit(A, sa), figures_of_merit(B, sb)
    probs = A.draws.sampled and B.draws.sampled
    if not probs:
        which = [x for x, r in (("A", A), ("B", B)) if not r.draws.sampled]
        notes.append("probabilities are unavailable: " + " and ".join(which)
                     + (" have" if len(which) > 1 else " has")
                     + " no posterior draws (least squares); point values are compared")
    figs = []
    for k, key in enumerate([k for k in fa if k in fb]):
        label, unit, a = fa[key]
        b = fb[key][2]
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            figs.append(FigureResult(key, label, unit, a, b, None,
                                     "not comparable (a value is missing or not finite)"))
            continue
        p = prob_lower(a, b, n_pairs, seed + k) if probs else None
        figs.append(FigureResult(key, label, unit, a, b, p, _verdict(p, a, b)))
    return Comparison(a=A, b=B, figures=figs, probabilities=probs, seed=seed, notes=notes)


def _describe(r):
    c = r.calibration
    what = f"{c.method}, {r.draws.n} draws" if r.draws.sampled else f"{c.method}, point estimate"
    return f"{r.folder} ({c.array}, {what})"


def _interval(s, unit):
    m, lo, hi = s
    if lo == hi:
        return f"{m:.4g} {unit}"
    return f"{m:.4g} [{lo:.4g}, {hi:.4g}] {unit}"


def format_comparison(comp):
    """The text summary printed by ``bayescal compare``."""
    lines = [f"A = {_describe(comp.a)}", f"B = {_describe(comp.b)}", ""]
    w = max([len(f.label) for f in comp.figures] + [6])
    wa = max([len(_interval(f.summary_a, f.unit)) for f in comp.figures] + [1])
    wb = max([len(_interval(f.summary_b, f.unit)) for f in comp.figures] + [1])
    lines.append(f"{'figure':<{w}}  {'A':<{wa}}  {'B':<{wb}}  verdict")
    for f in comp.figures:
        lines.append(f"{f.label:<{w}}  {_interval(f.summary_a, f.unit):<{wa}}  "
                     f"{_interval(f.summary_b, f.unit):<{wb}}  {f.verdict}")
    lines.append("")
    if comp.probabilities:
        lines.append("Values: posterior median [90 % interval]. Lower is better. 'A better' when "
                     f"P(A's figure < B's) >= {THRESHOLD}, 'B better' when it is <= "
                     f"{1 - THRESHOLD:.2f}, else 'no clear difference'.")
    for n in comp.notes:
        lines.append(f"note: {n}")
    return "\n".join(lines)

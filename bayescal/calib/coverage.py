"""Attitude coverage: how well field directions cover the sphere, and what that leaves unknown.

Rotating a sensor in a uniform field shows it the field from many directions;
the ellipsoid fit needs them spread over the sphere (method.md section 2). This
module measures that spread three ways, from unit vectors of the field in the
sensor frame:

- the fraction of :data:`N_CELLS` equal-area cells that hold a direction;
- which of 14 principal directions (the six axes and eight octant diagonals)
  have no direction within 30 degrees (what the operator should still turn to);
- how much worse each parameter of the scalar fit is determined than it would
  be by the same number of epochs spread uniformly over the sphere (the ratio of
  Fisher-information standard deviations, 1 = as good as a full sphere).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "N_CELLS",
    "PARAMETER_NAMES",
    "cell_index",
    "coverage_fraction",
    "coverage_report",
    "direction_spread",
    "missing_directions",
    "parameter_inflation",
    "unit",
]

N_BANDS, N_SECTORS = 6, 12
N_CELLS = N_BANDS * N_SECTORS
PARAMETER_NAMES = ("offset_x", "offset_y", "offset_z", "scale_x", "nonorth_phi", "nonorth_theta",
                   "scale_y", "nonorth_psi", "scale_z")
_TRIU = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]
#: The raw readings must turn at least this much (rms deg, largest axis) to define the ellipsoid.
MIN_TURN_DEG = 10.0
POOR = 3.0  # a parameter is poorly determined when its sd is this many times the full-sphere one


def _principal():
    labels, vecs = [], []
    for i, a in enumerate("xyz"):
        for s in (1, -1):
            v = np.zeros(3)
            v[i] = s
            labels.append(("+" if s > 0 else "-") + a)
            vecs.append(v)
    for sx in (1, -1):
        for sy in (1, -1):
            for sz in (1, -1):
                labels.append("".join(("+" if s > 0 else "-") + a
                                      for s, a in zip((sx, sy, sz), "xyz", strict=True)))
                vecs.append(np.array([sx, sy, sz]) / np.sqrt(3))
    return labels, np.array(vecs)


DIRECTION_LABELS, DIRECTIONS = _principal()


def unit(v):
    """Rows of v scaled to unit length."""
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def cell_index(u):
    """Equal-area cell (0 .. N_CELLS-1) of each unit vector (N, 3)."""
    u = np.asarray(u, float)
    band = np.clip(((u[:, 2] + 1.0) / 2.0 * N_BANDS).astype(int), 0, N_BANDS - 1)
    sector = ((np.arctan2(u[:, 1], u[:, 0]) + np.pi) / (2 * np.pi) * N_SECTORS).astype(int)
    return band * N_SECTORS + np.clip(sector, 0, N_SECTORS - 1)


def coverage_fraction(u):
    """Fraction of the sphere's equal-area cells that hold at least one direction."""
    if len(u) == 0:
        return 0.0
    return float(np.unique(cell_index(u)).size / N_CELLS)


def missing_directions(u, max_angle_deg=30.0):
    """Labels of the principal directions with no direction within ``max_angle_deg``."""
    if len(u) == 0:
        return list(DIRECTION_LABELS)
    best = np.max(np.asarray(u, float) @ DIRECTIONS.T, axis=0)
    return [lab for lab, c in zip(DIRECTION_LABELS, best, strict=True)
            if c < np.cos(np.radians(max_angle_deg))]


def direction_spread(u):
    """Eigenvalues (ascending) of 3 x the covariance of the unit directions.

    1, 1, 1 for a full sphere; a value near 0 means the directions hardly vary
    along that axis (a planar turn gives one zero).
    """
    u = np.asarray(u, float)
    return np.clip(np.linalg.eigvalsh(3.0 * np.cov(u.T)), 0.0, None) if len(u) > 1 else np.zeros(3)


def _sensitivity(u):
    """Per-epoch derivative of the scalar residual w.r.t. O (3) and U/F entries (6)."""
    return np.column_stack([-u] + [u[:, i] * u[:, j] for i, j in _TRIU])


def _sphere_information():
    """Expected per-epoch Fisher information of :func:`_sensitivity` over a uniform sphere."""
    info = np.zeros((9, 9))
    info[:3, :3] = np.eye(3) / 3.0

    def m4(i, j, k, l):
        d = np.eye(3)
        return (d[i, j] * d[k, l] + d[i, k] * d[j, l] + d[i, l] * d[j, k]) / 15.0

    for a, (i, j) in enumerate(_TRIU):
        for b, (k, l) in enumerate(_TRIU):
            info[3 + a, 3 + b] = m4(i, j, k, l)
    return info


def parameter_inflation(u):
    """How many times the full-sphere sd each scalar-fit parameter's sd is.

    Parameters
    ----------
    u : ndarray (N, 3)
        Unit field directions in the sensor frame.

    Returns
    -------
    ndarray (9,)
        For :data:`PARAMETER_NAMES`; ``inf`` for a parameter the data do not determine.
    """
    u = np.asarray(u, float)
    g = _sensitivity(u)
    w, v = np.linalg.eigh(g.T @ g / len(u))
    ref = np.diag(np.linalg.inv(_sphere_information()))
    keep = w > 1e-9 * w.max()
    var = np.sum(v[:, keep] ** 2 / w[keep], axis=1)
    # a parameter on which a null direction of the information loads is undetermined
    undetermined = np.any(np.abs(v[:, ~keep]) > 1e-3, axis=1)
    return np.where(undetermined, np.inf, np.sqrt(var / ref))


def coverage_report(u, turn_deg=None, raw_u=None):
    """Coverage diagnostics of one sensor's unit field directions, as a JSON-able dict.

    Keys: ``fraction``, ``spread`` (eigenvalues), ``missing_directions``,
    ``inflation`` (per parameter name; None for undetermined), ``poorly_determined``
    (names with inflation above :data:`POOR`) and ``adequate`` (bool).

    ``u`` are directions through a fitted calibration. When the readings
    hardly turned, the fit has made a sphere of their noise and ``u`` covers
    it all: so ``turn_deg`` (the raw readings' rms turn per axis, from
    :func:`bayescal.calib.sanity.rotation_spread`) below :data:`MIN_TURN_DEG`
    on its largest axis makes the coverage "not adequate", with the fraction
    and missing directions of the raw directions ``raw_u``, and the key
    ``turn_deg`` is added.
    """
    infl = parameter_inflation(u)
    frac = coverage_fraction(u)
    spread = direction_spread(u)
    poor = [n for n, x in zip(PARAMETER_NAMES, infl, strict=True) if not x <= POOR]
    if turn_deg is not None and float(np.max(turn_deg)) < MIN_TURN_DEG:
        raw = u if raw_u is None else np.asarray(raw_u, float)
        return {
            "fraction": round(coverage_fraction(raw), 4),
            "spread": [round(float(s), 4) for s in direction_spread(raw)],
            "missing_directions": missing_directions(raw),
            "inflation": {n: None for n in PARAMETER_NAMES},
            "poorly_determined": list(PARAMETER_NAMES),
            "adequate": False,
            "turn_deg": [round(float(t), 4) for t in turn_deg],
        }
    out = {
        "fraction": round(frac, 4),
        "spread": [round(float(s), 4) for s in spread],
        "missing_directions": missing_directions(u),
        "inflation": {n: (None if not np.isfinite(x) else round(float(x), 3))
                      for n, x in zip(PARAMETER_NAMES, infl, strict=True)},
        "poorly_determined": poor,
        "adequate": not poor,
    }
    if turn_deg is not None:
        out["turn_deg"] = [round(float(t), 4) for t in turn_deg]
    return out

"""Prior-data conflict: the sensor type from the data, and priors that give way.

The default priors (:mod:`bayescal.bayes.priors`) are per sensor type. Two
things go wrong in practice: the array file gives no ``sensor_type`` and the
sensors are MEMS (offsets of tens of thousands of nT under a 300 nT fluxgate
prior), or the hardware is simply outside what the prior expects. Before the
posterior is sampled, :func:`resolve_priors`

1. chooses the sensor type from the data when the array file does not give
   one (:func:`choose_sensor_type`): the log prior density, under each type's
   priors, of the least-squares seed's noise level and, where the data alone
   determine all three, of its offsets (a planar turn leaves the z offset
   anywhere and the ellipsoid degenerate: then the noise alone decides); a
   raw total field that spreads by more than a fluxgate can (3000 nT) makes
   it a MEMS whatever the seed says;
2. checks every determined parameter of the seed against its prior
   (:func:`prior_conflicts`): more than :data:`THRESHOLD_SD` prior sds out is a
   conflict, reported by name with the fix (``sensor_type`` or a ``[priors]``
   value);
3. widens the conflicting kind of prior by a scale hyperparameter ``tau``
   (hierarchical: ``sd -> tau sd`` with a flat prior on ``log tau``, set at its
   posterior mode given the seed, ``tau^2 = mean z^2`` over the kind's
   components, never below 1), so the answer is still right.

Pure functions: the engine gets the priors and data to record
(``diagnostics["sensor_type_chosen"]``, ``diagnostics["prior_conflicts"]``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bayescal.bayes.priors import SENSOR_TYPES, as_dict, priors_for
from bayescal.bayes.ridge import planar_normal, plane_noise
from bayescal.calib.identify import fisher_information, parameter_names, prior_sd_vector

__all__ = ["THRESHOLD_SD", "PriorResolution", "choose_sensor_type", "determined_offsets",
           "prior_conflicts", "resolve_priors"]

THRESHOLD_SD = 4.0     # a parameter this many prior sds from the prior's centre conflicts
#: A fluxgate within the hardware ranges (offset <= 450 nT, scale <= 2 %) spreads the raw total
#: field |x| by at most ~1500 nT over any rotation; twice that is no fluxgate's.
FLUXGATE_SPREAD_MAX_NT = 3000.0
DETERMINED_RATIO = 0.5  # an offset is "determined" when its data-alone sd is below this
#                        fraction of the narrowest type's offset prior sd


@dataclass
class PriorResolution:
    """What :func:`resolve_priors` returns.

    Attributes
    ----------
    priors : list of Priors
        Per sensor, the ones to use (chosen type, widened where in conflict).
    sensor_type_chosen : dict
        Per sensor: ``sensor_type``, ``source`` (``"array file"`` or ``"data"``)
        and, when chosen from the data, the log densities of each type.
    conflicts : list of dict
        Per conflicting parameter: sensor, parameter, value, prior_sd, sds_out,
        fix, widened_by.
    warnings : list of str
    """

    priors: list
    sensor_type_chosen: dict
    conflicts: list = field(default_factory=list)
    warnings: list = field(default_factory=list)


def _lognorm(v, sd):
    return -0.5 * (v / sd) ** 2 - math.log(sd)


def determined_offsets(x, F, ls, ref, limit_nT):
    """Which sensors' offsets the data alone determine, (S, 3) bool.

    From the Fisher information at the seed with (almost) no prior: the
    offsets' prior sd 1e6 nT and the matrix entries' 1. A sensor counts only
    when all three of its offset components have a data-alone sd below
    ``limit_nT``: where one axis is undetermined (a planar turn), the
    least-squares ellipsoid is degenerate and none of its values can be judged
    against a prior.
    """
    S = x.shape[1]
    params = parameter_names([str(i) for i in range(S)], ref, False)
    ok = (np.all(np.isfinite(ls.offsets)) and np.all(np.isfinite(ls.matrices))
          and np.all(np.isfinite(ls.noise)) and np.all(ls.noise > 0))
    if not ok:
        return np.zeros((S, 3), bool)
    H = fisher_information(x, F, ls.offsets, ls.matrices, ls.noise, ref, False, n_max=1000)
    L = prior_sd_vector(params, [1e6] * S, [(1.0, 1.0)] * S)
    Hw = L[:, None] * H * L[None, :]
    cov = np.linalg.pinv(np.eye(len(L)) + Hw, hermitian=True)
    sd = L * np.sqrt(np.clip(np.diag(cov), 0, None))
    out = np.zeros((S, 3), bool)
    for j, (_, _, idx) in enumerate(params):
        if idx[0] == "offset":
            out[idx[1], idx[2]] = sd[j] < limit_nT
    out[~np.all(out, axis=1)] = False
    return out


def choose_sensor_type(offsets, noise, determined, overrides=None, raw_spread_nT=None):
    """The sensor type whose prior makes the seed most probable.

    A sensor whose raw total field ``|x|`` spreads by more than
    :data:`FLUXGATE_SPREAD_MAX_NT` over the recording is no fluxgate, whatever
    the seed says (the least-squares ellipsoid degenerates on partial coverage
    with MEMS-sized noise, and its noise and offsets then mean nothing); in
    doubt this errs towards the wider prior, which is the safe side.

    Parameters
    ----------
    offsets : ndarray (3,)
        The seed's offsets of one sensor (nT).
    noise : float
        The seed's noise sd (nT).
    determined : ndarray (3,) of bool
        Offset components the data determine (others are not used).
    overrides : dict, optional
        The array file's ``[priors]``.
    raw_spread_nT : float, optional
        The sd of the raw total field ``|x|`` over the recording.

    Returns
    -------
    sensor_type : str
    log_density : dict of str to float
    """
    scores = {}
    for t in SENSOR_TYPES:
        p = priors_for(t, overrides)
        lp = 0.0
        if np.isfinite(noise) and noise > 0:
            lp += _lognorm(math.log(noise / p.noise_median_nT), p.noise_log_sd)
        for a in range(3):
            if determined[a] and np.isfinite(offsets[a]):
                lp += _lognorm(float(offsets[a]), p.offset_sd_nT)
        scores[t] = float(lp)
    if raw_spread_nT is not None and raw_spread_nT > FLUXGATE_SPREAD_MAX_NT:
        return "mems", scores
    return max(scores, key=scores.get), scores


def _one_type(choices):
    """One sensor type for every sensor whose type the array file does not give.

    The sensors of one array are one kind of hardware: the type is chosen from
    their pooled evidence (the sum of each sensor's log prior density of its
    seed), not sensor by sensor, where a sensor whose seed is degenerate
    (partial coverage) would get the narrow prior of the wrong type. Any
    sensor that is certainly no fluxgate (its raw total field spreads too much)
    makes the whole group MEMS, the wider prior.
    """
    if not choices:
        return None
    if any(c["raw_spread_nT"] > FLUXGATE_SPREAD_MAX_NT for c in choices):
        return "mems"
    total = {t: sum(c["log_density"][t] for c in choices) for t in SENSOR_TYPES}
    return max(total, key=total.get)


def _nice_up(v):
    """``v`` rounded up to one significant figure of 1, 2 or 5."""
    if not v > 0:
        return v
    e = math.floor(math.log10(v))
    for m in (1, 2, 5, 10):
        if m * 10**e >= v:
            return float(m * 10**e)
    return float(10 ** (e + 1))


def prior_conflicts(name, ls_offset, ls_matrix, ls_noise, p, determined, is_ref,
                    threshold=THRESHOLD_SD):
    """Determined parameters of one sensor's seed more than ``threshold`` prior sds out.

    Returns
    -------
    list of dict
        ``sensor, kind, parameter, value, prior_sd, sds_out`` per conflict;
        ``kind`` is ``offset``, ``matrix diagonal``, ``matrix off-diagonal`` or
        ``noise``.
    """
    out = []
    for a in range(3):
        if determined[a] and np.isfinite(ls_offset[a]):
            z = abs(ls_offset[a]) / p.offset_sd_nT
            if z > threshold:
                out.append({"sensor": name, "kind": "offset", "parameter": f"offset {'xyz'[a]}",
                            "value": float(ls_offset[a]), "prior_sd": p.offset_sd_nT,
                            "sds_out": float(z)})
    sd_d, sd_o = p.entry_sd()
    dm = np.asarray(ls_matrix, float) - np.eye(3)
    # the overall scale rides on the total field; compare the matrix's shape only, and only
    # the diagonal entries of the axes whose offsets are determined
    for r in range(3):
        for c in range(3):
            if is_ref and c < r:
                continue
            if not (determined[r] and determined[c]) or not np.isfinite(dm[r, c]):
                continue
            sd = sd_d if r == c else sd_o
            z = abs(dm[r, c]) / sd
            if z > threshold:
                out.append({"sensor": name,
                            "kind": "matrix diagonal" if r == c else "matrix off-diagonal",
                            "parameter": f"matrix {'xyz'[r]}{'xyz'[c]}",
                            "value": float(ls_matrix[r][c]), "prior_sd": float(sd),
                            "sds_out": float(z)})
    if np.isfinite(ls_noise) and ls_noise > 0:
        z = abs(math.log(ls_noise / p.noise_median_nT)) / p.noise_log_sd
        if z > threshold:
            out.append({"sensor": name, "kind": "noise", "parameter": "noise",
                        "value": float(ls_noise), "prior_sd": p.noise_log_sd,
                        "sds_out": float(z)})
    return out


_FIX_KEY = {"offset": "offset_sd_nT", "matrix diagonal": "scale_sd",
            "matrix off-diagonal": "matrix_sd_scale", "noise": "noise_median_nT"}


def _fix_text(c, p, sensor_type, overrides):
    """The fix of one conflict: another sensor type if its prior fits, else a [priors] value."""
    alt = [t for t in SENSOR_TYPES if t != sensor_type]
    for t in alt:
        q = priors_for(t, overrides)
        if c["kind"] == "offset" and abs(c["value"]) / q.offset_sd_nT <= THRESHOLD_SD:
            return f'set sensor_type = "{t}" or [priors] offset_sd_nT = ' \
                   f'{_nice_up(abs(c["value"]) / 2):g}'
        if c["kind"] == "noise" and (abs(math.log(c["value"] / q.noise_median_nT))
                                     / q.noise_log_sd) <= THRESHOLD_SD:
            return f'set sensor_type = "{t}" or [priors] noise_median_nT = ' \
                   f'{_nice_up(c["value"]):g}'
    if c["kind"] == "matrix diagonal" and c.get("units_factor"):
        f = c["units_factor"]
        return (f"the readings are {f:.3g}x {'too small' if f > 1 else 'too large'} for the "
                "field on every axis: check the recording's units (convert --scale-nT, "
                "[acquisition] scale_nT) or [field] total_nT; or set [priors] scale_sd = "
                f"{_nice_up(abs(f - 1.0) / 2):g}")
    key = _FIX_KEY[c["kind"]]
    if c["kind"] == "offset":
        val = _nice_up(abs(c["value"]) / 2)
    elif c["kind"] == "noise":
        val = _nice_up(c["value"])
    elif c["kind"] == "matrix diagonal":
        val = _nice_up(abs(c["value"] - 1.0) / 2 / max(p.matrix_sd_scale, 1e-9))
    else:
        val = _nice_up(p.matrix_sd_scale * c["sds_out"] / 2)
    return f"set [priors] {key} = {val:g}"


def _widen(p, conflicts):
    """Priors widened by the scale hyperparameter's mode, per conflicting kind."""
    from dataclasses import replace

    by = {}
    for c in conflicts:
        by.setdefault(c["kind"], []).append(c["sds_out"])
    new = {}
    taus = {}
    for kind, zs in by.items():
        tau = max(1.0, math.sqrt(float(np.mean(np.square(zs)))))
        taus[kind] = tau
        if kind == "offset":
            new["offset_sd_nT"] = p.offset_sd_nT * tau
        elif kind == "noise":
            new["noise_log_sd"] = p.noise_log_sd * tau
        elif kind == "matrix diagonal":
            # the diagonal's prior sd is sqrt(scale_sd^2 + soft_iron_sd^2) x matrix_sd_scale:
            # widen the scale alone, the off-diagonal entries keep their prior
            sd_d = p.entry_sd()[0] * tau / p.matrix_sd_scale
            new["scale_sd"] = float(np.sqrt(max(sd_d**2 - p.soft_iron_sd**2, p.scale_sd**2)))
        else:
            new["matrix_sd_scale"] = p.matrix_sd_scale * tau
    return replace(p, **new), taus


def resolve_priors(array, ls, x, F, threshold=THRESHOLD_SD):
    """Priors per sensor: the type from the file or the data, widened where in conflict.

    Parameters
    ----------
    array : ArrayConfig
        Its sensors' ``sensor_type`` and ``sensor_type_given``, its ``[priors]``.
    ls : LSResult
        The least-squares seed.
    x : ndarray (N, S, 3)
    F : ndarray (N,)
    threshold : float
        Prior sds out that make a conflict.

    Returns
    -------
    PriorResolution
    """
    _names, ref = array.names, array.ref_index
    overrides = array.priors
    path = getattr(array, "path", None)
    narrowest = min(priors_for(t, overrides, path).offset_sd_nT for t in SENSOR_TYPES)
    det = determined_offsets(x, F, ls, ref, DETERMINED_RATIO * narrowest)
    spread = np.linalg.norm(np.asarray(x, float), axis=2).std(axis=0)
    noise = np.asarray(ls.noise, float).copy()
    if planar_normal(np.asarray(x, float), ref, np.ones(len(x))) is not None:
        # on a planar turn the ellipsoid overfits its free axis and its noise is far too
        # small; across the plane the readings vary by their noise alone. Its offsets and
        # matrix are one of a family that fits alike (the Fisher information at such a
        # degenerate point can still look determined): none of them is judged
        noise = np.fmax(noise, plane_noise(np.asarray(x, float)))
        det[:] = False
    priors, chosen, conflicts, warns = [], {}, [], []
    untyped = [i for i, s in enumerate(array.sensors) if not getattr(s, "sensor_type_given", True)]
    for i in untyped:
        s = array.sensors[i]
        t, scores = choose_sensor_type(ls.offsets[i], float(noise[i]), det[i], overrides,
                                       float(spread[i]))
        chosen[s.name] = {"sensor_type": t, "source": "data",
                          "log_density": {k: round(v, 2) for k, v in scores.items()},
                          "raw_spread_nT": round(float(spread[i]), 1),
                          "offsets_used": ["xyz"[a] for a in range(3) if det[i, a]]}
    group = _one_type([chosen[array.sensors[i].name] for i in untyped])
    for i, s in enumerate(array.sensors):
        if i in untyped:
            t = group
            chosen[s.name]["sensor_type_alone"] = chosen[s.name]["sensor_type"]
            chosen[s.name]["sensor_type"] = t
        else:
            t = s.sensor_type
            chosen[s.name] = {"sensor_type": t, "source": "array file"}
        p = priors_for(t, overrides, path)
        cs = prior_conflicts(s.name, ls.offsets[i], ls.matrices[i], float(noise[i]), p,
                             det[i], i == ref, threshold)
        diag = [c for c in cs if c["kind"] == "matrix diagonal"]
        if len(diag) == 3:
            v = np.array([c["value"] for c in diag])
            if np.all(v > 0) and v.max() / v.min() < 3.0:      # ~one factor on every axis
                for c in diag:
                    c["units_factor"] = float(np.exp(np.mean(np.log(v))))
        if cs:
            p2, taus = _widen(p, cs)
            for c in cs:
                c["fix"] = _fix_text(c, p, t, overrides)
                c["widened_by"] = round(taus[c["kind"]], 3)
                unit = " (log-sd)" if c["kind"] == "noise" else ""
                warns.append(
                    f"prior: sensor {s.name} {c['parameter']} is {c['sds_out']:.1f} prior sd"
                    f"{unit} out ({c['value']:.6g} against sd {c['prior_sd']:.3g}, sensor_type "
                    f"{t!r}): {c['fix']}; the prior was widened {taus[c['kind']]:.2g}x for this "
                    "calibration")
            conflicts += cs
            chosen[s.name]["widened"] = {k: round(v, 3) for k, v in taus.items()}
            p = p2
        chosen[s.name]["priors"] = as_dict(p)
        priors.append(p)
    return PriorResolution(priors=priors, sensor_type_chosen=chosen, conflicts=conflicts,
                           warnings=warns)

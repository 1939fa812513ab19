"""The acceptance specification TOML file (interfaces.md 6): its one home.

``[acceptance] probability`` and a ``[requirements]`` table of limits; every
error names the file, the line and the column. :mod:`bayescal.qa.accept`
evaluates a :class:`Spec` against a calibration's posterior.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from bayescal.errors import InputError
from bayescal.io.textio import TomlLocator, read_toml, toml_error

__all__ = ["DEFAULT_PROBABILITY", "REQUIREMENTS", "Spec", "read_spec", "spec_from_dict"]

#: key -> (what is compared, unit, scope)
REQUIREMENTS = {
    "offset_abs_max_nT": ("|offset| per axis", "nT", "sensor"),
    "scale_error_max": ("|k - 1| per axis", "", "sensor"),
    "nonorthogonality_max_deg": ("|psi|, |theta|, |phi|", "deg", "sensor"),
    "misalignment_max_deg": ("misalignment rotation angle", "deg", "sensor"),
    "noise_nT_max": ("noise sd", "nT", "sensor"),
    "tmi_rms_nT_max": ("calibrated total-field residual RMS", "nT", "sensor"),
    "tensor_rms_nT_per_m_max": ("calibrated uniform-field tensor RMS", "nT/m", "array"),
}
DEFAULT_PROBABILITY = 0.95


@dataclass
class Spec:
    """An acceptance specification: the probability and the limits, in file order."""

    probability: float
    requirements: dict
    path: str | None = None


def _number(v, what, path, loc, table, key):
    if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
        raise toml_error(loc, f"{what} must be a number, got {v!r}", path, table, key=key)
    return float(v)


def spec_from_dict(doc, path=None, text=None, locator=None):
    """Validate a parsed spec document; see :func:`read_spec`.

    Parameters
    ----------
    doc : dict
        The parsed TOML.
    path : str, optional
        The file, for messages.
    text : str, optional
        The TOML text, so that messages name the line and column.
    locator : TomlLocator, optional
        Instead of ``text``.

    Returns
    -------
    Spec
    """
    loc = locator if locator is not None else (TomlLocator(text) if text is not None else None)
    allowed = {"acceptance", "requirements"}
    for k in doc:
        if k not in allowed:
            raise toml_error(loc, f"unknown key {k!r} (allowed: [acceptance], [requirements])",
                             path, k if isinstance(doc[k], dict) else None,
                             key=None if isinstance(doc[k], dict) else k)
    acc = doc.get("acceptance", {})
    if not isinstance(acc, dict):
        raise toml_error(loc, "[acceptance] must be a table", path, key="acceptance")
    for k in acc:
        if k != "probability":
            raise toml_error(loc, f"unknown key {k!r} in [acceptance] (allowed: probability)",
                             path, "acceptance", key=k)
    prob = _number(acc.get("probability", DEFAULT_PROBABILITY), "[acceptance] probability",
                   path, loc, "acceptance", "probability")
    if not 0.0 < prob <= 1.0:
        raise toml_error(loc, f"[acceptance] probability must be > 0 and <= 1, got {prob:g}",
                         path, "acceptance", key="probability")
    req = doc.get("requirements")
    if req is None:
        raise InputError("the spec has no [requirements] table", path)
    if not isinstance(req, dict):
        raise toml_error(loc, "[requirements] must be a table", path, key="requirements")
    out = {}
    for k, v in req.items():
        if k not in REQUIREMENTS:
            raise toml_error(loc, f"unknown key {k!r} in [requirements] (allowed: "
                             f"{', '.join(REQUIREMENTS)})", path, "requirements", key=k)
        x = _number(v, f"[requirements] {k}", path, loc, "requirements", k)
        if x <= 0:
            raise toml_error(loc, f"[requirements] {k} must be > 0, got {x:g}", path,
                             "requirements", key=k)
        out[k] = x
    if not out:
        raise toml_error(loc, "[requirements] is empty: nothing to test", path, "requirements")
    return Spec(probability=prob, requirements=out, path=path)


def read_spec(path):
    """Read and validate an acceptance spec TOML file.

    Raises
    ------
    InputError
        Naming the file, the line and the column for a missing file, bad TOML,
        an unknown key or a bad value (exit status 2).
    """
    path = os.fspath(path)
    doc, loc = read_toml(path, "a spec TOML file")
    return spec_from_dict(doc, path, locator=loc)

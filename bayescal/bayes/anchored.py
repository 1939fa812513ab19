"""The ridge fit of the conditional direction density, anchored at a plausible calibration.

The conditional density (:class:`bayescal.bayes.direction.ConditionalDirections`)
conditions on a fixed statistic of each epoch, its readings under an *anchor*
calibration. Its Jacobian ``J_k`` holds only while the calibrated offset map ``d``
stays inside the anchor's sphere (``|v_k| > vhat_k . d``); an anchor far from the
posterior (on a MEMS cross turned +-10 deg the engine's first centre had every z
offset 200,000 nT, four times the field, off) puts the truth and the mode outside
that support (log density -inf there) and leaves the fit where it lands
(log density -2.6e7 in that case). :func:`anchored_fit` therefore fits the
uniform density first (its mode is biased by a few thousand nT on a partial turn,
well inside the support), anchors the conditional density there, fits it from that
mode, and re-anchors once at the conditional mode (the conditional mode moves by
0.1-0.4 sd between anchors at the truth and 3,000 nT off; method.md section 12).
"""

from __future__ import annotations

import numpy as np

from bayescal.bayes.ridge import RidgeModel, fit
from bayescal.bayes.ridgepath import _exact_cov, ridge_start_fit

__all__ = ["anchored_fit", "with_direction"]


def with_direction(exact, direction, anchor=None, centre=None):
    """The same posterior with another direction density (and anchor, and moments' centre).

    The anchor defaults to the centre, as :class:`~bayescal.bayes.exact.ExactModel` takes it.
    """
    c = (exact.Oc, exact.Mc) if centre is None else centre
    return exact.replaced(centre=c, direction=direction, anchor=c if anchor is None else anchor)


def anchored_fit(model, exact, imp, phi_map, anchors=2):
    """:func:`~bayescal.bayes.ridgepath.ridge_start_fit`, with a conditional model re-anchored.

    Other densities (and a planar turn's model) are fitted as they are. For the
    conditional one: the uniform model's ridge fit from the engine's starts, then
    ``anchors`` times the conditional model anchored (and its moments centred) at the
    last fit's mode and fitted from there. Returns the last fit; its ``ridge.exact`` is
    the anchored model (the density the engine then checks and samples).
    """
    if getattr(model, "planar", False) or getattr(model, "direction", "") != "conditional":
        return ridge_start_fit(model, exact, imp, phi_map)
    rf = ridge_start_fit(with_direction(model, "uniform"), with_direction(exact, "uniform"),
                         imp, phi_map)
    for _ in range(anchors):
        mode = rf.exact_mode()
        o, M, _, _ = rf.ridge.exact.unpack(mode[None])
        if not (np.all(np.isfinite(o)) and np.all(np.isfinite(M))):
            break
        cm = with_direction(model, "conditional", anchor=(o[0], M[0]), centre=(o[0], M[0]))
        with np.errstate(all="ignore"):
            rf2 = fit(RidgeModel(cm, mode), mode, _exact_cov(rf))
            if not np.isfinite(rf2.log_prob(rf2.z_mode[None])[0]):
                break
        rf = rf2
    if rf.ridge.exact.direction != "conditional":
        raise ValueError("the conditional density's fit left its support from every anchor")
    return rf

"""The conditional density's ridge fit: anchored where it is valid, and at its mode."""

from __future__ import annotations

import numpy as np
import pytest

from bayescal.bayes.anchored import anchored_fit
from bayescal.bayes.direction import whitened_mode
from bayescal.bayes.exact import ExactModel
from bayescal.bayes.importance import ImportanceResult
from bayescal.bayes.priors import priors_for
from bayescal.io.arrayfile import read_array
from bayescal.simulate import draw_errors, simulate


@pytest.fixture(scope="module")
def cross(request):
    return read_array(request.config.rootpath / "data" / "cross4-demo.toml")


def test_conditional_fit_reaches_the_mode_from_a_centre_far_off(cross):
    """From a centre with every z offset four fields off (the engine's first centre on a MEMS
    cross turned +-10 deg), the fit ends at the mode BFGS finds from the truth."""
    rng = np.random.default_rng(7)
    errors = draw_errors(4, cross.ref_index, "mems", noise_nT=None, rng=rng, ranges="mems")
    noise = np.array([e.noise_nT for e in errors])
    s = simulate(cross, n=300, noise_nT=noise, attitudes="tilt30", seed=7, errors=errors,
                 tilt_deg=10.0)
    x, t = s.recording.stacked(cross.names), s.truth
    F0 = cross.field.total()
    far = t.offsets + np.array([0.0, 0.0, 4.0 * F0])
    ex = ExactModel(x, np.full(len(x), F0), cross.ref_index, (far, t.matrices), True,
                    (F0, cross.field.sd_nT), [priors_for("mems")] * 4, direction="conditional")
    th_true = ex.pack(t.offsets, t.matrices, noise, F0)
    assert not np.isfinite(ex.log_prob(th_true[None])[0])   # outside the far anchor's support
    z0 = np.zeros(0)
    imp = ImportanceResult(np.zeros((0, ex.ndim)), z0, z0, z0, np.inf, 0.7, 0.0, 0)
    rf = anchored_fit(ex, ex, imp, np.r_[np.log(noise), F0])
    assert rf.ridge.exact.direction == "conditional"
    lp_fit = rf.log_prob(rf.z_mode[None])[0]
    z_true = rf.z_of(rf.ridge.from_exact(th_true[None]))[0]
    assert np.isfinite(rf.log_prob(z_true[None])[0])
    z_mode = whitened_mode(rf.log_prob, z_true, np.eye(len(z_true)))
    assert rf.log_prob(z_mode[None])[0] - lp_fit < 1.0
    assert rf.grad_norm < 0.5
    # the truth within the posterior's reach of the fit (chi^2 with 50 dof: ~7 +- 1 units)
    assert np.linalg.norm(z_true - rf.z_mode) < 12.0

"""What an unconverged run says about its intervals: the unsettled parameters, the mode gap."""

from __future__ import annotations

import numpy as np
import pytest

from bayescal.bayes.engine import sample_posterior
from bayescal.bayes.sampler import SamplerResult, _diagnostics, unsettled, unsettled_warnings
from bayescal.calib.twostage import calibrate_ls
from bayescal.io.arrayfile import read_array
from bayescal.simulate import simulate

NAMES = ["offset[s1,z]", "offset[s2,z]", "matrix[s1,xx]", "log_noise[s1]", "field"]


def _draws(shifted, rng):
    """4 chains of 300 draws of NAMES; the chains of ``shifted`` have means 3 sds apart."""
    d = rng.standard_normal((4, 300, len(NAMES)))
    for j in shifted:
        d[:, :, j] += 3.0 * np.arange(4)[:, None]
    return d


def _result(draws, gap):
    return SamplerResult(draws=draws, log_prob=np.zeros(draws.shape[:2]), converged=False,
                         rhat_max=2.0, ess_bulk_min=10.0, ess_tail_min=10.0, mcse_rel_max=1.0,
                         tau_max=50.0, steps=200, burn=40, thin=1, acceptance=0.1, seconds=1.0,
                         worst=NAMES[0], mode_gap=gap)


def test_unsettled_names_the_disagreeing_parameters():
    rng = np.random.default_rng(0)
    n, groups = unsettled(_draws([0, 1, 4], rng), NAMES)
    assert n == 3 and groups == "offset[*,z] (2), field"
    assert unsettled(_draws([], rng), NAMES)[0] == 0


def test_unsettled_warnings_say_what_to_distrust():
    rng = np.random.default_rng(1)
    w = unsettled_warnings(_result(_draws([3], rng), 250.0), NAMES, planar=True)
    assert len(w) == 2 and all(s.startswith("undetermined: ") for s in w)
    assert "did not find the posterior's mode" in w[0] and "planar turn" in w[0]
    assert "1 of 5 parameters: log_noise[*] (1)" in w[1]
    # settled chains and walkers that stay below the fit's mode: nothing to say
    assert unsettled_warnings(_result(_draws([], rng), 0.5), NAMES, planar=True) == []


@pytest.fixture(scope="module")
def cross(request):
    return read_array(request.config.rootpath / "data" / "cross4-demo.toml")


def test_cut_short_planar_run_names_what_is_unsettled(cross):
    """emcee on a planar turn stopped after 200 steps: the warnings match the draws' R-hat,
    and a fit that found the mode raises no mode alarm."""
    s = simulate(cross, n=300, noise_nT=1.0, attitudes="planar", seed=4)
    x = s.recording.stacked(cross.names)
    F = np.full(len(x), cross.field.total())
    post = sample_posterior(x, F, cross, calibrate_ls(x, F, 0, cross.names), seed=1,
                            path="mcmc", max_steps=200, max_seconds=20)
    d = post.diagnostics
    assert d["posterior_path"] == "mcmc" and d["field_model"] == "planar"
    assert np.isfinite(d["mode_gap"]) and d["mode_gap"] < 10.0
    C = post.chains
    v = post.values
    cols = [np.log(v["noise_nT"]), v["field_total_nT"][:, None], v["offset_nT"].reshape(
        len(v["noise_nT"]), -1), v["matrix"].reshape(len(v["noise_nT"]), -1)]
    draws = np.concatenate(cols, axis=1)
    draws = draws.reshape(C, -1, draws.shape[1])
    rhat = _diagnostics(draws)[0]
    n_bad = int(np.sum(rhat > 1.1))
    said = [w for w in post.warnings if w.startswith("undetermined: the walkers disagree")]
    if d["converged"]:
        assert n_bad == 0 and not said
    else:
        assert (n_bad > 0) == bool(said)
        if said:
            assert f"on {n_bad} of " in said[0]

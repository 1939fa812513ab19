"""Prior-data conflict: the sensor type chosen from the data, conflicts named, priors widened."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from bayescal.bayes.conflict import choose_sensor_type, resolve_priors
from bayescal.bayes.priors import priors_for
from bayescal.calib.twostage import calibrate_ls
from bayescal.pipeline import calibrate
from bayescal.simulate import simulate


def _untyped(array):
    a = copy.deepcopy(array)
    for s in a.sensors:
        s.sensor_type_given = False
    return a


def _seed(array, kind, attitudes="sphere", n=600, seed=2):
    sim = simulate(array, n=n, noise_nT=None, attitudes=attitudes, seed=seed, ranges=kind)
    x = sim.recording.stacked(array.names)
    F = np.full(len(x), array.field.total())
    return sim, x, F, calibrate_ls(x, F, array.ref_index, array.names)


@pytest.mark.parametrize("kind", ["fluxgate", "mems"])
def test_sensor_type_chosen_from_the_data(cross_array, kind):
    a = _untyped(cross_array)
    _, x, F, ls = _seed(a, kind)
    res = resolve_priors(a, ls, x, F)
    assert {v["sensor_type"] for v in res.sensor_type_chosen.values()} == {kind}
    assert all(v["source"] == "data" and v["offsets_used"] == ["x", "y", "z"]
               for v in res.sensor_type_chosen.values())
    assert not res.conflicts


def test_planar_turn_judged_by_noise_alone(cross_array):
    """A planar turn leaves the ellipsoid degenerate: no offset is used, and none conflicts."""
    a = _untyped(cross_array)
    _, x, F, ls = _seed(a, "fluxgate", attitudes="planar", n=1000)
    assert np.max(np.abs(ls.offsets)) > 3000          # the degenerate seed is far out
    res = resolve_priors(a, ls, x, F)
    assert all(v["sensor_type"] == "fluxgate" and v["offsets_used"] == []
               for v in res.sensor_type_chosen.values())
    assert not res.conflicts


@pytest.mark.parametrize("seed", [2, 3, 4])
def test_planar_mems_seed_never_conflicts(cross_array, seed):
    """MEMS-sized errors on a planar turn: the degenerate ellipsoid's Fisher information can
    look determined for one sensor (seeds 2-4 of this cross did: 4-8 false conflicts, priors
    widened up to 37x, which the free matrix column then wandered over); none is judged."""
    a = _untyped(cross_array)
    _, x, F, ls = _seed(a, "mems", attitudes="planar", n=3000, seed=seed)
    res = resolve_priors(a, ls, x, F)
    assert not res.conflicts and not res.warnings
    assert all(v["sensor_type"] == "mems" and v["offsets_used"] == []
               for v in res.sensor_type_chosen.values())


def test_given_type_in_conflict_is_named_with_its_fix_and_widened(cross_array):
    a = copy.deepcopy(cross_array)                    # says fluxgate; the sensors are MEMS
    _, x, F, ls = _seed(a, "mems")
    res = resolve_priors(a, ls, x, F)
    assert all(v["source"] == "array file" for v in res.sensor_type_chosen.values())
    off = [c for c in res.conflicts if c["kind"] == "offset"]
    assert off and all(c["sds_out"] > 4 for c in off)
    w = [m for m in res.warnings if m.startswith("prior: sensor s1 offset")]
    assert w and 'set sensor_type = "mems"' in w[0] and "prior sd out" in w[0]
    # widened: the seed's offsets now sit within ~2 prior sds
    for i, p in enumerate(res.priors):
        assert np.sqrt(np.mean((ls.offsets[i] / p.offset_sd_nT) ** 2)) <= 1.01


def test_choose_sensor_type_scores():
    t, sc = choose_sensor_type(np.array([200.0, -150, 90]), 0.8, np.ones(3, bool))
    assert t == "fluxgate" and sc["fluxgate"] > sc["mems"]
    t, _ = choose_sensor_type(np.array([25000.0, -4000, 9000]), 250.0, np.ones(3, bool))
    assert t == "mems"
    t, _ = choose_sensor_type(np.array([1e6, 1e6, 1e6]), 0.5, np.zeros(3, bool))
    assert t == "fluxgate"                             # undetermined offsets are not used


def test_mems_without_sensor_type_calibrates_right(cross_array):
    """MEMS-sized errors (10,000s of nT, 100s of nT noise), no sensor_type: right answer."""
    a = _untyped(cross_array)
    sim = simulate(a, n=600, noise_nT=300.0, attitudes="sphere", seed=4, ranges="mems")
    cal, _ = calibrate(sim.recording, a, seed=0, max_seconds=60)
    d = cal.diagnostics
    assert {v["sensor_type"] for v in d["sensor_type_chosen"].values()} == {"mems"}
    assert d["prior_conflicts"] == []
    z = [(cal.sensors[s]["offset_nT"]["mean"][k] - sim.truth.offsets[i, k])
         / cal.sensors[s]["offset_nT"]["sd"][k] for i, s in enumerate(cal.names) for k in range(3)]
    assert np.sqrt(np.mean(np.square(z))) < 2.0
    assert np.max(np.abs(sim.truth.offsets)) > 5000


def test_defaults_contain_the_hardware_ranges():
    from bayescal.simulate import HARDWARE_RANGES

    for kind, r in HARDWARE_RANGES.items():
        p = priors_for(kind)
        assert (r.bias_nT + r.hard_iron_nT) <= 2.5 * p.offset_sd_nT
        assert r.scale <= 2 * p.scale_sd and r.nonorth_deg <= 2 * p.nonorth_sd_deg
        lo, hi = np.log(np.array(r.noise_nT) / p.noise_median_nT) / p.noise_log_sd
        assert -2 <= lo and hi <= 2


def test_raw_spread_beyond_any_fluxgate_makes_it_mems():
    """A degenerate seed (tilt, MEMS noise) says 8 nT of noise; the raw |x| spread overrules."""
    t, _ = choose_sensor_type(np.array([1.5e5, -1.3e5, -5.6e6]), 8.5, np.zeros(3, bool),
                              raw_spread_nT=5665.0)
    assert t == "mems"
    t, _ = choose_sensor_type(np.array([200.0, 0, 0]), 1.0, np.ones(3, bool), raw_spread_nT=900.0)
    assert t == "fluxgate"

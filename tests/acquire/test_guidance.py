"""The guidance numerics (bayescal.acquire.guidance, guidespec) against known truth."""

from __future__ import annotations

import runpy
from pathlib import Path

import numpy as np
import pytest

from bayescal.acquire.fakedevice import TurningArray, _axis_matrix, load_array, simulate_readings
from bayescal.acquire.guidance import (
    direction_label,
    fast_posterior,
    guide,
    instruction,
    predict_sd,
    sphere_grid,
)
from bayescal.bayes.priors import priors_for
from bayescal.calib.geometry import split_rotation_upper
from bayescal.qa.accept import read_spec, spec_from_dict

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def setup():
    arr = load_array()
    return arr, priors_for(arr.sensor_type, arr.priors, arr.path), arr.field.total()


def truth(arr, seed):
    """The true (O, U) per sensor of the fake device's array of this seed, as (S, 9)."""
    ta = TurningArray(arr, seed=seed)
    out = []
    for C, O in zip(ta.C, ta.O, strict=True):
        _, U = split_rotation_upper(np.linalg.inv(C))
        out.append(np.concatenate([O, U[np.triu_indices(3)]]))
    return np.array(out), ta


def test_fast_posterior_recovers_truth_with_honest_sd(setup):
    arr, p, F = setup
    true, ta = truth(arr, seed=4)
    x = simulate_readings(arr, 3000, 50, seed=4, attitudes="sphere")
    post = fast_posterior(x, F, p)
    z = (post.mean - true) / post.sd
    assert post.fitted and np.max(np.abs(z)) < 4.5, np.round(z, 1)
    assert 0.2 < np.std(z) < 1.6  # neither over- nor under-confident
    np.testing.assert_allclose(post.noise, ta.sigma, rtol=0.1)
    # a uniform sphere of random attitudes: every parameter as good as the sphere's expectation
    infl = post.inflation()
    assert np.all((infl > 0.8) & (infl < 1.3)), np.round(infl, 2)


def test_planar_turn_is_flagged_and_guided_out_of_the_plane(setup):
    arr, p, F = setup
    x = simulate_readings(arr, 1500, 50, seed=3, attitudes="planar")
    g = guide(x, F, p, arr.names)
    assert g.posterior.inflation().max() > 100  # the turn axis is undetermined
    assert "U_" in g.target.name and g.instruction != "hold still here"
    assert abs(g.best[2] - g.current[2]) > 0.05  # leave the cone of the planar turn
    assert g.sd_best < 0.5 * g.sd_now and g.sd_best < g.sd_here


def test_rank_one_forecast_matches_the_refit(setup):
    """k epochs at the advised attitude give the sd that was forecast (within 15 %)."""
    arr, p, F = setup
    _, ta = truth(arr, seed=5)
    x = simulate_readings(arr, 800, 50, seed=5, attitudes="tilt30")
    g = guide(x, F, p, arr.names, k=200)
    s = g.target.sensor
    rng = np.random.default_rng(0)
    b = F * g.best  # the field at the advised attitude, array frame; every sensor sees it
    extra = np.einsum("sij,j->si", ta.C, b)[None] + ta.O[None] + rng.normal(size=(200, 4, 3))
    post = fast_posterior(np.concatenate([x, extra]), F, p, previous=g.posterior)
    actual = float(np.sqrt(g.target.a @ post.cov[s] @ g.target.a))
    assert actual == pytest.approx(g.sd_best, rel=0.15)
    worst = np.max(predict_sd(g.posterior, s, g.target.a, sphere_grid(), 200))
    assert g.sd_best < 0.8 * worst  # the choice matters


def test_instruction_words_do_what_they_say():
    down = np.array([0.0, 0.0, 1.0])
    assert instruction(down, down) == "hold still here"
    d = np.array([1.0, 0.0, 1.0]) / np.sqrt(2)
    assert instruction(down, d) == "tilt the +x arm down ~45 deg"
    assert instruction(down, -down) == "turn the array upside down (-z down)"
    assert instruction(down, [0.1, 0.0, -1.0]).startswith("turn the array upside down")
    assert "towards magnetic north" in instruction(down, d, inclination_deg=20.0)
    assert direction_label([0.7, -0.7, 0.1]) == "+x-y"
    # tilting the named arm towards the field by the angle brings the field to the advised
    # direction in the array frame (the fake device's turning, done by hand)
    rng = np.random.default_rng(1)
    for _ in range(20):
        c, d = (v / np.linalg.norm(v) for v in rng.normal(size=(2, 3)))
        angle = np.arccos(np.clip(c @ d, -1, 1))
        if not np.radians(20) < angle < np.radians(130):
            continue
        t = d - (c @ d) * c
        axis = np.cross(t, c) / np.linalg.norm(np.cross(t, c))
        # arm t turns towards the field c: in the array frame the field turns towards t
        new = _axis_matrix(axis, -angle) @ c
        np.testing.assert_allclose(new, d, atol=1e-9)
        words = instruction(c, d)
        assert words.startswith(f"tilt the {direction_label(t)} ")


def test_spec_forecast_target_and_pass(setup):
    arr, p, F = setup
    spec = read_spec(ROOT / "data" / "acceptance-spec.toml")
    x = simulate_readings(arr, 1500, 50, seed=3, attitudes="sphere")
    g = guide(x, F, p, arr.names, spec=spec)
    assert g.spec.passes and g.target.requirement in ("offset_abs_max_nT", "scale_error_max",
                                                       "nonorthogonality_max_deg")
    assert "predicted to PASS" in g.spec.summary()
    tensor = [r for r in g.spec.requirements if r.key == "tensor_rms_nT_per_m_max"]
    assert tensor and tensor[0].probability is None
    # a planar turn: the prior alone would let the loose spec pass; the coverage does not
    planar = simulate_readings(arr, 1500, 50, seed=3, attitudes="planar")
    gp = guide(planar, F, p, arr.names, spec=spec)
    assert not gp.spec.passes and not gp.spec.covered and "coverage" in gp.spec.summary()
    # a limit below the truth fails for sure and is not the target; an undecided one is
    true, _ = truth(arr, seed=3)
    worst_offset = float(np.abs(true[:, :3]).max())
    tight = spec_from_dict({"acceptance": {"probability": 0.95}, "requirements": {
        "offset_abs_max_nT": worst_offset * 0.5, "nonorthogonality_max_deg": 1.0}})
    g = guide(x, F, p, arr.names, spec=tight)
    off = g.spec.requirements[0]
    assert not g.spec.passes and off.probability < 0.05 and "for sure" in off.note
    assert g.target.requirement == "nonorthogonality_max_deg"


def test_guided_reaches_the_target_in_fewer_samples_than_sphere_or_planar(setup):
    """A small version of scripts/bench_guidance.py (one seed)."""
    arr = setup[0]
    bench = runpy.run_path(str(ROOT / "scripts" / "bench_guidance.py"), run_name="bench")
    n = {s: bench["run"](s, arr, seed=1, rate=50, goal=300, max_samples=2500)[0]
         for s in ("guided", "words", "sphere", "planar")}
    assert n["guided"] is not None and n["sphere"] is not None, n
    assert n["guided"] < n["sphere"] and n["planar"] is None, n
    # an operator who only hears the words (rounded labels and angles) does as well
    assert n["words"] is not None and n["words"] < n["sphere"], n


def test_decimated_rows_standing_for_all_give_the_same_sd(setup):
    """The live worker's decimation (n_total) is checked against the full fit."""
    arr, p, F = setup
    x = simulate_readings(arr, 4000, 50, seed=6, attitudes="smooth")
    full = fast_posterior(x, F, p)
    part = fast_posterior(x[::10], F, p, n_total=len(x))
    assert part.n == full.n == 4000
    np.testing.assert_allclose(part.sd, full.sd, rtol=0.15)
    np.testing.assert_allclose(part.mean[:, :3], full.mean[:, :3], atol=4 * full.sd[:, :3].max()
                               * np.sqrt(10))
    big = fast_posterior(x, F, p, max_info=500)  # the strided information of a long session
    np.testing.assert_allclose(big.sd, full.sd, rtol=0.15)

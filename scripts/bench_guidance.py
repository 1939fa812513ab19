#!/usr/bin/env python3
"""Benchmark: samples needed to reach a target sd, guided acquisition vs unguided turns.

The fake device's array (``bayescal.acquire.fakedevice``, the demo cross, 1 nT
noise) is turned four ways, at ``--rate`` samples per second, and after every
second of samples the fast posterior (:func:`bayescal.acquire.guidance.fast_posterior`)
tells how well every parameter of every sensor is known:

- ``guided``: a :class:`~bayescal.acquire.fakedevice.TurningArray` that turns
  (at ``--speed`` deg/s, with a wandering hand) towards the attitude the guidance
  advises, updated once a second (what ``bayescal acquire`` does live);
- ``words``: the same, but the operator only hears the words ("tilt the +x
  arm down ~40 deg", labels rounded to the 26 axis, edge and corner
  directions, angles to 5 deg) and does what they say;
- ``sphere``: an operator turning smoothly through random attitudes over the
  whole sphere, unguided (the fake device's ``smooth`` mode);
- ``random``: every sample at an independent uniformly random attitude (an
  ideal that no hand can do; the reference);
- ``planar``: headings only (a turn on a table).

The target: every parameter (offsets, matrix entries) of every sensor known at
least as well as ``--goal`` samples spread uniformly over the whole sphere would
know it (its sd at most :func:`~bayescal.acquire.guidance.sphere_sd` of
``--goal`` epochs). Reported: the samples each needs (median and range over the
seeds; ``>N`` when not reached in ``--max-samples``), and for the guided runs the
check of the rank-one forecast: the target's sd one update later over the sd
that was forecast for it. Every random thing takes the seed::

    python scripts/bench_guidance.py [--seeds 5] [--rate 50] [--goal 600]
"""

from __future__ import annotations

import argparse
import re
import sys
import time

import numpy as np

from bayescal.acquire.fakedevice import TurningArray, load_array, simulate_readings
from bayescal.acquire.guidance import fast_posterior, guide, sphere_sd
from bayescal.bayes.priors import priors_for

STRATEGIES = ("guided", "words", "sphere", "random", "planar")
_WORDS = re.compile(r"tilt the (\S+) \S+ \S+(?: \S+ \S+)? ~(\d+) deg|\((\S+) ")


def vector_of(label):
    """The unit vector of a label such as ``+x``, ``+x-z``, ``-x+y+z``."""
    v = np.zeros(3)
    for sign, axis in re.findall(r"([+-])([xyz])", label):
        v["xyz".index(axis)] = 1.0 if sign == "+" else -1.0
    return v / np.linalg.norm(v)


def follow_words(words, current):
    """The field direction an operator reaches by doing what ``words`` say (array frame).

    "tilt the L arm down ~A deg": the arm L comes A deg round towards the field, so
    the field turns A deg from where it is towards L; "turn the array over (L down)":
    the field along L; "hold still here": where it is.
    """
    m = _WORDS.search(words)
    if m is None:
        return current
    if m.group(1):
        t = vector_of(m.group(1))
        t = t - (t @ current) * current
        if not np.linalg.norm(t) > 1e-9:
            return current
        t /= np.linalg.norm(t)
        a = np.radians(float(m.group(2)))
        return np.cos(a) * current + np.sin(a) * t
    return vector_of(m.group(3))


def worst_ratio(post, goal, noise):
    """max over sensors and parameters of sd / (uniform-sphere sd of ``goal`` epochs)."""
    return float(np.max(post.sd / sphere_sd(goal, noise, post.F)))


def run(strategy, arr, seed, rate, goal, max_samples, noise_nT=1.0, speed=90.0):
    """Samples until the goal is reached (None if not), and the forecast checks."""
    p = priors_for(arr.sensor_type, arr.priors, arr.path)
    F = arr.field.total()
    per = int(rate)
    checks = []
    if strategy in ("guided", "words"):
        ta = TurningArray(arr, seed=seed, noise_nT=noise_nT, rate=rate, speed_deg_s=speed)
        noise = ta.sigma
        chunks, g, pending = [], None, None
        while sum(len(c) for c in chunks) < max_samples:
            chunks.append(ta.step(per))
            x = np.concatenate(chunks)
            g = guide(x, F, p, arr.names, arr.ref_index, previous=g, k=2 * per,
                      inclination_deg=arr.field.inclination_deg, seed=seed)
            if pending is not None and g.posterior.fitted and strategy == "guided":
                s, a, predicted = pending
                actual = float(np.sqrt(a @ g.posterior.cov[s] @ a))
                checks.append(actual / predicted)
            if worst_ratio(g.posterior, goal, noise) <= 1.0:
                return len(x), checks
            ta.set_target(g.best if strategy == "guided"
                          else follow_words(g.instruction, ta.field_direction()))
            # what the forecast said for ``per`` epochs at the best attitude (checked next time)
            from bayescal.acquire.guidance import predict_sd

            pending = (g.target.sensor, g.target.a,
                       float(predict_sd(g.posterior, g.target.sensor, g.target.a,
                                        g.best[None], per)[0]))
        return None, checks
    kind = {"sphere": "smooth", "random": "sphere", "planar": "planar"}[strategy]
    x_all = simulate_readings(arr, max_samples, rate, seed, kind, noise_nT)
    noise = np.full(x_all.shape[1], noise_nT)
    post = None
    for n in range(per, max_samples + 1, per):
        post = fast_posterior(x_all[:n], F, p, previous=post, ref_index=arr.ref_index)
        if worst_ratio(post, goal, noise) <= 1.0:
            return n, checks
    return None, checks


def main(argv=None):
    """Run the benchmark and print a table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--goal", type=int, default=600,
                    help="target: as good as this many samples over the whole sphere")
    ap.add_argument("--max-samples", type=int, default=6000)
    ap.add_argument("--strategies", default=",".join(STRATEGIES))
    ap.add_argument("--speed", type=float, default=90.0,
                    help="how fast the guided operator turns, deg/s (the unguided smooth turn "
                         "averages about 85 deg/s)")
    args = ap.parse_args(argv)
    arr = load_array()
    F = arr.field.total()
    sd = sphere_sd(args.goal, np.ones(1), F)[0]
    print(f"array {arr.name}, 1 nT noise, {args.rate:g} samples/s, guidance once a second")
    print(f"target: every parameter's sd <= that of {args.goal} samples over the whole sphere "
          f"(offsets {sd[0]:.3g} nT, U diagonal {sd[3] * 1e6:.3g} ppm, U off-diagonal "
          f"{sd[4] * 1e6:.3g} ppm)")
    print(f"{'strategy':<8} {'median':>8} {'min':>6} {'max':>6}  samples per seed")
    for strategy in args.strategies.split(","):
        t0 = time.perf_counter()
        ns, checks = [], []
        for seed in range(args.seeds):
            n, c = run(strategy, arr, seed, args.rate, args.goal, args.max_samples,
                       speed=args.speed)
            ns.append(n)
            checks += c
        vals = np.array([args.max_samples + 1 if n is None else n for n in ns], float)
        med = np.median(vals)
        txt = lambda v: f">{args.max_samples}" if v > args.max_samples else f"{v:.0f}"  # noqa: E731
        print(f"{strategy:<8} {txt(med):>8} {txt(vals.min()):>6} {txt(vals.max()):>6}  "
              f"{' '.join(txt(v) for v in vals)}   ({time.perf_counter() - t0:.1f} s)")
        if checks:
            c = np.array(checks)
            print(f"         forecast check: target sd one update later / forecast sd: median "
                  f"{np.median(c):.2f}, 10-90 % {np.quantile(c, 0.1):.2f}-"
                  f"{np.quantile(c, 0.9):.2f} ({len(c)} updates)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Richer sensor models chosen by PSIS-LOO: the numbers of issue 10's "Must show".

1. Simulated unmodelled axis nonlinearity (~50 nT, noise 2 nT, one fluxgate
   turned by hand through the sphere, N epochs, K seeds): how often the
   nonlinearity term is chosen, and the coverage of 90 % intervals of the offset
   and the matrix entries under the seed paper's model and under the chosen one.
   With ``--calibrate`` the first seeds also run ``bayescal.calibrate`` end to
   end (``misfit`` warning, epochs called spikes).
2. The MagNav fluxgate segment (aircraft, ``F_ref``): residual and its lag-1
   autocorrelation with and without the platform (eddy-current) terms, beside
   a plain 18-term Tolles-Lawson least-squares fit of the same segment.
3. With ``--array-seeds K``: the 4-sensor cross with a 50 nT nonlinearity on
   sensor s3, calibrated with ``--models base`` and ``auto`` (s3's model chosen
   because its checks find a misfit, the array posterior sampled again with its
   nonlinearity subtracted, plug-in): s3's residual, noise and the share of its
   offsets' 90 % intervals holding the truth.

Usage::

    python scripts/bench_models.py [--seeds 20] [--n 1500] [--calibrate 3] [--array-seeds 5]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests", "bayes"))
sys.path.insert(0, os.path.join(ROOT, "tests"))

from test_selection import F0, _start, one_sensor  # noqa: E402

from bayescal.bayes.priors import priors_for  # noqa: E402
from bayescal.bayes.selection import select_model, sensor_posterior  # noqa: E402
from bayescal.bayes.sensor_model import ModelSpec, SensorModel  # noqa: E402

IU = np.triu_indices(3)


def _covered(draws_o, draws_u, O, U, level=0.9):
    lo, hi = 50 * (1 - level), 50 * (1 + level)
    qo = np.percentile(draws_o, [lo, hi], axis=0)
    qu = np.percentile(draws_u[:, IU[0], IU[1]], [lo, hi], axis=0)
    return np.concatenate([(qo[0] <= O) & (O <= qo[1]), (qu[0] <= U[IU]) & (U[IU] <= qu[1])])


def nonlinearity_study(seeds, n, calibrate_first):
    pri = priors_for("fluxgate")
    rows, chosen = [], 0
    t0 = time.perf_counter()
    for k in range(seeds):
        data, O, U = one_sensor(n=n, noise=2.0, nonlin=50.0, seed=100 + k)
        base = SensorModel(ModelSpec(), data, pri, (F0, 20.0))
        o, u, s = _start(data)
        pb = sensor_posterior(base, base.pack(o, u, noise=s), seed=k)
        qb = base.unpack(pb.draws)
        sel = select_model(data, pri, (F0, 20.0), (o, u, s), seed=k, max_terms=2)
        qc = sel.posterior.model.unpack(sel.posterior.draws)
        chosen += "nonlinearity" in sel.chosen.terms
        rows.append((_covered(qb["offset"], qb["upper"], O, U),
                     _covered(qc["offset"], qc["upper"], O, U), sel.chosen.name))
    cb = np.mean([r[0] for r in rows])
    cc = np.mean([r[1] for r in rows])
    print(f"## Simulated axis nonlinearity (50 nT, noise 2 nT, {n} epochs, {seeds} seeds, "
          f"{time.perf_counter() - t0:.0f} s)\n")
    print("| model | 90 % intervals holding the truth (offsets + matrix, "
          f"{9 * seeds} intervals) |\n|---|---|")
    print(f"| seed paper's (base) | {100 * cb:.1f} % |")
    print(f"| chosen by PSIS-LOO | {100 * cc:.1f} % |")
    print(f"\nnonlinearity chosen in {chosen} of {seeds}; chosen models: "
          + ", ".join(sorted({r[2] for r in rows})) + "\n")
    for k in range(calibrate_first):
        _calibrate_end_to_end(n, 100 + k)


def _calibrate_end_to_end(n, seed):
    """``bayescal.calibrate`` on the simulated sensor: warnings and spikes."""
    from bayescal import calibrate
    from bayescal.io.arrayfile import array_from_dict
    from bayescal.io.recording import Recording

    data, _, _ = one_sensor(n=n, noise=2.0, nonlin=50.0, seed=seed)
    array = array_from_dict({"name": "nl", "sensor_type": "fluxgate",
                             "field": {"total_nT": F0, "sd_nT": 20.0},
                             "sensors": [{"name": "s1", "position_m": [0.0, 0.0, 0.0]}]})
    rec = Recording(t=data.t, fields={"s1": data.x}, f_ref=data.F.copy())
    run = calibrate(rec, array, method="bayes", seed=seed, max_seconds=120)
    cal = run.calibration
    spikes = cal.diagnostics.get("robust", {}).get("downweighted_epochs", 0)
    misfit = [w for w in cal.warnings if w.startswith("misfit")]
    print(f"- calibrate, seed {seed}: model {cal.diagnostics.get('chosen_model', 'base')}, "
          f"spikes {spikes} of {n} ({100 * spikes / n:.2f} %), misfit warning: "
          f"{'yes' if misfit else 'no'}")


def _lag1(r):
    r = r - r.mean()
    return float(np.sum(r[1:] * r[:-1]) / np.sum(r * r))


def tolles_lawson_matrix(x, t):
    """The 18 Tolles-Lawson terms from a vector magnetometer: permanent, induced, eddy."""
    B = np.linalg.norm(x, axis=1)
    c = x / B[:, None]
    dc = np.gradient(c, t, axis=0)
    perm = c
    ind = np.column_stack([B * c[:, i] * c[:, j] for i in range(3) for j in range(i, 3)])
    eddy = np.column_stack([B * c[:, i] * dc[:, j] for i in range(3) for j in range(3)])
    return np.column_stack([perm, ind, eddy])


def magnav_study():
    real = os.path.join(os.path.dirname(ROOT), "shared", "data", "real",
                        "fluxgate_magnav_sgl2020", "TL_segment_fluxA_mag1.csv")
    if not os.path.exists(real):
        print("(MagNav segment not found beside the repository: skipped)")
        return
    from bayescal.bayes.choose import sensor_data
    from bayescal.calib.ellipsoid import fit_ellipsoid
    from bayescal.io.convert import convert_file

    conv = convert_file(real, preset="magnav")
    rec = conv.recording
    names = ["s1"] if "s1" in rec.fields else list(rec.fields)
    F = np.asarray(rec.f_ref, float)
    data = sensor_data(rec, names, 0, F, True, 100.0)
    ls = fit_ellipsoid(data.x, F)
    # this fluxgate's offsets (~3000 nT: the aircraft's own field) are far outside a bench
    # fluxgate's prior: use the array file's sensor type unless the priors module chose one
    pri = priors_for(os.environ.get("BAYESCAL_MAGNAV_PRIOR", "mems"))
    print("## MagNav fluxgate segment (1000 epochs at 10 Hz, F_ref)\n")
    print("| model | residual rms (nT) | lag-1 autocorrelation | elpd (PSIS-LOO) |")
    print("|---|---|---|---|")
    with tempfile.TemporaryDirectory():
        sel = select_model(data, pri, (float(np.mean(F)), 100.0), (ls.offset, ls.upper, ls.noise),
                           seed=0, max_terms=3, loo_epochs=1000, fit_epochs=1000)
    elpd = {r["model"]: r["elpd"] for r in sel.table}
    specs = [ModelSpec(), ModelSpec(("eddy",)), ModelSpec(fref_offset=True),
             ModelSpec(("eddy",), fref_offset=True)]
    for spec in [*specs, *([sel.chosen] if sel.chosen not in specs else [])]:
        m = SensorModel(spec, data, pri, (float(np.mean(F)), 100.0))
        starts = [m.pack(ls.offset, ls.upper, noise=ls.noise),
                  m.pack(np.zeros(3), np.eye(3), noise=ls.noise)]
        modes = [m.fit_map(t0)[0] for t0 in starts]
        p = m.unpack(modes[int(np.argmax(m.log_prob(np.array(modes))))][None])
        d, _ = m.displacement(p)
        r = d[0]
        e = elpd.get(spec.name)
        tag = " (chosen)" if spec == sel.chosen else ""
        print(f"| {spec.name}{tag} | {np.sqrt(np.mean(r**2)):.2f} | {_lag1(r):.3f} | "
              + (f"{e:.0f} |" if e is not None else "- |"))
    A = tolles_lawson_matrix(data.x, data.t)
    y = F - np.linalg.norm(data.x, axis=1)
    A1 = np.column_stack([A, np.ones(len(A))])
    coef, *_ = np.linalg.lstsq(A1, y, rcond=None)
    r = y - A1 @ coef
    print(f"| plain Tolles-Lawson least squares (18 terms + constant) | "
          f"{np.sqrt(np.mean(r**2)):.2f} | {_lag1(r):.3f} | - |")
    print(f"\nchosen by PSIS-LOO: {sel.chosen.name}; least-squares ellipsoid fit (no prior): "
          f"{ls.rms:.2f} nT\n")


def array_study(seeds, n=1000):
    """A 4-sensor cross with a 50 nT nonlinearity on s3: base, plug-in terms, --models auto."""
    from bayescal import calibrate
    from bayescal.io.arrayfile import read_array
    from bayescal.simulate import simulate

    arr = read_array(os.path.join(ROOT, "data", "cross4-demo.toml"))
    import bayescal.bayes.termspread as ts

    out = {"base": [], "plug-in": [], "auto": []}
    spread = ts.spread_posterior
    t0 = time.perf_counter()
    for k in range(seeds):
        sim = simulate(arr, n=n, seed=200 + k)
        x = sim.recording.fields["s3"]
        c, h = 0.5 * (x.max(0) + x.min(0)), 0.5 * (x.max(0) - x.min(0))
        z = (x - c) / h
        sim.recording.fields["s3"] = x + 50.0 * (z**2 - np.mean(z**2, axis=0))
        for models in out:
            t1 = time.perf_counter()
            # "plug-in": --models auto without the terms' uncertainty (as before termspread)
            ts.spread_posterior = (lambda post, *a, **kw: post) if models == "plug-in" else spread
            cal = calibrate(sim.recording, arr, seed=k, models="auto" if models == "plug-in"
                            else models, holdout=False).calibration
            q = cal.sensors["s3"]["offset_nT"]
            lo, hi = np.asarray(q["hdi90"]).T
            tru = sim.truth.offsets[2]
            qm = cal.sensors["s3"]["matrix"]
            mlo, mhi = np.moveaxis(np.asarray(qm["hdi90"], float), -1, 0)
            mt = sim.truth.matrices[2]
            free = np.asarray(qm["sd"], float) > 0
            out[models].append((cal.residuals["tmi_rms_nT"]["calibrated"]["s3"], cal.noise[2],
                                np.mean((lo <= tru) & (tru <= hi)),
                                bool(cal.diagnostics["model_checks"]["misfit"]),
                                time.perf_counter() - t1,
                                np.mean(((mlo <= mt) & (mt <= mhi))[free]),
                                np.sqrt(np.mean(((np.asarray(q["mean"]) - tru)
                                                 / np.asarray(q["sd"])) ** 2))))
    print(f"## 4-sensor cross, 50 nT nonlinearity on s3 (noise 1 nT, {n} epochs, {seeds} seeds, "
          f"{time.perf_counter() - t0:.0f} s)\n")
    print("| models | s3 residual rms (nT) | s3 noise (nT) | s3 offsets in 90 % HDI | s3 offsets "
          "z rms | s3 matrix in 90 % HDI | misfit after | seconds |\n"
          "|---|---|---|---|---|---|---|---|")
    for m, rows in out.items():
        a = np.array(rows, float)
        print(f"| {m} | {a[:, 0].mean():.2f} | {a[:, 1].mean():.2f} | {100 * a[:, 2].mean():.0f} % "
              f"| {np.sqrt(np.mean(a[:, 6] ** 2)):.2f} | {100 * a[:, 5].mean():.0f} % "
              f"| {int(a[:, 3].sum())} of {len(a)} | {a[:, 4].mean():.0f} |")
    print()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--n", type=int, default=1500)
    ap.add_argument("--calibrate", type=int, default=0,
                    help="also run bayescal.calibrate end to end on this many seeds")
    ap.add_argument("--array-seeds", type=int, default=0,
                    help="also the 4-sensor array study (base vs --models auto) on this many seeds")
    a = ap.parse_args(argv)
    if a.array_seeds:
        array_study(a.array_seeds)
    magnav_study()
    nonlinearity_study(a.seeds, a.n, a.calibrate)


if __name__ == "__main__":
    main()

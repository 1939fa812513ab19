"""Benchmark of the streaming ``bayescal apply``: epochs per second and peak memory.

    .venv/bin/python scripts/bench_apply.py --epochs 1000000 10000000 [--parquet] [--workers 2]
        [--no-numba] [--terms nonlinearity eddy] [--work DIR] [--keep]

Calibrates the demo cross once (Bayesian, 1500 epochs), writes surveys of the given lengths
(4 sensors at 0.01 nT, t to 1 ms: 13 columns, ~108 bytes a row), runs ``bayescal apply``
on each in a fresh process and reports wall time, CPU time, epochs per second and the
peak resident memory of the apply process (GNU time's %M; with ``--workers`` that is the
main process only, the workers' memory is bounded by the blocks in flight). Also checks
the Gaussian bands against the draw-by-draw ones at 200 epochs of the survey (largest and
mean difference in Monte Carlo standard errors). ``--parquet`` adds Parquet -> CSV and
Parquet -> Parquet; ``--no-numba`` adds CSV -> CSV without the compiled writer (the output
compared byte for byte). ``--terms`` adds CSV -> CSV with a copy of the calibration whose
every sensor has those correction terms (``array_terms``, small coefficients, the calibration
recording's normalisation): the cost of the terms. The survey files are deleted at the end
unless ``--keep``.

Measured 2026-12-16 on the 2 shared cores at load average 6-7.6 (others' work; per CPU-second
is the rate the process got): epochs/s wall, epochs per CPU-second, peak RSS.

  CSV -> CSV          1M:  58,100/s, 120,600/CPU-s, 476 MB  10M: 102,600/s, 204,500/CPU-s, 527 MB
  Parquet -> CSV      1M:  65,600/s, 132,500/CPU-s, 533 MB  10M: 126,100/s, 225,700/CPU-s, 538 MB
  Parquet -> Parquet  1M:  77,300/s, 155,000/CPU-s, 455 MB  10M: 180,600/s, 272,000/CPU-s, 475 MB
  CSV -> CSV no numba 1M:  19,700/s,  54,900/CPU-s, 419 MB (load 4.2; the same bytes)

Issue 10 (the chosen model's terms applied), 2026-12-19, load 6-8, 1M epochs CSV -> CSV run
alternately with the code before it: CPU 10.3 / 10.3 / 11.5 s before, 10.1 / 9.2 / 11.4 s after
(the same bytes); with the terms on all 4 sensors (``--terms``): nonlinearity 12.9 / 12.5 s CPU
against 10.8 / 12.1 s plain (+10-20 %), nonlinearity+eddy 15.9 / 14.2 s (+30-45 %).

Before (issue 12 note): 11,900-15,100/s CSV -> CSV. Bands vs draw-by-draw at 200 epochs: 3.66
Monte Carlo standard errors at most (4000 draws x 8 noise samples).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.dirname(sys.executable)
sys.path.insert(0, ROOT)


def make_survey(path, n, base):
    from bayescal.io.stream import ChunkWriter, format_block

    cols = ["t"] + [f"s{i}_{a}" for i in range(1, 5) for a in "xyz"]
    with ChunkWriter(path, {"array": "cross4-demo"}, cols) as w:
        for s0 in range(0, n, len(base)):
            k = min(len(base), n - s0)
            t = (s0 + np.arange(k)) / 1000.0
            w.write(format_block([t, *base[:k].T], [3] + [2] * 12))


def apply(cal, survey, out, extra, env=None):
    stats = out + ".time"
    cmd = ["/usr/bin/time", "-o", stats, "-f", "%M %U %S",
           os.path.join(BIN, "bayescal"), "apply", cal, survey, "-o", out, "--quiet", *extra]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        sys.exit(f"apply failed: {p.stderr[-1500:]}")
    with open(stats) as fh:
        rss_kb, user, system = fh.read().split()[-3:]
    os.remove(stats)
    return wall, float(user) + float(system), float(rss_kb) / 1024.0, p.stderr


def with_terms(cal_dir, work, terms):
    """A copy of the calibration folder whose every sensor has ``terms`` (plug-in)."""
    import json
    import shutil

    from bayescal.bayes.terms import TERMS, SensorData
    from bayescal.io.recording import read_recording

    out = os.path.join(work, "cal-terms-" + "-".join(terms))
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(cal_dir, out)
    path = os.path.join(out, "calibration.json")
    with open(path) as fh:
        doc = json.load(fh)
    rec = read_recording(os.path.join(work, "cal.csv"))
    names = list(doc["sensors"])
    sel = {}
    for s in names:
        x = rec.fields[s]
        data = SensorData(x=x, t=rec.t, F=np.full(rec.n, 5e4))
        coef = {f"{t}.{lab}": {"mean": 1e-4, "sd": 1e-6} for t in terms for lab in TERMS[t].labels}
        sel[s] = {"chosen": "+".join(terms), "coefficients": coef,
                  "term_constants": {t: TERMS[t].constants(data) for t in terms}}
    doc["diagnostics"]["model_selection"] = sel
    doc["diagnostics"]["array_terms"] = {s: "+".join(terms) for s in names}
    with open(path, "w") as fh:
        json.dump(doc, fh)
    return path


def band_check(cal_dir, x):
    from bayescal.calib.bands import band_model, check_band
    from bayescal.calib.tensor import tensor_operator
    from bayescal.io.draws import load_result

    L = load_result(cal_dir)
    m = band_model(L.calibration, L.draws, level=90,
                   operator=tensor_operator(L.calibration.positions))
    c = check_band(m, L.draws, x, n_noise=8)
    return c, m.draws


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--epochs", type=int, nargs="+", default=[1_000_000, 3_000_000])
    ap.add_argument("--parquet", action="store_true", help="also Parquet in (needs pyarrow)")
    ap.add_argument("--workers", type=int, default=0, help="also on a local Dask cluster")
    ap.add_argument("--no-numba", action="store_true",
                    help="also CSV -> CSV without numba (BAYESCAL_NO_NUMBA=1), output compared")
    ap.add_argument("--terms", nargs="+", default=None,
                    help="also CSV -> CSV with these terms on every sensor (nonlinearity, eddy)")
    ap.add_argument("--work", default=None)
    ap.add_argument("--keep", action="store_true", help="keep the survey files")
    a = ap.parse_args()
    from bayescal.io.arrayfile import read_array
    from bayescal.io.recording import write_recording
    from bayescal.simulate import simulate

    work = a.work or tempfile.mkdtemp(prefix="bench-apply-")
    os.makedirs(work, exist_ok=True)
    arr_path = os.path.join(ROOT, "data", "cross4-demo.toml")
    array = read_array(arr_path)
    cal_dir = os.path.join(work, "cal")
    if not os.path.exists(os.path.join(cal_dir, "posterior.nc")):
        sim = simulate(array, n=1500, noise_nT=1.0, attitudes="sphere", seed=1)
        rec = os.path.join(work, "cal.csv")
        write_recording(sim.recording, rec)
        subprocess.run([os.path.join(BIN, "bayescal"), "calibrate", rec, "--array", arr_path,
                        "-o", cal_dir, "--no-report"], check=True, capture_output=True)
        survey = simulate(array, n=100_000, noise_nT=1.0, attitudes="survey", seed=2,
                          errors=sim.errors)
        np.save(os.path.join(work, "base.npy"),
                np.round(survey.recording.stacked(array.names).reshape(-1, 12), 2))
    base = np.load(os.path.join(work, "base.npy"))
    c, D = band_check(cal_dir, base[::500][:200].reshape(-1, 4, 3))
    print(f"bands vs draw-by-draw ({D} draws x 8 noise samples) at {c.epochs} epochs: largest "
          f"difference {c.worst:.2f} Monte Carlo standard errors (ok: {c.ok})")
    cal = os.path.join(cal_dir, "calibration.json")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (shared machine)")
    for n in a.epochs:
        survey = os.path.join(work, f"survey-{n}.csv")
        if not os.path.exists(survey):
            make_survey(survey, n, base)
        plain = dict(os.environ, BAYESCAL_NO_NUMBA="1")
        runs = [("CSV -> CSV", survey, [], ".csv", None)]
        if a.no_numba:
            runs.append(("CSV -> CSV, no numba", survey, [], ".csv", plain))
        if a.terms:
            runs.append((f"CSV -> CSV, {'+'.join(a.terms)}", survey,
                         ["--cal", with_terms(cal_dir, work, a.terms)], ".csv", None))
        if a.workers:
            runs.append((f"CSV -> CSV, Dask {a.workers} workers", survey,
                         ["--workers", str(a.workers)], ".csv", None))
        made = [survey]
        if a.parquet:
            pq = survey[:-4] + ".parquet"
            if not os.path.exists(pq):
                csv_to_parquet(survey, pq, base)
            made.append(pq)
            runs += [("Parquet -> CSV", pq, [], ".csv", None),
                     ("Parquet -> Parquet", pq, [], ".parquet", None)]
        first = None
        for label, src, extra, ext, env in runs:
            out = os.path.join(work, "out" + ext)
            load = os.getloadavg()[0]
            c = cal
            if extra[:1] == ["--cal"]:
                c, extra = extra[1], extra[2:]
            wall, cpu, rss, _ = apply(c, src, out, extra, env)
            size = os.path.getsize(out) / 1e9
            same = ""
            if ext == ".csv" and src == survey and c == cal:
                digest = file_digest(out)
                first = first or digest
                same = ", same bytes" if digest == first else ", DIFFERENT bytes"
            os.remove(out)
            print(f"  {n:>10,} epochs x 4 sensors, {label:<28} {wall:7.1f} s wall "
                  f"({n / wall:>9,.0f} epochs/s), {cpu:7.1f} s CPU ({n / cpu:>9,.0f} "
                  f"epochs/CPU-s), peak RSS {rss:5.0f} MB, output {size:.2f} GB, "
                  f"load {load:.1f}{same}", flush=True)
        if not a.keep:
            for f in made:
                os.remove(f)


def file_digest(path):
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for b in iter(lambda: fh.read(1 << 22), b""):
            h.update(b)
    return h.hexdigest()


def csv_to_parquet(survey, pq, base):
    """The survey as Parquet, written in blocks (the same values as the CSV)."""
    from bayescal.io.stream import ChunkWriter, SurveyReader, parse_block

    r = SurveyReader(survey, block_rows=100_000)
    with ChunkWriter(pq, r.metadata, r.header) as w:
        for b in r.blocks():
            ch = parse_block(b, r.header, r.sensors, r.path)
            w.write([ch.data[c] for c in r.header])


if __name__ == "__main__":
    main()

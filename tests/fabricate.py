"""Test helpers: simulated builds calibrated by the real engine, through the command line.

:func:`real_build` simulates one build of the demo cross (sensor errors drawn
once from the fluxgate prior, so several builds can share the same hardware),
writes its recording and runs ``bayescal calibrate`` on it (the Bayesian
engine and, for some, least squares). Builds are cached for the whole test session
(every test module asks for the same few), so each is sampled only once.

The builds (all of hardware :data:`HARDWARE_SEED`, :data:`EPOCHS` epochs,
full-sphere attitudes, sampler seed 0):

=========== ===============================================================
good        1 nT noise on every sensor, recording seed 1 (with report.pdf)
twin        the same hardware and noise, another noise realisation (seed 3)
worse       the same hardware with 5 nT noise on every sensor
noisy       the same hardware, sensor s3 at 10 nT
biased      the same hardware, sensor s2 with 2000 nT more bias on x (ls only)
unconverged the good recording, emcee on the exact posterior for 20 steps only (exit 3)
=========== ===============================================================

good, worse and biased are calibrated by least squares too; biased only by
least squares, to keep the session short (a Bayesian build costs ~4 s).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import io
import os
import time
from functools import cached_property

import numpy as np

from bayescal.cli import main
from bayescal.io.arrayfile import read_array
from bayescal.io.calibfile import read_calibration, write_calibration
from bayescal.io.posterior import read_posterior, write_posterior
from bayescal.io.recording import read_recording, write_recording
from bayescal.pipeline import calibrate
from bayescal.simulate import draw_errors, simulate

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CROSS = os.path.join(ROOT, "data", "cross4-demo.toml")
RING = os.path.join(ROOT, "data", "ring8.toml")

HARDWARE_SEED = 123
EPOCHS = 1500


#: A one-sensor fluxgate array file (the tests of one-sensor calibrations).
ONE_SENSOR_TOML = """name = "one"
reference = "s1"
sensor_type = "fluxgate"

[field]
total_nT = 50000.0
sd_nT = 20.0

[[sensors]]
name = "s1"
position_m = [0.0, 0.0, 0.0]
"""


def hardware(array, seed=HARDWARE_SEED, noise_nT=1.0):
    """One simulated build's sensor errors (drawn from the fluxgate prior)."""
    return draw_errors(len(array.sensors), array.ref_index, "fluxgate", noise_nT=noise_nT,
                       rng=seed)


def with_noise(errors, noise):
    """Copies of sensor errors with new noise sds (a number or one per sensor)."""
    noise = np.broadcast_to(np.asarray(noise, float), (len(errors),))
    return [dataclasses.replace(e, noise_nT=float(n)) for e, n in zip(errors, noise, strict=True)]


def with_bias(errors, sensor, bias_nT):
    """Copies of sensor errors with ``bias_nT`` (3,) added to one sensor's bias."""
    out = copy.deepcopy(errors)
    out[sensor].bias_nT = out[sensor].bias_nT + np.asarray(bias_nT, float)
    return out


def build(array, errors, n=2000, seed=1, attitudes="sphere"):
    """Simulate and calibrate by least squares: (calibration, recording)."""
    sim = simulate(array, n=n, attitudes=attitudes, seed=seed, errors=errors)
    cal, _ = calibrate(sim.recording, array, method="ls")
    return cal, sim.recording


def write_outdir(folder, cal, posterior=None):
    """Write a calibrate-style output folder; returns its path."""
    os.makedirs(folder, exist_ok=True)
    write_calibration(cal, os.path.join(folder, "calibration.json"))
    if posterior is not None:
        write_posterior(posterior, os.path.join(folder, "posterior.nc"))
    return str(folder)


def cross():
    """The demo cross array."""
    return read_array(CROSS)


# --- real calibrations, cached for the session ------------------------------------------

def _errors(name, array):
    e = hardware(array)
    return {"good": e, "twin": e, "unconverged": e,
            "worse": with_noise(e, 5.0),
            "noisy": with_noise(e, [1.0, 1.0, 10.0, 1.0]),
            "biased": with_bias(e, 1, [2000.0, 0.0, 0.0])}[name]


BUILDS = {  # name: (recording seed, bayes calibrate arguments or None, also by least squares)
    "good": (1, [], True),
    "twin": (3, ["--no-report"], False),
    "worse": (2, ["--no-report"], True),
    "noisy": (4, ["--no-report"], False),
    "biased": (5, None, True),
    "unconverged": (1, ["--no-report", "--max-steps", "20", "--posterior-path", "mcmc"], False),
}


@dataclasses.dataclass
class RealBuild:
    """One simulated build calibrated by ``bayescal calibrate`` (bayes and ls).

    Attributes
    ----------
    name : str
    folder, ls_folder : str or None
        The calibrate output folders of ``--method bayes`` and ``--method ls``
        (None for a method the build is not calibrated by, see :data:`BUILDS`).
    recording_path : str
    rc : int or None
        Exit status of the Bayesian calibrate run.
    seconds : float or None
        Wall time of that run (sampling, writing and, for ``good``, the report).
    log : str
        What it printed on stderr.
    """

    name: str
    folder: str | None
    ls_folder: str | None
    recording_path: str
    rc: int
    seconds: float
    log: str

    @cached_property
    def cal(self):
        """The Bayesian calibration, as written."""
        return read_calibration(self.folder)

    @cached_property
    def posterior(self):
        """The ArviZ posterior, as written."""
        return read_posterior(self.folder)

    @cached_property
    def ls_cal(self):
        """The least-squares calibration of the same recording."""
        return read_calibration(self.ls_folder)

    @cached_property
    def recording(self):
        """The recording, as written."""
        return read_recording(self.recording_path)


_CACHE = {}


def _run(argv):
    err = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main([str(a) for a in argv])
    return rc, time.perf_counter() - t0, err.getvalue()


def real_build(name, tmp_path_factory):
    """The build ``name`` (see the module docstring), calibrated once per session."""
    if name in _CACHE:
        return _CACHE[name]
    array = cross()
    seed, bayes, with_ls = BUILDS[name]
    root = tmp_path_factory.mktemp(f"build-{name}")
    rec = root / "recording.csv"
    sim = simulate(array, n=EPOCHS, attitudes="sphere", seed=seed, errors=_errors(name, array))
    write_recording(sim.recording, rec)
    folder = rc = seconds = log = None
    if bayes is not None:
        folder = str(root / "bayes")
        rc, seconds, log = _run(["calibrate", rec, "--array", CROSS, "-o", folder, "--seed", 0,
                                 *bayes])
    ls_folder = None
    if with_ls:
        ls_folder = str(root / "ls")
        ls_rc, _, ls_log = _run(["calibrate", rec, "--array", CROSS, "-o", ls_folder, "--method",
                                 "ls", "--no-report"])
        assert ls_rc == 0, ls_log
    _CACHE[name] = RealBuild(name=name, folder=folder, ls_folder=ls_folder,
                             recording_path=str(rec), rc=rc, seconds=seconds, log=log)
    return _CACHE[name]

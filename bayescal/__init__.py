"""bayescal: Bayesian calibration of magnetic gradient tensor systems.

The public API, in the order of the data flow::

    rec = bayescal.read_recording("rec.csv")
    array = bayescal.read_array("array.toml")
    run = bayescal.calibrate(rec, array)          # a CalibrationRun
    bayescal.write_calibration(run.calibration, "cal/calibration.json")
    bands = bayescal.propagate(draws, readings, tensor_operator(positions))

Everything else is reachable through the sub-packages: :mod:`bayescal.io`
(file formats), :mod:`bayescal.calib` (numerics), :mod:`bayescal.bayes` (the
engine), :mod:`bayescal.report`, :mod:`bayescal.qa`, :mod:`bayescal.acquire`.
"""

# first: when this is the command line, an interrupt from here on is one line and 130/143
from bayescal import _signals  # noqa: F401  (installs on import, see bayescal._signals)
from bayescal._version import __version__
from bayescal.calib.propagate import propagate
from bayescal.calib.result import Calibration
from bayescal.calib.tensor import tensor_operator
from bayescal.calib.twostage import calibrate_ls
from bayescal.errors import (
    AcquisitionError,
    BayescalError,
    CalibrationError,
    InputError,
    MissingDependencyError,
)
from bayescal.io.arrayfile import ArrayConfig, read_array
from bayescal.io.calibfile import read_calibration, write_calibration
from bayescal.io.recording import Recording, read_recording, write_recording
from bayescal.pipeline import CalibrationRun, calibrate
from bayescal.simulate import simulate

__all__ = [
    "AcquisitionError",
    "ArrayConfig",
    "BayescalError",
    "Calibration",
    "CalibrationError",
    "CalibrationRun",
    "InputError",
    "MissingDependencyError",
    "Recording",
    "__version__",
    "calibrate",
    "calibrate_ls",
    "propagate",
    "read_array",
    "read_calibration",
    "read_recording",
    "simulate",
    "tensor_operator",
    "write_calibration",
    "write_recording",
]

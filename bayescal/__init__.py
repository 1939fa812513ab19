"""bayescal: Bayesian calibration of magnetic gradient tensor systems."""

__version__ = "0.1.0"

from .arrayfile import ArrayConfig, read_array
from .calibfile import Calibration, read_calibration, write_calibration
from .errors import (
    AcquisitionError,
    BayescalError,
    CalibrationError,
    InputError,
    MissingDependencyError,
)
from .recording import Recording, read_recording, write_recording
from .simulate import simulate

__all__ = [
    "AcquisitionError",
    "ArrayConfig",
    "BayescalError",
    "Calibration",
    "CalibrationError",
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

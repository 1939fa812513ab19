"""bayescal: Bayesian calibration of magnetic gradient tensor systems."""

__version__ = "0.1.0"

from .arrayfile import ArrayConfig, read_array  # noqa: E402
from .calibfile import Calibration, read_calibration, write_calibration  # noqa: E402
from .errors import (  # noqa: E402
    AcquisitionError,
    BayescalError,
    CalibrationError,
    InputError,
    MissingDependencyError,
)
from .recording import Recording, read_recording, write_recording  # noqa: E402
from .simulate import simulate  # noqa: E402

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
    "read_array",
    "read_calibration",
    "read_recording",
    "simulate",
    "write_calibration",
    "write_recording",
]

"""The interface of a sensor-model term, and the per-sensor data every term sees."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SensorData", "Term"]


@dataclass
class SensorData:
    """One sensor's readings and what goes with them.

    Attributes
    ----------
    x : ndarray (N, 3)
        Raw readings, nT.
    t : ndarray (N,)
        Time, s.
    F : ndarray (N,)
        Total field per epoch (``F_ref``, or the site value repeated).
    f_known : bool
        True when ``F`` is measured per epoch (``F_ref``); else the site value is a parameter.
    field_sd : float
        Prior sd of the site field (when not known per epoch), nT.
    temperature : ndarray (N,) or None
        Sensor temperature, deg C.
    """

    x: np.ndarray
    t: np.ndarray
    F: np.ndarray
    f_known: bool = False
    field_sd: float = 20.0
    temperature: np.ndarray | None = None

    @property
    def n(self):
        """Number of epochs."""
        return len(self.x)

    @property
    def F0(self):
        """The typical total field, nT."""
        return float(np.mean(self.F))


@dataclass(frozen=True)
class Term:
    """A correction term: its name, size, prior and the correction it makes.

    Attributes
    ----------
    name : str
    about : str
        One line for reports.
    n_params : int
    constants : callable
        ``constants(data) -> dict``: the normalisation the features take from the
        data they are fitted to (JSON-ready floats and lists of floats; e.g. an
        axis's centre and half range), stored in ``calibration.json`` so that
        the same correction can be evaluated on other data (a survey).
    features_at : callable
        ``features_at(data, constants) -> ndarray (N, n_params, 3)``: the
        features of ``data`` under a fixed normalisation. The correction is
        ``delta_k = sum_p beta_p * features[k, p]`` (raw nT), linear in the
        coefficients ``beta`` (so the Jacobian is the features themselves).
    prior_sd : callable
        ``prior_sd(data, priors) -> ndarray (n_params,)``: sd of zero-mean normal priors.
    applicable : callable
        ``applicable(data) -> bool``.
    labels : tuple of str
        A name per coefficient.
    """

    name: str
    about: str
    n_params: int
    constants: object
    features_at: object
    prior_sd: object
    applicable: object
    labels: tuple = ()

    def features(self, data):
        """The features of ``data`` normalised by ``data`` itself (the calibration's)."""
        return self.features_at(data, self.constants(data))

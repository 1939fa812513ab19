"""The family of export formats: one :class:`Exporter` per target, and what they share.

An exporter turns a sensor's bayescal correction ``B = M (x - O)`` (nT, the
reference sensor's frame) into the numbers its target stores, in the target's
units and sign conventions, and applies those numbers the way the target does
(:meth:`Exporter.apply`), so that what the export costs can be measured on
raw readings: :func:`export_loss`. Targets that hold only a symmetric matrix
get the polar factor ``S`` of ``M = R S`` (:func:`polar_symmetric`): ``|S y|
= |M y|`` for every ``y``, so the total field is kept exactly and only the
rotation ``R`` (for a non-reference sensor, its misalignment) is lost.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "FORMATS",
    "ExportLoss",
    "ExportResult",
    "Exporter",
    "SensorExport",
    "double_list",
    "double_text",
    "export_loss",
    "float32_list",
    "float32_text",
    "off_diagonal",
    "polar_symmetric",
    "register",
    "rotation_angle_deg",
    "sphere_readings",
]

FORMATS = {}


def register(cls):
    """Class decorator: make an :class:`Exporter` subclass a ``--format`` (:data:`FORMATS`)."""
    FORMATS[cls.name] = cls
    return cls


def polar_symmetric(M):
    """The polar decomposition ``M = R S`` of a correction matrix.

    Parameters
    ----------
    M : ndarray, shape (3, 3)
        Must have a positive determinant (a correction matrix does).

    Returns
    -------
    R : ndarray, shape (3, 3)
        The rotation (orthogonal, det +1).
    S : ndarray, shape (3, 3)
        Symmetric positive definite, ``S = sqrt(M^T M)``: of all symmetric
        positive definite matrices the one that keeps ``|S y| = |M y|``.
    """
    M = np.asarray(M, float)
    U, s, Vt = np.linalg.svd(M)
    R = U @ Vt
    if np.linalg.det(R) < 0:  # det M < 0: not a correction matrix, keep the nearest
        U[:, -1] *= -1
        s[-1] *= -1
        R = U @ Vt
    S = Vt.T @ np.diag(s) @ Vt
    return R, 0.5 * (S + S.T)


def rotation_angle_deg(R):
    """The angle (degrees) of a rotation matrix."""
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def float32_text(v):
    """The shortest decimal text that reads back as the float32 nearest ``v``."""
    return np.format_float_positional(np.float32(v), unique=True, trim="-")


def double_text(v):
    """Decimal text that reads back as exactly the float64 ``v`` (17 digits at most)."""
    return repr(float(v))


def float32_list(v):
    """The values of ``v`` (flattened) as the floats their float32 text reads back as."""
    return [float(float32_text(x)) for x in np.ravel(v)]


def double_list(v):
    """The values of ``v`` (flattened) as the floats their written text reads back as."""
    return [float(double_text(x)) for x in np.ravel(v)]


def off_diagonal(S):
    """The upper off-diagonal entries ``(xy, xz, yz)`` of a symmetric 3 x 3 matrix."""
    return [S[0, 1], S[0, 2], S[1, 2]]


def sphere_readings(offset, matrix, field_nT, n=2000):
    """Raw readings of one sensor over a full sphere of field directions.

    ``B_k = F u_k`` on a Fibonacci sphere of ``n`` directions, and
    ``x_k = M^-1 B_k + O``: the readings the calibrated sensor would give.
    Used for the loss when no recording is given.
    """
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (1.0 + 5 ** 0.5) * k
    r = np.sqrt(1.0 - z * z)
    u = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    B = float(field_nT) * u
    return np.linalg.solve(np.asarray(matrix, float), B.T).T + np.asarray(offset, float)


@dataclass
class SensorExport:
    """One sensor's exported numbers and what they cost.

    Attributes
    ----------
    name : str
        bayescal's sensor name.
    index : int
        Its place in the export (0 = the target's first sensor).
    params : dict
        The numbers as written, in the target's units, read back from their
        text (so the loss is that of the file, rounding included).
    loss : ExportLoss or None
    """

    name: str
    index: int
    params: dict
    loss: ExportLoss | None = None


@dataclass
class ExportLoss:
    """How far the target's field is from bayescal's, on some raw readings.

    Attributes
    ----------
    vector_rms_nT : float
        rms over epochs of ``|B_target - B_bayescal|``.
    total_rms_nT : float
        rms over epochs of ``|B_target| - |B_bayescal|`` (the total field).
    rotation_deg : float
        The rotation the target cannot hold (0 for a target that holds the
        full matrix).
    epochs : int
    source : str
        Where the readings came from (the recording, or a full sphere).
    """

    vector_rms_nT: float
    total_rms_nT: float
    rotation_deg: float
    epochs: int
    source: str

    def line(self, name):
        """One line for a comment or stderr."""
        s = (f"{name}: loss {self.vector_rms_nT:.3g} nT rms (vector), {self.total_rms_nT:.3g} nT "
             f"(total field) over {self.epochs} epochs of {self.source}")
        if self.rotation_deg > 0:
            s += f"; a rotation of {self.rotation_deg:.3g} deg not held"
        return s


def export_loss(exporter, params, offset, matrix, raw, source):
    """Loss of one sensor's export on raw readings.

    Parameters
    ----------
    exporter : Exporter
    params : dict
        The numbers as written (:meth:`Exporter.params` read back).
    offset, matrix : ndarray
        bayescal's O and M of the sensor.
    raw : ndarray, shape (N, 3)
        Raw readings, nT.
    source : str

    Returns
    -------
    ExportLoss
    """
    raw = np.asarray(raw, float)
    B = (raw - offset) @ np.asarray(matrix, float).T
    Bx = exporter.apply(params, raw)
    d = np.linalg.norm(Bx - B, axis=1)
    dm = np.linalg.norm(Bx, axis=1) - np.linalg.norm(B, axis=1)
    rot = rotation_angle_deg(polar_symmetric(matrix)[0]) if exporter.symmetric else 0.0
    return ExportLoss(vector_rms_nT=float(np.sqrt(np.mean(d ** 2))),
                      total_rms_nT=float(np.sqrt(np.mean(dm ** 2))),
                      rotation_deg=rot, epochs=len(raw), source=source)


class Exporter:
    """Base class of an export format (one subclass per target).

    A subclass sets the class attributes and implements :meth:`params`,
    :meth:`apply` and :meth:`render`; :func:`bayescal.export.register` makes
    it a ``--format``.

    Attributes
    ----------
    name : str
        The ``--format`` value.
    description : str
        One line: the target and its formula.
    max_sensors : int or None
        How many sensors the target holds (None: any number).
    symmetric : bool
        True when the target holds only a symmetric matrix (the polar factor
        ``S`` is exported and the rotation ``R`` is lost).
    comment : str or None
        The target's line-comment marker (None: the format has no comments).
    field_nT : float
        The calibration's total field (set by ``export_calibration``), for
        targets that store it (magcal ``expmfs``, MotionCal ``B``).
    cal : Calibration or None
        The calibration being exported (set by ``export_calibration``).
    """

    name = ""
    description = ""
    max_sensors = None
    symmetric = False
    comment = "#"
    field_nT = 50000.0
    cal = None

    def params(self, offset_nT, matrix):
        """The target's numbers (as text-rounded floats) for ``B = M (x - O)``."""
        raise NotImplementedError

    def apply(self, params, raw_nT):
        """The target's correction of raw readings (N, 3) nT, returned in nT."""
        raise NotImplementedError

    def check(self, sensor):
        """Notes on one :class:`SensorExport` the target may refuse (default: none)."""
        return []

    def render(self, sensors, notes):
        """The export's text: ``sensors`` a list of :class:`SensorExport`, ``notes`` lines."""
        raise NotImplementedError

    def comment_block(self, notes):
        """``notes`` as comment lines of the target (nothing when it has no comments)."""
        if not self.comment:
            return ""
        return "".join(f"{self.comment} {n}".rstrip() + "\n" for n in notes)


@dataclass
class ExportResult:
    """What :func:`bayescal.export.export_calibration` returns.

    Attributes
    ----------
    text : str
        The file's content.
    sensors : list of SensorExport
    notes : list of str
        The header lines (source, model, units, losses), also put in the
        file where the format has comments.
    messages : list of str
        The part of ``notes`` worth printing: losses, sensors left out, warnings.
    left_out : list of str
        Sensors the target could not hold.
    """

    text: str
    sensors: list
    notes: list = field(default_factory=list)
    left_out: list = field(default_factory=list)
    messages: list = field(default_factory=list)

"""Logger presets for ``bayescal convert``, and the one-sensor array file of a conversion.

Each preset gives the defaults for one logger's CSV (columns, time, unit,
scale per count, saturation, sensor type); every default is overridden by an
explicit option of ``convert``.
"""

from __future__ import annotations

import math

import numpy as np

from bayescal._version import __version__
from bayescal.errors import InputError

__all__ = ["PRESETS", "array_toml"]

#: The presets: defaults for one logger, each overridden by an explicit option.
PRESETS = {
    "hmc5883l": {
        "about": "Honeywell HMC5883L (sunsided/sensor-fusion): t_s + mag_{x,y,z}_gauss",
        "columns": ("mag_x_gauss", "mag_y_gauss", "mag_z_gauss"), "time": "t_s",
        "unit": "gauss", "sensor_type": "mems",
        # 12-bit output at the default gain of 1090 LSB/gauss: -2048..2047, -4096 on overflow
        "saturation": 2048 / 1090.0,
    },
    "qmc5883l": {
        "about": "QST QMC5883L (tomisuarez2/MagnetometerCalibration): 'Fs,50.00' preamble, "
                 "mx,my,mz raw counts at 12000 LSB/gauss, no time column",
        # 12000 LSB/G (+-2 G), kept: the data's noise at rest fits it, not 8 G (issue 10)
        "columns": ("mx", "my", "mz"), "unit": "counts", "counts_per_gauss": 12000.0,
        "sensor_type": "mems", "saturation": 32767.0,  # the 16-bit register's limit
    },
    "magnav": {
        "about": "SGL 2020 flight (MagNav.jl): t_s, flux_a_{x,y,z}_nT fluxgate, "
                 "mag_1_uc_nT scalar reference as F_ref",
        "columns": ("flux_a_x_nT", "flux_a_y_nT", "flux_a_z_nT"), "time": "t_s", "unit": "nT",
        "f_ref": "mag_1_uc_nT", "sensor_type": "fluxgate",
    },
}


def array_toml(name, sensor, sensor_type="mems", field_nT=None, field_sd_nT=None,
               f_ref=None, source=None):
    """The text of a one-sensor array file (interfaces.md section 2).

    Parameters
    ----------
    name, sensor : str
    sensor_type : {"mems", "fluxgate"}
    field_nT, field_sd_nT : float, optional
        The site's total field and its sd. Without ``field_nT``: the median of
        ``f_ref`` (sd 100 nT) when given, else 50,000 nT with a wide 15,000 nT sd.
        ``field_sd_nT`` defaults to 100 nT when ``field_nT`` is given.
    f_ref : ndarray, optional
        The recording's F_ref column.
    source : str, optional
        Which recording it is for and where that came from, for a comment line.
    """
    if field_nT is not None:
        total, sd = float(field_nT), 100.0
        why = "from --field-nT"
    elif f_ref is not None and len(f_ref):
        total, sd = round(float(np.median(f_ref)), 1), 100.0
        why = "the median of the recording's F_ref (which replaces it per epoch)"
    else:
        total, sd = 50000.0, 15000.0
        why = "not measured: a wide prior; give --field-nT or the place and date"
    if field_sd_nT is not None:
        sd = float(field_sd_nT)
    for what, v in (("--field-nT", total), ("--field-sd-nT", sd)):
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"{what} must be > 0, got {v:g}")
    head = f"# One-sensor array written by bayescal convert {__version__}"
    src = f"\n# for {source}" if source else ""
    return (f'{head}{src}\nname = "{name}"\nreference = "{sensor}"\n'
            f'sensor_type = "{sensor_type}"\n\n[field]\n# {why}\n'
            f"total_nT = {total!r}\nsd_nT = {sd!r}\n\n[[sensors]]\n"
            f'name = "{sensor}"\nposition_m = [0.0, 0.0, 0.0]\n')

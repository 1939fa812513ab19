"""Simulated fleets: build folders of the demo cross with known sensor errors.

For the batch benchmark and tests, and to try ``bayescal batch`` without
hardware: :func:`write_builds` writes ``ROOT/<build>/recording.csv``, its
``array.toml`` (with a ``serial`` per sensor) and, optionally, a ``spec.toml``.
"""

from __future__ import annotations

import os

import numpy as np

__all__ = ["array_text", "write_builds"]

SPEC = """[acceptance]
probability = 0.95

[requirements]
noise_nT_max = 3.0
tmi_rms_nT_max = 5.0
"""


def array_text(name, serials, total_nT=54000.0):
    """The demo cross as an array file with the given sensor serials."""
    pos = [(0.1, 0.0, 0.0), (0.0, 0.1, 0.0), (-0.1, 0.0, 0.0), (0.0, -0.1, 0.0)]
    out = [f'name = "{name}"', 'reference = "s1"', "", "[field]", f"total_nT = {total_nT}",
           "sd_nT = 20.0", "inclination_deg = 60.0", ""]
    for k, (p, sn) in enumerate(zip(pos, serials, strict=True)):
        out += ["[[sensors]]", f'name = "s{k + 1}"', f'serial = "{sn}"',
                f"position_m = [{p[0]}, {p[1]}, {p[2]}]", ""]
    return "\n".join(out)


def write_builds(root, n, seed=0, epochs=1500, noise_nT=1.0, spec=True, serials=None,
                 errors=None, bias_drift=None, noisy=None):
    """Write ``n`` simulated builds under ``root``; return their folders.

    Parameters
    ----------
    root : str
    n : int
    seed : int
        Build ``k`` draws its hardware with ``seed + k`` (unless ``errors`` is given)
        and its recording with ``seed + 1000 + k``.
    epochs : int
    noise_nT : float
    spec : bool
        Write an acceptance ``spec.toml`` in each build.
    serials : list of list of str, optional
        Per build, the four sensor serials (default ``B<k>-S1`` ...).
    errors : list, optional
        The same hardware (sensor errors) for every build.
    bias_drift : (sensor index, ndarray (3,)), optional
        Build ``k`` adds ``k`` times this bias (nT) to that sensor: a drifting offset.
    noisy : (build index, sensor index, noise_nT), optional
        One build with one noisy sensor (an outlier of the fleet).
    """
    from bayescal.io.arrayfile import read_array
    from bayescal.io.recording import write_recording
    from bayescal.simulate import draw_errors, simulate

    folders = []
    for k in range(n):
        name = f"build{k + 1:02d}"
        folder = os.path.join(root, name)
        os.makedirs(folder, exist_ok=True)
        sn = serials[k] if serials is not None else [f"B{k + 1:02d}-S{j + 1}" for j in range(4)]
        apath = os.path.join(folder, "array.toml")
        with open(apath, "w", encoding="utf-8") as fh:
            fh.write(array_text(name, sn))
        array = read_array(apath)
        e = errors if errors is not None else draw_errors(4, 0, "fluxgate", noise_nT=noise_nT,
                                                          rng=seed + k)
        e = [type(x)(**vars(x)) for x in e]
        if bias_drift is not None:
            i, b = bias_drift
            e[i].bias_nT = e[i].bias_nT + k * np.asarray(b, float)
        if noisy is not None and noisy[0] == k:
            e[noisy[1]].noise_nT = float(noisy[2])
        sim = simulate(array, n=epochs, noise_nT=noise_nT, attitudes="sphere",
                       seed=seed + 1000 + k, errors=e)
        write_recording(sim.recording, os.path.join(folder, "recording.csv"))
        if spec:
            with open(os.path.join(folder, "spec.toml"), "w", encoding="utf-8") as fh:
                fh.write(SPEC)
        folders.append(folder)
    return folders

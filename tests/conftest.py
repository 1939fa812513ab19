"""Shared test fixtures.

Several engineers add fixtures here; append new ones, do not remove others.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# ../shared/data/real beside the repository; BAYESCAL_REAL_DATA points elsewhere (a worktree)
REAL = Path(os.environ.get("BAYESCAL_REAL_DATA") or REPO.parent / "shared" / "data" / "real")


@pytest.fixture
def repo_root():
    """The repository root (a :class:`pathlib.Path`)."""
    return REPO


@pytest.fixture
def real_data():
    """``../shared/data/real`` next to the repository; the test is skipped without it."""
    if not REAL.is_dir():
        pytest.skip(f"real recordings not present at {REAL}")
    return REAL


@pytest.fixture
def write_file(tmp_path):
    """``write_file(name, text_or_bytes)`` writes a file under ``tmp_path`` and returns its path."""

    def write(name, content):
        p = tmp_path / name
        p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            p.write_bytes(content)
        else:
            p.write_text(content, encoding="utf-8", newline="")
        return p

    return write


# --- simulated arrays with known truth (session scope: shared by the core tests) ---

SIM_EPOCHS = 3000  #: epochs of the shared full-sphere simulations
SIM_NOISE_NT = 1.0  #: their white noise per axis (nT)


@pytest.fixture(scope="session")
def cross_array():
    """The seed paper's planar cross, ``data/cross4-demo.toml`` (+-0.1 m, reference s1)."""
    from bayescal.io.arrayfile import read_array

    return read_array(REPO / "data" / "cross4-demo.toml")


@pytest.fixture(scope="session")
def ring_array():
    """Eight sensors on a ring of radius 0.15 m, ``data/ring8.toml`` (reference r1)."""
    from bayescal.io.arrayfile import read_array

    return read_array(REPO / "data" / "ring8.toml")


@pytest.fixture(scope="session")
def cross_sim(cross_array):
    """The cross turned through the full sphere: 3000 epochs, 1 nT noise, seed 1.

    A :class:`bayescal.simulate.Simulation` (``.recording``, ``.truth``,
    ``.errors``, ``.true_fields``); do not modify it, it is shared.
    """
    from bayescal.simulate import simulate

    return simulate(cross_array, n=SIM_EPOCHS, noise_nT=SIM_NOISE_NT, attitudes="sphere", seed=1)


@pytest.fixture(scope="session")
def ring_sim(ring_array):
    """The 8-sensor ring turned through the full sphere: 3000 epochs, 1 nT noise, seed 2."""
    from bayescal.simulate import simulate

    return simulate(ring_array, n=SIM_EPOCHS, noise_nT=SIM_NOISE_NT, attitudes="sphere", seed=2)


@pytest.fixture(scope="session")
def cross_cal_ls(cross_sim, cross_array):
    """``calibrate(cross_sim.recording, cross_array, method="ls")``: a Calibration."""
    from bayescal.pipeline import calibrate

    return calibrate(cross_sim.recording, cross_array, method="ls").calibration


@pytest.fixture(scope="session")
def ring_cal_ls(ring_sim, ring_array):
    """``calibrate(ring_sim.recording, ring_array, method="ls")``: a Calibration."""
    from bayescal.pipeline import calibrate

    return calibrate(ring_sim.recording, ring_array, method="ls").calibration


@pytest.fixture(scope="session")
def real_data_dir():
    """As :func:`real_data`, for module- and session-scoped fixtures (skips when absent)."""
    if not REAL.is_dir():
        pytest.skip(f"real recordings not present at {REAL}")
    return REAL

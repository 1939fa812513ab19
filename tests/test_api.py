"""The public API: what ``import bayescal`` promises a user's script."""

import subprocess
import sys

import numpy as np

import bayescal


def test_star_import_works_in_a_fresh_interpreter():
    r = subprocess.run([sys.executable, "-c", "from bayescal import *; print(calibrate.__name__)"],
                       capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "calibrate"


def test_all_names_exist():
    missing = [n for n in bayescal.__all__ if not hasattr(bayescal, n)]
    assert missing == []


def test_one_version_string():
    from importlib.metadata import version

    assert bayescal.__version__ == version("bayescal")


def test_calibrate_returns_a_result_object(cross_array):
    sim = bayescal.simulate(cross_array, n=400, noise_nT=1.0, attitudes="sphere", seed=3)
    run = bayescal.calibrate(sim.recording, cross_array, method="ls")
    assert isinstance(run, bayescal.CalibrationRun)
    assert isinstance(run.calibration, bayescal.Calibration)
    assert run.posterior is None
    assert np.abs(run.calibration.offsets - sim.truth.offsets).max() < 1.0
    cal, post = run  # unpacks as (calibration, posterior)
    assert cal is run.calibration and post is None


def test_calibrate_ls_and_tensor_operator(cross_array):
    sim = bayescal.simulate(cross_array, n=400, noise_nT=1.0, attitudes="sphere", seed=4)
    x = sim.recording.stacked(cross_array.names)
    ls = bayescal.calibrate_ls(x, cross_array.field.total(), cross_array.ref_index)
    assert np.abs(ls.offsets - sim.truth.offsets).max() < 1.0
    op = bayescal.tensor_operator(cross_array.positions)
    b = np.einsum("sij,nsj->nsi", sim.truth.matrices, x - sim.truth.offsets[None])
    g = op(b)
    assert np.sqrt(np.mean(g**2)) < 30.0  # uniform field: the tensor is at the noise floor


def test_demo_array_is_package_data_and_the_shipped_file(tmp_path):
    from bayescal.commands.demo import demo_array_text

    p = tmp_path / "a.toml"
    p.write_text(demo_array_text(), encoding="utf-8")
    a = bayescal.read_array(p)
    assert a.names == ["s1", "s2", "s3", "s4"]
    repo = __import__("pathlib").Path(__file__).resolve().parents[1]
    assert (repo / "data" / "cross4-demo.toml").read_text(encoding="utf-8") == demo_array_text()

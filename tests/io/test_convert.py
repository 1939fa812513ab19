"""``bayescal convert``: mapping, units, time, presets, and the real recordings."""

from __future__ import annotations

import numpy as np
import pytest

from bayescal.cli import main
from bayescal.errors import InputError
from bayescal.io.arrayfile import read_array
from bayescal.io.convert import PRESETS, array_toml, convert_file, parse_columns
from bayescal.io.recording import read_recording


def _rows(n, fmt):
    return "".join(fmt(i) + "\n" for i in range(n))


HMC_LIKE = "t_s,mag_x_gauss,mag_y_gauss,mag_z_gauss\n" + _rows(
    20, lambda i: f"{0.0125 + i * 0.0033:.6f},0.241284,{-0.33 - i * 1e-3:.6f},-0.388991")
QMC_LIKE = "Fs,50.00\nInitialization time,60\nmx,my,mz\n" + _rows(
    30, lambda i: f"{6202 + i},682,{4812 - i}")
MAGNAV_LIKE = ("t_s,flux_a_x_nT,flux_a_y_nT,flux_a_z_nT,mag_1_uc_nT,mag_1_c_nT\n"
               + _rows(15, lambda i: f"{i / 10:.4f},-38915.713,-19529.142,-18178.048,"
                                     f"{50518.445 + i:.3f},50525.6482"))


def test_parse_columns():
    assert parse_columns("x=a,y=b,z=c") == ("a", "b", "c")
    assert parse_columns("z=c, x=a ,y=b") == ("a", "b", "c")
    assert parse_columns("a,b,c") == ("a", "b", "c")
    for bad in ("x=a,y=b", "x=a,x=b,z=c", "x=a,y=b,w=c", "a,,c"):
        with pytest.raises(InputError):
            parse_columns(bad)


def test_auto_detect_gauss_columns(write_file):
    conv = convert_file(write_file("h.csv", HMC_LIKE))
    rec = conv.recording
    assert conv.unit == "gauss" and conv.scale_nT == 1e5 and conv.sensor_type == "mems"
    assert rec.n == 20 and rec.sensor_names == ["s1"]
    assert rec.fields["s1"][0].tolist() == [24128.4, -33000.0, -38899.1]
    assert rec.t[0] == 0.0125
    assert rec.metadata["unit"] == "gauss -> nT x 100000"
    assert rec.metadata["columns"] == ("s1_x <- mag_x_gauss, s1_y <- mag_y_gauss, "
                                       "s1_z <- mag_z_gauss")
    assert rec.metadata["time"] == "t <- t_s (s)"


def test_qmc_preamble_rate_and_counts(write_file):
    p = write_file("q.csv", QMC_LIKE)
    with pytest.raises(InputError, match="cannot tell the unit") as e:
        convert_file(p)
    assert e.value.line == 3
    with pytest.raises(InputError, match="counts-per-gauss"):
        convert_file(p, unit="counts")
    conv = convert_file(p, preset="qmc5883l", sensor="q")
    rec = conv.recording
    assert rec.n == 30 and np.array_equal(rec.t, np.arange(30) / 50)
    assert rec.fields["q"][0, 0] == round(6202 * 1e5 / 12000, 7)
    assert rec.metadata["source_line_1"] == "Fs,50.00"
    assert rec.metadata["source_line_2"] == "Initialization time,60"
    assert "rate from line 1 'Fs,50.00'" in rec.metadata["time"]
    assert rec.metadata["unit"].startswith("counts -> nT x 8.333333333")
    same = convert_file(p, unit="counts", counts_per_gauss=12000, sensor="q").recording
    assert np.array_equal(same.fields["q"], rec.fields["q"])
    scaled = convert_file(p, scale_nT=2.0).recording
    assert scaled.fields["s1"][0, 0] == 12404.0


def test_rate_counts_skipped_samples(write_file):
    text = QMC_LIKE.replace("6205,682,4809", "6205,oops,4809")
    conv = convert_file(write_file("q.csv", text), preset="qmc5883l", skip_bad=True)
    rec = conv.recording
    assert rec.n == 29 and rec.t[3] == 4 / 50  # the sample index survives the gap
    assert rec.metadata["skipped"].startswith("skipped 1 bad row: 1 not a number (lines 7)")
    assert conv.notes and "lines 7" in conv.notes[0]


def test_magnav_f_ref_and_keep(write_file):
    p = write_file("m.csv", MAGNAV_LIKE)
    plain = convert_file(p).recording
    assert plain.f_ref is None and plain.metadata["unit"] == "nT -> nT x 1"
    conv = convert_file(p, preset="magnav", keep=["mag_1_c_nT"])
    rec = conv.recording
    assert conv.sensor_type == "fluxgate"
    assert rec.f_ref[0] == 50518.445 and rec.extra["mag_1_c_nT"][0] == 50525.6482
    assert rec.metadata["f_ref"] == "F_ref <- mag_1_uc_nT (nT -> nT x 1)"
    with pytest.raises(InputError, match="used twice"):
        convert_file(p, preset="magnav", keep=["mag_1_uc_nT"])


def test_headerless_numbers_and_time_in_ms(write_file):
    p = write_file("n.txt", _rows(12, lambda i: f"{i * 20}\t{100 + i}\t200\t300"))
    with pytest.raises(InputError, match="cannot tell the sensor columns"):
        convert_file(p, unit="nT")
    conv = convert_file(p, columns="x=2,y=3,z=4", time="1", time_unit="ms", unit="uT")
    rec = conv.recording
    assert rec.t[1] == 0.02 and rec.fields["s1"][0].tolist() == [100e3, 200e3, 300e3]
    p = write_file("ms.csv", "time_ms,Bx,By,Bz\n" + _rows(12, lambda i: f"{i * 10},30,20,40"))
    rec = convert_file(p).recording
    assert rec.t[2] == 0.02 and rec.metadata["time"] == "t <- time_ms x 0.001 s"
    assert rec.fields["s1"][0].tolist() == [30e3, 20e3, 40e3]  # uT guessed from |B| ~ 54


def test_unit_guess_is_noted(write_file):
    p = write_file("g.csv", "t,ax,ay,az\n" + _rows(12, lambda i: f"{i},0.3,0.2,0.4"))
    conv = convert_file(p)
    assert conv.unit == "gauss" and "guessed" in conv.recording.metadata["unit"]
    assert any("guessed as gauss" in n for n in conv.notes)


def test_saturation_from_preset(write_file):
    text = HMC_LIKE.replace("0.241284", "-3.757798", 1)  # the HMC5883L's overflow value
    p = write_file("s.csv", text)
    with pytest.raises(InputError, match="saturated") as e:
        convert_file(p, preset="hmc5883l")
    assert (e.value.line, e.value.column) == (2, "2 (mag_x_gauss)")
    rec = convert_file(p, preset="hmc5883l", skip_bad=True).recording
    assert rec.n == 19 and float(rec.metadata["saturation_nT"]) == pytest.approx(187889.9, 1e-6)


def test_time_must_increase(write_file):
    lines = HMC_LIKE.splitlines()
    lines[5] = lines[4]
    p = write_file("d.csv", "\n".join(lines) + "\n")
    with pytest.raises(InputError, match="duplicated time") as e:
        convert_file(p)
    assert (e.value.line, e.value.column) == (6, "1 (t_s)")
    rec = convert_file(p, skip_bad=True).recording
    assert rec.n == 19 and rec.skipped == [(6, "time does not increase (column 1 (t_s))")]


def test_array_toml_defaults():
    a = array_toml("x", "s1", "mems")
    assert "total_nT = 50000.0" in a and "sd_nT = 15000.0" in a
    b = array_toml("x", "s1", "fluxgate", f_ref=np.array([50000.0, 50010.0, 50020.0]))
    assert "total_nT = 50010.0" in b and "sd_nT = 100.0" in b
    c = array_toml("x", "s1", "fluxgate", field_nT=48000, field_sd_nT=5)
    assert "total_nT = 48000.0" in c and "sd_nT = 5.0" in c
    with pytest.raises(InputError):
        array_toml("x", "s1", field_nT=-1)


def test_cli_writes_recording_and_array(tmp_path, write_file, capsys):
    src = write_file("m.csv", MAGNAV_LIKE)
    out, arr = tmp_path / "out.csv", tmp_path / "out.toml"
    rc = main(["convert", str(src), "-o", str(out), "--preset", "magnav", "--array-out",
               str(arr), "--sensor", "fluxA", "--field-nT", "50530"])
    err = capsys.readouterr().err
    assert rc == 0 and "wrote" in err and "Traceback" not in err
    rec = read_recording(out)
    assert rec.sensor_names == ["fluxA"] and rec.f_ref is not None
    assert rec.metadata["array"] == "out" and rec.metadata["preset"].startswith("magnav")
    a = read_array(arr)
    assert a.names == ["fluxA"] and a.reference == "fluxA" and a.sensor_type == "fluxgate"
    assert a.field.total_nT == 50530.0 and a.name == "out"


def test_cli_refuses_to_overwrite_its_input(write_file, capsys):
    src = write_file("m.csv", MAGNAV_LIKE)
    assert main(["convert", str(src), "-o", str(src)]) == 2
    assert "overwrite the input" in capsys.readouterr().err
    assert src.read_text() == MAGNAV_LIKE


def test_presets_are_documented():
    assert set(PRESETS) == {"hmc5883l", "qmc5883l", "magnav"}
    assert all(p["about"] and p["columns"] and p["sensor_type"] for p in PRESETS.values())


# ------------------------------------------------------------ the real recordings


def _convert(real_data, tmp_path, capsys, rel, *opts):
    out = tmp_path / "out.csv"
    rc = main(["convert", str(real_data / rel), "-o", str(out), *opts])
    err = capsys.readouterr().err
    assert rc == 0, err
    return read_recording(out)


def test_real_hmc5883l_full_sphere(real_data, tmp_path, capsys):
    rec = _convert(real_data, tmp_path, capsys,
                   "hmc5883l_sensor_fusion/full-sphere_hmc5883l_mag.csv")
    assert rec.n == 8190
    B = np.linalg.norm(rec.fields["s1"], axis=1)
    assert 40_000 < B.min() < 45_000 and 65_000 < B.max() < 70_000
    assert 50_000 < np.median(B) < 58_000
    assert rec.t[0] == 0.012559 and rec.t[-1] == 106.312774
    again = _convert(real_data, tmp_path, capsys,
                     "hmc5883l_sensor_fusion/full-sphere_hmc5883l_mag.csv", "--preset", "hmc5883l")
    assert np.array_equal(again.fields["s1"], rec.fields["s1"])


def test_real_qmc5883l(real_data, tmp_path, capsys):
    rec = _convert(real_data, tmp_path, capsys,
                   "qmc5883l_magnetometer_calibration/filtered_raw_data.csv", "--preset",
                   "qmc5883l")
    assert rec.n == 22745
    assert np.array_equal(rec.t, np.arange(22745) / 50.0)
    assert rec.fields["s1"][0, 0] == pytest.approx(6202 / 12000 * 1e5, abs=1e-6)


def test_real_magnav(real_data, tmp_path, capsys):
    rec = _convert(real_data, tmp_path, capsys,
                   "fluxgate_magnav_sgl2020/TL_segment_fluxA_mag1.csv", "--preset", "magnav")
    assert rec.n == 1000 and rec.f_ref is not None
    assert 50_518 <= rec.f_ref.min() and rec.f_ref.max() <= 50_543
    B = np.linalg.norm(rec.fields["s1"], axis=1)
    assert 46_900 < B.min() and B.max() < 47_900  # ~3000 nT below the scalar reference
    assert np.allclose(np.diff(rec.t), 0.1, atol=1e-9)


def test_shipped_excerpts_match_the_sources(real_data, repo_root):
    small = repo_root / "data" / "real-small"
    for name, src, preset, index in (
            ("hmc5883l_full_sphere.csv", "hmc5883l_sensor_fusion/full-sphere_hmc5883l_mag.csv",
             "hmc5883l", slice(None, None, 4)),
            ("hmc5883l_static.csv", "hmc5883l_sensor_fusion/"
             "unmoved-with-x-pointing-forward-10min_hmc5883l_mag.csv", "hmc5883l",
             slice(0, 2000)),
            ("magnav_fluxA.csv", "fluxgate_magnav_sgl2020/TL_segment_fluxA_mag1.csv", "magnav",
             slice(None))):
        fresh = convert_file(real_data / src, preset=preset).recording.subset(index)
        shipped = read_recording(small / name)
        assert np.array_equal(shipped.t, fresh.t), name
        assert np.array_equal(shipped.fields["s1"], fresh.fields["s1"]), name
        assert (shipped.f_ref is None) == (fresh.f_ref is None)
        assert shipped.metadata["source_sha256"] == fresh.metadata["source_sha256"]


def test_shipped_excerpts_read_without_the_sources(repo_root):
    small = repo_root / "data" / "real-small"
    sphere = read_recording(small / "hmc5883l_full_sphere.csv", sensors=["s1"])
    static = read_recording(small / "hmc5883l_static.csv", sensors=["s1"])
    flight = read_recording(small / "magnav_fluxA.csv", sensors=["s1"])
    assert (sphere.n, static.n, flight.n) == (2048, 2000, 1000)
    assert flight.f_ref is not None
    assert 100 < static.fields["s1"].std(axis=0).max() < 250  # one to two HMC5883L counts
    for toml in ("hmc5883l.toml", "magnav.toml"):
        assert read_array(small / toml).names == ["s1"]
    total = sum(p.stat().st_size for p in small.iterdir())
    assert total < 300_000
    assert (small / "README.md").exists() and list(small.glob("LICENCE*"))

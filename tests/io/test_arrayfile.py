"""The array TOML: valid files, and every mistake named with its line and column."""

from __future__ import annotations

import numpy as np
import pytest

from bayescal.errors import InputError
from bayescal.io.arrayfile import array_from_dict, read_array

GOOD = """\
name = "pair"
reference = "a"
sensor_type = "mems"

[field]
total_nT = 48000.0
sd_nT = 30.0

[[sensors]]
name = "a"
position_m = [0.1, 0.0, 0.0]

[[sensors]]
name = "b"
position_m = [-0.1, 0, 0]
sensor_type = "fluxgate"

[priors]
offset_sd_nT = 300.0

[acquisition]
columns = ["t", "a_x", "a_y", "a_z", "-", "b_x", "b_y", "b_z", "-"]
scale_nT = 0.5
"""


def test_shipped_arrays_read(repo_root):
    cross = read_array(repo_root / "data" / "cross4-demo.toml")
    assert cross.names == ["s1", "s2", "s3", "s4"] and cross.reference == "s1"
    assert cross.positions.shape == (4, 3) and cross.field.total() == 54000.0
    ring = read_array(repo_root / "data" / "ring8.toml")
    assert len(ring.names) == 8 and ring.ref_index == 0


def test_good_file(write_file):
    a = read_array(write_file("pair.toml", GOOD))
    assert a.name == "pair" and a.names == ["a", "b"] and a.ref_index == 0
    assert a.sensor_type == "mems" and a.sensors[1].sensor_type == "fluxgate"
    assert np.array_equal(a.positions, [[0.1, 0, 0], [-0.1, 0, 0]])
    assert a.field.total_nT == 48000.0 and a.field.sd_nT == 30.0
    assert a.priors == {"offset_sd_nT": 300.0}
    assert a.acquisition["scale_nT"] == 0.5


def test_name_defaults_to_file_stem(write_file):
    text = GOOD.replace('name = "pair"\n', "")
    assert read_array(write_file("my-rig.toml", text)).name == "my-rig"


def test_field_from_igrf(write_file):
    text = GOOD.replace("total_nT = 48000.0",
                        "latitude_deg = 50.0\nlongitude_deg = 10.0\ndate = 2026-12-14")
    a = read_array(write_file("igrf.toml", text))
    assert a.field.total_nT is None and a.field.date == "2026-12-14"
    assert 48_000 < a.field.total() < 50_500


def _err(write_file, text, name="bad.toml"):
    p = write_file(name, text)
    with pytest.raises(InputError) as e:
        read_array(p)
    assert e.value.path == str(p)
    assert "\n" not in str(e.value)
    return e.value


@pytest.mark.parametrize("old, new, line, col, words", [
    ('reference = "a"', 'reference = "zz"', 2, 13, "reference 'zz' is not one of the sensors"),
    ("position_m = [-0.1, 0, 0]", "position_m = [-0.1, 0]", 15, 14, "position_m must be [x, y, z]"),
    ('name = "b"', 'name = "a"', 14, 8, "sensor name 'a' appears twice"),
    ("sd_nT = 30.0", "sd_nT = 30.0\nsd = 3", 8, 6, "unknown key 'sd' in [field]"),
    ('sensor_type = "fluxgate"', 'kind = "fluxgate"', 16, 8, "unknown key 'kind' in sensor 2"),
    ('name = "pair"', 'name = "pair"\ncolour = 1', 2, 10, "unknown key 'colour'"),
    ("offset_sd_nT = 300.0", "offset_sd = 300.0", 19, 13, "unknown key 'offset_sd' in [priors]"),
    ("offset_sd_nT = 300.0", "offset_sd_nT = -3.0", 19, 16, "[priors] offset_sd_nT must be > 0"),
    ("scale_nT = 0.5", "scale_nT = 0", 23, 12, "scale_nT must be > 0"),
    ("scale_nT = 0.5", "gain = 2", 23, 8, "unknown key 'gain' in [acquisition]"),
    ("sd_nT = 30.0", "sd_nT = -1.0", 7, 9, "[field] sd_nT must be > 0"),
    ("total_nT = 48000.0", 'total_nT = "48000"', 6, 12, "total_nT must be a number"),
    ("total_nT = 48000.0", "total_nT = nan", 6, 12, "total_nT must be finite"),
    ("total_nT = 48000.0", "latitude_deg = 50.0", 6, 16, "[field] lacks longitude_deg"),
    ("total_nT = 48000.0", "", 5, 2, "[field] has no total_nT"),
    ("total_nT = 48000.0", "total_nT = 48000.0\nlatitude_deg = 5", 7, 16, "not both"),
    ("total_nT = 48000.0", "latitude_deg = 95\nlongitude_deg = 1\ndate = 2020-01-01", 6, 16,
     "latitude_deg 95 is outside"),
    ("total_nT = 48000.0", "latitude_deg = 5\nlongitude_deg = 1\ndate = 2040-01-01", 8, 8,
     "outside the IGRF's validity"),
    ("total_nT = 48000.0", 'latitude_deg = 5\nlongitude_deg = 1\ndate = "June"', 8, 8,
     "not YYYY-MM-DD"),
    ('name = "b"', 'name = "b c"', 14, 8, "needs a name of letters"),
    ('sensor_type = "mems"', 'sensor_type = "squid"', 3, 15, "sensor_type must be one of"),
    ("sd_nT = 30.0", "sd_nT = 30.0 30", 7, 14, "not valid TOML"),
    ("[[sensors]]\nname = \"a\"", "[[sensors]\nname = \"a\"", 9, 10, "not valid TOML"),
])
def test_mistakes_name_line_and_column(write_file, old, new, line, col, words):
    assert old in GOOD
    err = _err(write_file, GOOD.replace(old, new, 1))
    assert words in str(err)
    assert (err.line, err.column) == (line, col), str(err)
    assert str(err).startswith(f"{err.path}:{line}: column {col}: ")


def test_no_field_table(write_file):
    text = GOOD.replace("[field]\ntotal_nT = 48000.0\nsd_nT = 30.0\n", "")
    assert "no [field] table" in str(_err(write_file, text))


def test_no_sensors_and_unclosed_toml(write_file):
    assert "needs at least one [[sensors]]" in str(_err(write_file, 'name = "x"\n'))
    err = _err(write_file, 'name = "x"\nlist = [1, 2\n')
    assert "not valid TOML" in str(err) and err.line == 2


def test_not_a_file(tmp_path, write_file):
    with pytest.raises(InputError, match="no such file"):
        read_array(tmp_path / "nope.toml")
    with pytest.raises(InputError, match="is a directory"):
        read_array(tmp_path)
    err = _err(write_file, b'name = "x"\n\x00\x01', "nul.toml")
    assert "binary" in str(err) and err.line == 2
    err = _err(write_file, b'name = "caf\xe9"\n', "latin1.toml")
    assert "not UTF-8" in str(err) and err.line == 1


def test_array_from_dict_without_text_names_the_file():
    with pytest.raises(InputError) as e:
        array_from_dict({"sensors": [{"name": "a"}], "reference": "b",
                         "field": {"total_nT": 5e4}}, "x.toml")
    assert str(e.value).startswith("x.toml: reference 'b'")
    a = array_from_dict({"sensors": [{"name": "a"}], "field": {"total_nT": 5e4}})
    assert a.name == "array" and a.reference == "a" and a.positions.tolist() == [[0, 0, 0]]


def test_igrf_total_field_and_its_limits(capsys):
    from bayescal.calib.igrf import IGRF_LAST, check_igrf_place_date, igrf_total_field

    # IGRF-14 at 50 N 10 E: about 49,240 nT in late 2026; weaker near the South Atlantic Anomaly
    assert 49_000 < igrf_total_field(50.0, 10.0, 0.0, "2026-12-14") < 49_500
    assert 22_000 < igrf_total_field(-32.89, -68.85, 800.0, "2025-01-01") < 24_000
    assert igrf_total_field(50.0, 10.0, 0.0, IGRF_LAST) > 0
    assert capsys.readouterr().out == ""  # ppigrf's own warnings never reach stdout
    for args, key in (((91, 0, 0, "2020-01-01"), "latitude_deg"),
                      ((0, 400, 0, "2020-01-01"), "longitude_deg"),
                      ((0, 0, float("nan"), "2020-01-01"), "altitude_m"),
                      ((0, 0, 0, "2030-01-02"), "date"),
                      ((0, 0, 0, "14/12/2026"), "date")):
        with pytest.raises(InputError) as e:
            check_igrf_place_date(*args)
        assert e.value.column == key
    with pytest.raises(InputError, match="outside the IGRF"):
        igrf_total_field(0, 0, 0, "1899-12-31")


def test_sensor_type_given_or_defaulted():
    doc = {"field": {"total_nT": 50000.0},
           "sensors": [{"name": "a", "position_m": [0, 0, 0]},
                       {"name": "b", "position_m": [1, 0, 0], "sensor_type": "mems"}]}
    a = array_from_dict(doc)
    assert [s.sensor_type_given for s in a.sensors] == [False, True]
    assert a.sensors[0].sensor_type == "fluxgate"
    b = array_from_dict({**doc, "sensor_type": "fluxgate"})
    assert all(s.sensor_type_given for s in b.sensors)

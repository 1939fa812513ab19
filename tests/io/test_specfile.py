"""The acceptance spec file: every error names file, line and column."""

import pytest

from bayescal.errors import InputError
from bayescal.io.specfile import read_spec


def _spec(tmp_path, text):
    p = tmp_path / "spec.toml"
    p.write_text(text, encoding="utf-8")
    return p


@pytest.mark.parametrize("text, line, col, words", [
    ("[acceptance]\nprobability = 0.95\n\n[requirements]\nofset_abs_max_nT = 500\n",
     5, 20, "unknown key 'ofset_abs_max_nT'"),
    ("[acceptance]\nprobability = 1.5\n[requirements]\nnoise_nT_max = 3\n", 2, 15, "<= 1"),
    ("[requirements]\nnoise_nT_max = \"three\"\n", 2, 16, "must be a number"),
    ("[requirements]\nnoise_nT_max = -3\n", 2, 16, "must be > 0"),
    ("[requirements]\nnoise_nT_max = = 3\n", 2, 16, "not valid TOML"),
    ("[acceptance]\nlevel = 0.9\n[requirements]\nnoise_nT_max = 3\n", 2, 9, "unknown key 'level'"),
])
def test_spec_errors_name_line_and_column(tmp_path, text, line, col, words):
    p = _spec(tmp_path, text)
    with pytest.raises(InputError) as e:
        read_spec(p)
    msg = str(e.value)
    assert words in msg
    assert f"{p}:{line}: column {col}:" in msg, msg


def test_spec_reads_limits_in_file_order(tmp_path):
    p = _spec(tmp_path, "[acceptance]\nprobability = 0.9\n[requirements]\n"
                        "tmi_rms_nT_max = 5\noffset_abs_max_nT = 500\n")
    spec = read_spec(p)
    assert spec.probability == 0.9
    assert list(spec.requirements) == ["tmi_rms_nT_max", "offset_abs_max_nT"]

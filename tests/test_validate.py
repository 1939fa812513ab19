"""The honesty study script in a small version (scripts/validate.py; the big one by hand)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _load():
    spec = importlib.util.spec_from_file_location("validate", ROOT / "scripts" / "validate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_small_study_writes_a_table_per_regime(tmp_path):
    v = _load()
    rc = v.main(["--attitudes", "sphere", "planar", "--epochs", "300", "--kinds", "fluxgate",
                 "--arrays-of", "cross4", "--arrays", "1", "--draws", "100",
                 "--out", str(tmp_path)])
    assert rc == 0
    md = (tmp_path / "validation.md").read_text()
    assert "| sphere/300/fluxgate/cross4 | 1 | 0 |" in md
    assert "| planar/300/fluxgate/cross4 | 1 | 0 |" in md
    assert "## Rank histograms" in md and (tmp_path / "validation_ranks.png").exists()
    res = json.loads((tmp_path / "validation_results.json").read_text())["results"]
    assert len(res) == 2 and not any("error" in r for r in res)
    assert all(r["type_chosen"] == ["fluxgate"] for r in res)      # withheld, chosen right
    sphere = next(r for r in res if r["attitudes"] == "sphere")
    # the truth comes from the hardware ranges; a full sphere of 300 epochs must cover it
    assert sum(sphere["offsets"]["inside"]) >= 9
    assert 0.7 <= sphere["tensor"]["inside"] / sphere["tensor"]["total"] <= 1.0
    # the planar turn's undetermined directions are measured and as wide as the prior
    planar = next(r for r in res if r["attitudes"] == "planar")
    assert planar["identifiability"]["undetermined_ratio_min"] > 0.8
    # what the data determine is at its posterior's width: z-scores of the truth along
    # the determined principal directions (most of the 45 on the sphere, fewer planar)
    for r in (sphere, planar):
        z = np.asarray(r["determined"]["z"])
        assert len(z) >= 20 and 0.6 < np.sqrt(np.mean(z**2)) < 1.6
    assert len(sphere["determined"]["z"]) > len(planar["determined"]["z"])
    assert "determined: 90 % / z rms" in md

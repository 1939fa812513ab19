"""Held-out validation: interleaved blocks; honest bands hold 85-95 % of held-out epochs."""

from __future__ import annotations

import numpy as np

from bayescal.calib.holdout import MIN_EPOCHS, block_split, holdout, holdout_warnings


def test_blocks_interleave_and_are_not_alternate_rows():
    train, test = block_split(1000, 10)
    assert train.sum() == test.sum() == 500
    assert np.all(train[:100]) and np.all(test[100:200]) and np.all(train[800:900])
    assert np.all(test[900:])
    assert np.count_nonzero(np.diff(train.astype(int))) == 9  # 10 blocks, 9 boundaries


def test_clean_data_band_is_honest(cross_sim, cross_array):
    x = cross_sim.recording.stacked(cross_array.names)
    F = np.full(len(x), cross_array.field.total())
    h = holdout(x, F, cross_array.ref_index, cross_array.names)
    assert h["train_epochs"] + h["test_epochs"] == len(x)
    for s, v in h["sensors"].items():
        assert 0.85 <= v["band_coverage"] <= 0.95, s
        assert 0.85 < v["ratio"] < 1.2, s
        assert v["verdict"] == "honest"
    assert holdout_warnings(h) == []


def test_too_small_band_is_said(cross_sim, cross_array):
    """Noise that grows over the recording: the held-out blocks see more than the training."""
    x = cross_sim.recording.stacked(cross_array.names).copy()
    n = len(x)
    rng = np.random.default_rng(0)
    _train, test = block_split(n)
    x[test] += rng.normal(0, 4.0, size=x[test].shape)
    h = holdout(x, np.full(n, cross_array.field.total()), 0, cross_array.names)
    assert all(v["verdict"] == "too narrow" for v in h["sensors"].values())
    assert any(w.startswith("holdout:") for w in holdout_warnings(h))


def test_few_epochs_no_holdout(cross_array):
    x = np.ones((MIN_EPOCHS - 1, 4, 3))
    assert holdout(x, np.ones(len(x)), 0, cross_array.names) is None

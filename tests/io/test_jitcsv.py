"""The compiled CSV writer writes the vectorised writer's bytes, odd values included."""

import numpy as np
import pytest

from bayescal.io import jitcsv
from bayescal.io.fastcsv import format_block

numba = pytest.importorskip("numba")


def odd_block(n, decimals, seed):
    """Columns of n values: Gaussian at several scales plus the values that trip writers."""
    rng = np.random.default_rng(seed)
    C = len(decimals)
    V = rng.normal(0, 3e4, (C, n)) * rng.choice([1e-6, 1e-3, 1.0, 30.0], (C, n))
    odd = [0.0, -0.0, -1e-12, 1e-12, -0.004, -0.005, 0.005, 0.125, -0.125, 2.5, -2.5,
           0.285, 1.005, 999999.994, 999999.996, -999999.995, 1e6, -1e6, 123456789.125,
           -98765432.1, 5e9, -7.25e10, 1 / 3, -2 / 3, 46774.87, -0.0049999999999]
    for j, d in enumerate(decimals):
        fits = [v for v in odd if abs(v) * 10.0 ** (d or 0) < 1e15]   # the compiled range
        V[j] = np.clip(V[j], -4e14 / 10.0 ** (d or 0), 4e14 / 10.0 ** (d or 0))
        V[j, :len(fits)] = rng.permutation(fits)
    return V


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_same_bytes_as_the_vectorised_writer(seed):
    decimals = [3, 0, 1, 2, 2, 4, 5, 6, 2, 3, 7, 9, 8, 2]
    V = odd_block(4000, decimals, seed)
    cols = [v.copy() for v in V]
    want = format_block([c.copy() for c in cols], decimals, engine="numpy")
    got = jitcsv.format_matrix(V, decimals)
    assert got is not None and got == want
    assert format_block(cols, decimals) == want            # what apply calls
    assert b"-0," not in got and b"\n-0," not in got and not got.startswith(b"-0.0,")


def test_tensor_like_block_same_bytes():
    """Magnitudes of a survey (nT, nT/m), the fast path of the vectorised writer."""
    rng = np.random.default_rng(5)
    V = np.concatenate([rng.normal(4.7e4, 2e3, (40, 3000)), rng.normal(0, 20, (40, 3000))])
    decimals = [2] * 40 + [3] * 20 + [4] * 20
    assert jitcsv.format_matrix(V, decimals) == format_block(list(V.copy()), decimals,
                                                             engine="numpy")


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 3e15])
def test_outside_its_range_it_declines_and_format_block_falls_back(bad):
    decimals = [2, 3]
    V = odd_block(50, decimals, 3)
    V[1, 17] = bad
    assert jitcsv.format_matrix(V, decimals) is None
    assert format_block(list(V), decimals) == format_block(list(V.copy()), decimals,
                                                           engine="numpy")


def test_g17_columns_take_the_vectorised_path():
    V = odd_block(50, [2, 2], 4)
    assert jitcsv.format_matrix(V, [2, None]) is None
    assert jitcsv.format_matrix(V, [2, 10]) is None
    assert format_block(list(V), [2, None]) == format_block(list(V.copy()), [2, None],
                                                            engine="numpy")


def test_without_numba_the_output_is_the_same(monkeypatch):
    decimals = [3, 2, 2, 4]
    V = odd_block(500, decimals, 6)
    with_jit = format_block(list(V.copy()), decimals)
    monkeypatch.setenv("BAYESCAL_NO_NUMBA", "1")
    monkeypatch.setattr(jitcsv, "_tried", False)
    monkeypatch.setattr(jitcsv, "_kernel", None)
    assert not jitcsv.available()
    assert format_block(list(V.copy()), decimals) == with_jit

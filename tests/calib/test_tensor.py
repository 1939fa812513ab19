"""The gradient tensor operator: the paper's cross formula, the general fit, its noise."""

from __future__ import annotations

import numpy as np
import pytest

from bayescal.calib.tensor import (
    TENSOR_COLUMNS,
    cross_layout,
    tensor_columns,
    tensor_operator,
    tensor_rms,
)
from bayescal.errors import InputError

CROSS = np.array([[0.1, 0, 0], [0, 0.1, 0], [-0.1, 0, 0], [0, -0.1, 0]])
RING = np.array([[0.15 * np.cos(a), 0.15 * np.sin(a), 0.0]
                 for a in np.radians(np.arange(0, 360, 45))])
RANDOM5 = np.random.default_rng(21).uniform(-0.2, 0.2, (5, 3))


def _traceless_symmetric(rng):
    a = rng.normal(0.0, 100.0, (3, 3))
    G = (a + a.T) / 2
    return G - np.trace(G) / 3 * np.eye(3)


def _linear_field(positions, B0, G):
    """B at each sensor of B(r) = B0 + G r: shape (S, 3)."""
    return B0 + positions @ G.T


def test_cross_layout():
    idx, d = cross_layout(CROSS)
    assert idx == (0, 1, 2, 3) and d == pytest.approx(0.1)
    # any order and any centre
    perm = CROSS[[3, 0, 2, 1]] + [1.0, -2.0, 0.5]
    idx, d = cross_layout(perm)
    assert idx == (1, 3, 2, 0) and d == pytest.approx(0.1)
    assert cross_layout(RING) is None
    assert cross_layout(RANDOM5[:4]) is None
    assert cross_layout(CROSS * [1.0, 1.5, 1.0]) is None  # not equal arms


def test_cross_formula_equals_the_general_fit():
    cross = tensor_operator(CROSS)
    lsq = tensor_operator(CROSS, method="lsq")
    assert cross.method == "cross" and lsq.method == "lsq"
    np.testing.assert_allclose(cross.matrix, lsq.matrix, atol=1e-12)
    # the paper's eq. 2 written out
    rng = np.random.default_rng(22)
    B = rng.normal(0.0, 1000.0, (50, 4, 3))
    G = cross(B)
    d2 = 0.2
    np.testing.assert_allclose(G[:, 0, 0], (B[:, 0, 0] - B[:, 2, 0]) / d2)
    np.testing.assert_allclose(G[:, 1, 1], (B[:, 1, 1] - B[:, 3, 1]) / d2)
    np.testing.assert_allclose(G[:, 0, 2], (B[:, 0, 2] - B[:, 2, 2]) / d2)
    np.testing.assert_allclose(G[:, 1, 2], (B[:, 1, 2] - B[:, 3, 2]) / d2)
    np.testing.assert_allclose(G[:, 0, 1], ((B[:, 1, 0] - B[:, 3, 0]) / d2
                                            + (B[:, 0, 1] - B[:, 2, 1]) / d2) / 2)
    np.testing.assert_allclose(G[:, 2, 2], -(G[:, 0, 0] + G[:, 1, 1]))
    np.testing.assert_allclose(lsq(B), G, atol=1e-9)


@pytest.mark.parametrize("positions", [CROSS, RING, RANDOM5], ids=["cross", "ring", "random5"])
def test_symmetric_traceless(positions):
    op = tensor_operator(positions)
    B = np.random.default_rng(23).normal(0.0, 1000.0, (40, len(positions), 3))
    G = op(B)
    assert G.shape == (40, 3, 3)
    np.testing.assert_array_equal(G, np.swapaxes(G, 1, 2))
    assert np.abs(np.trace(G, axis1=1, axis2=2)).max() < 1e-9


@pytest.mark.parametrize("positions", [CROSS, RING, RANDOM5], ids=["cross", "ring", "random5"])
def test_linear_field_recovered_exactly(positions):
    rng = np.random.default_rng(24)
    op = tensor_operator(positions)
    for _ in range(10):
        G = _traceless_symmetric(rng)
        B0 = rng.normal(0.0, 30000.0, 3)
        got = op(_linear_field(positions, B0, G)[None])[0]
        # exact up to round-off of a 30000 nT field
        np.testing.assert_allclose(got, G, rtol=0, atol=1e-8)
    # a uniform field has no gradient
    assert np.abs(op(np.broadcast_to(B0, (1, len(positions), 3)))).max() < 1e-8


def test_random_geometry_uses_least_squares():
    assert tensor_operator(RANDOM5).method == "lsq"
    assert tensor_operator(RING).method == "lsq"
    assert tensor_operator(CROSS).method == "cross"
    with pytest.raises(InputError, match="planar cross"):
        tensor_operator(RING, method="cross")


def test_geometries_without_a_tensor():
    line = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0.35, 0, 0], [-0.1, 0, 0]])
    with pytest.raises(InputError, match="not all on one line"):
        tensor_operator(line)
    oblique = np.outer(np.arange(6), [0.1, 0.05, -0.02])
    with pytest.raises(InputError, match="not all on one line"):
        tensor_operator(oblique)
    with pytest.raises(InputError, match="at least 4 sensors"):
        tensor_operator(CROSS[:3])


@pytest.mark.parametrize("positions", [CROSS, RING, RANDOM5], ids=["cross", "ring", "random5"])
def test_noise_sd_matches_monte_carlo(positions):
    S = len(positions)
    op = tensor_operator(positions)
    sig = np.linspace(1.0, 3.0, S)
    rng = np.random.default_rng(25)
    G = op(rng.normal(size=(40000, S, 3)) * sig[:, None])
    mc = np.array([np.std(c) for c in tensor_columns(G).values()])
    np.testing.assert_allclose(op.noise_sd(sig), mc, rtol=0.025)


def test_cross_noise_floor_is_the_papers():
    """sigma sqrt(2) / 2d for G_xx, G_yy, G_xz, G_yz; G_xy (a mean of two) 1/sqrt(2) of it,
    G_zz = -(G_xx + G_yy) sqrt(2) times it."""
    sd = tensor_operator(CROSS).noise_sd(np.ones(4))
    s = np.sqrt(2) / 0.2
    np.testing.assert_allclose(sd, [s, s / np.sqrt(2), s, s, s, s * np.sqrt(2)])


def test_tensor_columns_and_rms():
    G = np.zeros((2, 3, 3))
    G[0] = [[1, 2, 3], [2, 4, 5], [3, 5, -5]]
    cols = tensor_columns(G)
    assert tuple(cols) == TENSOR_COLUMNS
    assert [cols[c][0] for c in TENSOR_COLUMNS] == [1, 2, 3, 4, 5, -5]
    want = np.sqrt((1 + 4 + 9 + 16 + 25 + 25) / 12)
    assert tensor_rms(G) == pytest.approx(want)

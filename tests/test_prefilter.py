"""FIR prefilter Phi (3.11)."""

from __future__ import annotations

import numpy as np
import pytest

from ddpp_opt.errors import InvalidParameterError
from ddpp_opt.prefilter import apply_prefilter, fir_matrix


def test_fir_matrix_structure_3_11():
    Phi = fir_matrix(8, 3)
    assert Phi.shape == (8, 6)  # N x (N - M + 1)
    assert np.allclose(Phi.sum(axis=0), 1.0)  # each column: M entries of 1/M
    assert np.all((Phi == 0) | np.isclose(Phi, 1 / 3))
    assert np.allclose(Phi[:3, 0], 1 / 3) and np.allclose(Phi[5:, 5], 1 / 3)


def test_apply_equals_matrix_product():
    Y = np.random.default_rng(0).standard_normal((3, 20))
    for M in (1, 2, 6, 20):
        assert np.allclose(apply_prefilter(Y, M), Y @ fir_matrix(20, M))


def test_prefilter_reduces_white_noise_variance_by_M():
    """(3.9)-(3.10): the mean of M samples of white noise has variance sigma^2 / M."""
    e = np.random.default_rng(1).standard_normal((1, 200_000))
    assert np.var(apply_prefilter(e, 6)) == pytest.approx(1 / 6, rel=0.02)


def test_order_out_of_range():
    with pytest.raises(InvalidParameterError, match=r"prefilter: expected an integer in \[1, 5\]"):
        fir_matrix(5, 6)
    with pytest.raises(InvalidParameterError, match="prefilter"):
        apply_prefilter(np.zeros((1, 4)), 0)

"""Reference models: canonical form (m = 1), block forms (m >= 2), validation."""

from __future__ import annotations

import numpy as np
import pytest

from ddpp_opt import Target
from ddpp_opt.errors import (
    DimensionError,
    InvalidParameterError,
    UncontrollableError,
    UnstablePoleWarning,
)
from ddpp_opt.target import block_sizes


def same_set(a, b, tol=1e-9):
    from ddpp_opt.metrics import eig_distance

    return eig_distance(a, b, "optimal") <= tol


def test_single_input_is_controllable_canonical_form():
    poles = [0.8, 0.9, 0.9 + 0.05j, 0.9 - 0.05j]  # (2.11)
    t = Target.from_poles(poles)
    coeffs = np.real(np.poly(poles))
    assert np.allclose(t.Ad[:-1], np.eye(4, 4, 1)[:-1])
    assert np.allclose(t.Ad[-1], -coeffs[:0:-1])
    assert np.allclose(t.Bd.ravel(), [0, 0, 0, 1])
    assert same_set(t.poles, poles)


@pytest.mark.parametrize("n,m", [(3, 2), (4, 2), (5, 3), (4, 3), (6, 3), (4, 4)])
def test_block_forms_have_the_poles_and_generic_indices(n, m):
    rng = np.random.default_rng(n * 10 + m)
    k = n // 2
    pairs = rng.uniform(0.1, 0.6, k // 2) + 1j * rng.uniform(0.05, 0.3, k // 2)
    poles = np.concatenate([pairs, pairs.conj(), rng.uniform(-0.9, 0.9, n - 2 * pairs.size)])
    t = Target.from_poles(poles, m)
    assert same_set(t.poles, poles)
    # controllability indices from the Krylov ranks equal the generic ones
    ranks = [np.linalg.matrix_rank(np.hstack([np.linalg.matrix_power(t.Ad, j) @ t.Bd
                                              for j in range(i)])) for i in range(1, n + 1)]
    counts = np.diff([0] + ranks)  # counts[j] = number of indices > j
    indices = [int(np.sum(counts > i)) for i in range(m)]
    assert indices == block_sizes(n, m)


def test_complex_pairs_that_do_not_fit_blocks_are_chained():
    poles = [0.5 + 0.1j, 0.5 - 0.1j, 0.3 + 0.2j, 0.3 - 0.2j]  # two pairs, blocks (2, 1, 1)
    t = Target.from_poles(poles, 3)
    assert same_set(t.poles, poles) and t.m == 3


def test_repeated_poles_spread_over_blocks():
    t = Target.from_poles([0.5, 0.5, 0.5, 0.5], 2)
    assert same_set(t.poles, [0.5] * 4, tol=1e-6)
    assert np.allclose(t.Ad[:2, 2:], 0) and np.allclose(t.Ad[2:, :2], 0)


def test_controllability_test_does_not_depend_on_the_units():
    """validate.check_controllable balances the pair first: a stiff companion pair (poles -10
    and -1e4, B = [0; 1]) is controllable (its ZOH pair is placed by place_poles), but its
    unbalanced relative PBH value of 1e-9 failed the 1e-9 test; and a pair that passes keeps
    passing in states of units 1e-6 and 1e6, while an uncontrollable one fails in any units."""
    from ddpp_opt.validate import check_controllable

    A, B = np.array([[0.0, 1.0], [-1e5, -10010.0]]), np.array([[0.0], [1.0]])
    check_controllable("stiff", A, B)
    S = np.diag([1e-6, 1e6])
    check_controllable("units", np.linalg.solve(S, A @ S), np.linalg.solve(S, B))
    Au, Bu = np.array([[0.1, 0.3], [0.0, 0.2]]), np.array([[1.0], [0.0]])
    for s in (1e-6, 1.0, 1e6):
        S = np.diag([1.0, s])
        with pytest.raises(UncontrollableError, match="the mode at 0.2 cannot be moved"):
            check_controllable("u", np.linalg.solve(S, Au @ S), np.linalg.solve(S, Bu))
    check_controllable("tiny A", np.diag([1e-12, 3e-12]), np.eye(2))  # B alone reaches all


def test_validation():
    with pytest.raises(InvalidParameterError, match="poles: the poles must form a self-conj"):
        Target.from_poles([0.1 + 0.2j, 0.3])
    with pytest.raises(InvalidParameterError, match=r"m: expected an integer in \[1, 2\]"):
        Target.from_poles([0.1, 0.2], 3)
    with pytest.raises(UncontrollableError, match=r"\(Ad, Bd\): the pair is not controllable"):
        Target(np.diag([0.1, 0.2]), np.array([[1.0], [0.0]]))
    with pytest.raises(DimensionError, match="Ad: expected a square matrix"):
        Target(np.zeros((2, 3)), np.zeros((2, 1)))
    with pytest.raises(DimensionError, match="Bd: expected 2 rows"):
        Target(np.eye(2), np.zeros((3, 1)))
    with pytest.warns(UnstablePoleWarning, match="on or outside the unit circle"):
        Target.from_poles([1.0, 0.5])

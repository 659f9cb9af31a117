"""Metrics: Table 3.1's initial column from the printed (3.31)-(3.35), sorting, pairing."""

from __future__ import annotations

import numpy as np
import pytest
from problems import A1, A1_PRINTED_ENTRY, A2, B1, B2, F1, F2, LAMBDA1, LAMBDA2, A1u, A2u, B1u, B2u

from ddpp_opt import metrics
from ddpp_opt.errors import DimensionError, InvalidParameterError


def test_table_3_1_initial_column_subsystem_1():
    """Table 3.1 (initial): dA1 = 0.5317, dB1 = 0.0025, dlambda(A1) = 0.0511.

    dB1 uses matrices rounded to 4 decimals: each entry of the difference carries up to 1e-4
    of print rounding, so ||dB|| is known to +-2e-4 (0.00244 computed).
    """
    assert metrics.model_error(A1u, A1) == pytest.approx(0.5317, abs=5e-5)  # (3.37)
    assert metrics.model_error(B1u, B1) == pytest.approx(0.0025, abs=2e-4)
    assert metrics.eig_error(A1, A1u) == pytest.approx(0.0511, abs=5e-4)  # (3.38)
    # section 3.3.2: "A1 has an unstable eigenvalue of 1.7838"
    assert metrics.spectral_radius(A1) == pytest.approx(1.7838, abs=5e-5)


def test_table_3_1_printed_a1_entry_is_a_typo():
    """The print's A1[3, 1] = 3.5299 contradicts Table 3.1 and section 3.3.2; 3.5399 fits."""
    printed = A1.copy()
    printed[3, 1] = A1_PRINTED_ENTRY
    assert metrics.model_error(A1u, printed) == pytest.approx(0.5388, abs=5e-5)  # not 0.5317
    assert metrics.spectral_radius(printed) == pytest.approx(1.7831, abs=5e-5)  # not 1.7838


def test_table_3_1_initial_column_subsystem_2():
    """Table 3.1 (initial): dB2 = 0.0004, dlambda(A_d2) = 0.0029 from (3.31), (3.34), (3.35)."""
    assert metrics.model_error(B2u, B2) == pytest.approx(0.0004, abs=1e-5)
    assert metrics.pole_error(A2, B2, F2, LAMBDA2) == pytest.approx(0.0029, abs=1e-4)  # (3.36)
    # dA2: the printed A2 entries are rounded to 1e-4 while their difference is 1e-3; the
    # print's 0.0001 cannot come from these rounded matrices (documented in docs/readings.md).
    assert metrics.model_error(A2u, A2) == pytest.approx(0.0010, abs=1e-6)


def test_pole_error_initial_gain_is_of_printed_order():
    """dlambda(A_d1) of the initial gain: printed 0.2426; the 4-digit print of A1, B1 and the
    gain of norm 125 shift the poles by ~0.02, so only the order can be checked."""
    assert 0.2 < metrics.pole_error(A1, B1, F1, LAMBDA1) < 0.3


def test_table_3_1_initial_dG_is_matlab_impulse_reading():
    """(3.39) as MATLAB's impulse of a discrete system (unit-area pulse, x(k) = A^(k-1) B / h):
    the printed dG1 = 42.333 lies inside the spread caused by the 4-digit print of the
    matrices; the plain reading x(k) = A^k B gives 8.2 and cannot be made to fit."""
    h = 0.1
    assert metrics.impulse_error(A1u, B1u, A1, B1) == pytest.approx(8.2, abs=0.1)
    rng = np.random.default_rng(0)

    def rounded(M):  # a matrix that prints like M: entries within half a unit of the 4th digit
        return M + rng.uniform(-5e-5, 5e-5, M.shape) * ~np.isin(M, (0.0, 1.0))

    spread = [metrics.impulse_error(rounded(A1u), rounded(B1u), rounded(A1), rounded(B1), h=h)
              for _ in range(1000)]
    assert min(spread) < 42.333 < max(spread)
    assert metrics.impulse_error(A1u, B1u, A1, B1, h=h) == pytest.approx(42.333, rel=0.03)


def test_matlab_sort_order():
    v = [0.5, -0.5, 0.3 - 0.4j, 0.3 + 0.4j, -0.1 - 0.0j, 2j]
    out = metrics.matlab_sort(v)
    # magnitudes 0.1, 0.5 x 4 (ties by angle in (-pi, pi]), 2
    expected = [-0.1, 0.3 - 0.4j, 0.5, 0.3 + 0.4j, -0.5, 2j]
    assert np.allclose(out, expected)


def test_optimal_pairing_never_worse_and_can_be_better():
    a = [1.0, 0.0]
    b = [0.1, 0.9j]  # sorted pairing: (0, 0.1)? magnitudes: a -> [0, 1], b -> [0.1, 0.9j]
    assert metrics.eig_distance(a, b, "sorted") == pytest.approx(abs(1 - 0.9j))
    c = [0.0, 1.0, 0.5]
    d = [0.98, 0.52, 0.02]  # sorted by magnitude pairs 0-0.02, 0.5-0.52, 1-0.98
    assert metrics.eig_distance(c, d, "optimal") == pytest.approx(0.02)
    e = [0.6, -0.6]
    f = [-0.61, 0.6]  # same magnitudes 0.6: angle sort puts 0.6 first in both sets
    assert metrics.eig_distance(e, f, "optimal") <= metrics.eig_distance(e, f, "sorted")
    rng = np.random.default_rng(0)
    for _ in range(20):
        x, y = rng.standard_normal(5), rng.standard_normal(5)
        assert metrics.eig_distance(x, y, "optimal") <= metrics.eig_distance(x, y) + 1e-15


def test_bottleneck_is_the_brute_force_minimum_over_pairings():
    """metrics.bottleneck (binary search over assignment thresholds, with shortcuts) equals
    the minimum over all permutations of the largest paired distance, ties and clusters
    included; a non-finite value gives inf (eig_distance's "optimal" pairing too)."""
    import itertools

    rng = np.random.default_rng(5)
    for trial in range(200):
        k = int(rng.integers(1, 6))
        a = rng.standard_normal(k) + 1j * rng.standard_normal(k) * (trial % 2)
        b = a[rng.permutation(k)] + rng.normal(0, 10.0 ** -rng.integers(0, 4), k)
        if trial % 5 == 0:
            b[:] = b[0]  # a cluster
        brute = min(max(abs(a[i] - b[j]) for i, j in enumerate(p))
                    for p in itertools.permutations(range(k)))
        assert metrics.bottleneck(a, b) == pytest.approx(brute, rel=1e-12, abs=1e-15)
    assert metrics.bottleneck([np.nan, 1.0], [0.0, 1.0]) == np.inf
    assert metrics.eig_distance([np.inf, 1.0], [0.0, 1.0], "optimal") == np.inf


def test_impulse_error_matches_scipy_dimpulse():
    """(3.39) with x(k) = A^k B equals scipy's impulse response y(k+1) = A^k B (C = I)."""
    from scipy.signal import dimpulse

    rng = np.random.default_rng(1)
    A, Ae = rng.standard_normal((2, 3, 3)) * 0.5
    B, Be = rng.standard_normal((2, 3, 1))
    C, D = np.eye(3), np.zeros((3, 1))
    y = np.asarray(dimpulse((A, B, C, D, 1.0), n=12)[1][0])
    ye = np.asarray(dimpulse((Ae, Be, C, D, 1.0), n=12)[1][0])
    expected = np.sqrt(np.sum((ye[1:12] - y[1:12]) ** 2))
    assert metrics.impulse_error(Ae, Be, A, B) == pytest.approx(expected, rel=1e-12)
    # MATLAB reading: y(0) = 0, y(k) = A^(k-1) B / h for k = 1..10
    expected_h = np.sqrt(np.sum((ye[:11] - y[:11]) ** 2)) / 0.5
    assert metrics.impulse_error(Ae, Be, A, B, h=0.5) == pytest.approx(expected_h, rel=1e-12)


def test_evaluate_keys_and_nonfinite():
    out = metrics.evaluate(F1, A1u, B1u, A1, B1, LAMBDA1)
    assert tuple(out) == metrics.METRICS
    assert out["dA"] == pytest.approx(0.5317, abs=5e-5)
    bad = metrics.evaluate(np.full((1, 4), np.nan), np.full((4, 4), np.nan), B1u, A1, B1, LAMBDA1)
    assert all(v == np.inf for v in bad.values())


def test_metric_errors_name_arguments():
    with pytest.raises(DimensionError, match="true: expected 4 rows"):
        metrics.model_error(A1, A2)
    with pytest.raises(DimensionError, match="eigenvalues: expected equal counts"):
        metrics.eig_distance([1, 2], [1])
    with pytest.raises(InvalidParameterError, match="pairing: unknown value 'best'"):
        metrics.eig_distance([1], [1], "best")
    with pytest.raises(DimensionError, match="poles: expected 4 poles"):
        metrics.pole_error(A1, B1, F1, LAMBDA2)

"""Tests of ddpp_opt.signals: shapes, distributions, determinism, the chirp and the PRBS."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st

from ddpp_opt.errors import DimensionError, InvalidParameterError
from ddpp_opt.signals import chirp, gaussian, prbs, uniform


@given(m=st.integers(1, 4), K=st.integers(1, 50), seed=st.integers(0, 2**32 - 1))
@settings(max_examples=30, deadline=None)
def test_uniform_shape_bounds_and_seed(m, K, seed):
    v = uniform(m, K, -0.5, 0.5, rng=seed)
    assert v.shape == (m, K)
    assert (v >= -0.5).all() and (v < 0.5).all()
    np.testing.assert_array_equal(v, uniform(m, K, -0.5, 0.5, rng=seed))


def test_uniform_per_channel_bounds_section_3_3_2():
    # v1 ~ U(-0.5, 0.5), v2 ~ U(-0.1, 0.1)
    v = uniform(2, 20000, [-0.5, -0.1], [0.5, 0.1], rng=1)
    assert np.abs(v[0]).max() <= 0.5 and np.abs(v[1]).max() <= 0.1
    assert np.abs(v[1]).max() > 0.099 and np.abs(v[0]).max() > 0.49
    # variance (b - a)^2 / 12 within a few standard errors
    np.testing.assert_allclose(v.var(axis=1), [1 / 12, 0.2**2 / 12], rtol=0.05)
    np.testing.assert_allclose(v.mean(axis=1), 0, atol=0.01)


def test_gaussian_moments_and_degenerate_std():
    v = gaussian(2, 40000, std=[0.1, 2.0], mean=[0.0, 1.0], rng=np.random.default_rng(5))
    np.testing.assert_allclose(v.std(axis=1), [0.1, 2.0], rtol=0.02)
    np.testing.assert_allclose(v.mean(axis=1), [0.0, 1.0], atol=0.03)
    np.testing.assert_array_equal(gaussian(1, 5, std=0.0, mean=3.0, rng=0), np.full((1, 5), 3.0))


def test_random_signals_do_not_touch_global_state():
    np.random.seed(123)
    state = np.random.get_state()[1].copy()
    uniform(2, 10, rng=None)
    gaussian(2, 10, rng=7)
    prbs(2, 10, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(np.random.get_state()[1], state)


def test_different_seeds_give_different_signals():
    assert not np.array_equal(uniform(1, 50, rng=1), uniform(1, 50, rng=2))
    assert not np.array_equal(prbs(1, 50, rng=1), prbs(1, 50, rng=2))


def test_chirp_matches_scipy_linear_chirp():
    h, K, f0, f1 = 0.1, 501, 0.01, 2.0
    t = h * np.arange(K)
    ref = scipy.signal.chirp(t, f0, t[-1], f1, method="linear", phi=-90)  # cos(. - pi/2)
    v = chirp(2, K, h, f0, f1, amplitude=[0.5, 0.1])
    np.testing.assert_allclose(v[0], 0.5 * ref, atol=1e-12)
    np.testing.assert_allclose(v[1], 0.1 * ref, atol=1e-12)


def test_chirp_with_equal_frequencies_is_a_sinusoid():
    v = chirp(1, 100, 0.01, 3.0, 3.0, amplitude=2.0, phase=0.3)
    t = 0.01 * np.arange(100)
    np.testing.assert_allclose(v[0], 2.0 * np.sin(2 * np.pi * 3.0 * t + 0.3), atol=1e-12)


@pytest.mark.parametrize("order", [3, 7, 10])
def test_prbs_is_a_maximum_length_sequence(order):
    P = 2**order - 1
    v = prbs(1, 3 * P, amplitude=0.2, order=order, rng=4)[0]
    assert set(np.unique(v)) == {-0.2, 0.2}
    np.testing.assert_array_equal(v[:P], v[P:2 * P])                # period 2^n - 1
    assert all(not np.array_equal(v[:P], v[p:p + P]) for p in range(1, P))  # not shorter
    assert (v[:P] > 0).sum() == 2 ** (order - 1)                    # balance


def test_prbs_hold_and_channels():
    v = prbs(2, 30, amplitude=[1.0, 3.0], order=5, hold=3, rng=0)
    assert v.shape == (2, 30)
    np.testing.assert_array_equal(v[:, 0::3], v[:, 1::3])
    np.testing.assert_array_equal(v[:, 0::3], v[:, 2::3])
    assert set(np.unique(np.abs(v[1]))) == {3.0}


def test_bad_signal_inputs():
    with pytest.raises(InvalidParameterError, match="m"):
        uniform(0, 10)
    with pytest.raises(InvalidParameterError, match="K"):
        gaussian(1, -1)
    with pytest.raises(InvalidParameterError, match="low"):
        uniform(1, 10, 1.0, -1.0)
    with pytest.raises(DimensionError, match="high"):
        uniform(2, 10, 0.0, [1.0, 2.0, 3.0])
    with pytest.raises(InvalidParameterError, match="std"):
        gaussian(1, 10, std=-1.0)
    with pytest.raises(InvalidParameterError, match="f1"):
        chirp(1, 10, 0.1, 0.0, 6.0)
    with pytest.raises(InvalidParameterError, match="h"):
        chirp(1, 10, 0.0, 0.0, 1.0)
    with pytest.raises(InvalidParameterError, match="order"):
        prbs(1, 10, order=17)
    with pytest.raises(InvalidParameterError, match="hold"):
        prbs(1, 10, hold=0)
    with pytest.raises(InvalidParameterError, match="rng"):
        uniform(1, 10, rng="seed")

"""One QR of the raw window for every fit made from it (ddpp_opt.window_qr, issue 13): each
factor it hands out gives the regression a direct lstsq / QR of the explicit columns gives."""

from __future__ import annotations

import numpy as np
import pytest
from problems import random_closed_loop

from ddpp_opt import evidence
from ddpp_opt.errors import InvalidParameterError
from ddpp_opt.identity import compress
from ddpp_opt.window_qr import WindowQR


def _window(n=4, m=2, seed=3, K=250, noise=1e-3, offset=0.0):
    """With ``offset`` 2: a bias 0.3 and a drift of 0.5 over the window as well."""
    _, _, _, traj = random_closed_loop(n, m, seed=seed, K=K, noise=noise)
    ramp = 0.5 * np.arange(K + 1) / K if offset == 2 else 0.0
    return traj.x + (0.3 if offset else 0.0) + ramp, traj.u


def _terms(N, offset):
    """The explicit deterministic regressors of an evidence ``offset`` (1, and k / N)."""
    return [np.ones((1, N)), np.arange(N)[None, :] / N][: int(offset)]


@pytest.mark.parametrize("offset", [False, True, 2])
def test_least_squares_fit_equals_lstsq(offset):
    x, u = _window(offset=2)
    fit = evidence.fit_ls(x, u, offset)
    Phi = np.vstack([x[:, :-1], u] + _terms(u.shape[1], offset))
    theta = np.linalg.lstsq(Phi.T, x[:, 1:].T, rcond=None)[0].T
    n, m = x.shape[0], u.shape[0]
    assert np.allclose(np.hstack([fit.A, fit.B]), theta[:, : n + m], rtol=0, atol=1e-10)
    if offset:
        assert np.allclose(fit.c, theta[:, n + m], rtol=0, atol=1e-10)
    assert (fit.d is None) == (offset != 2)
    if offset == 2:
        assert np.allclose(fit.d, theta[:, -1], rtol=0, atol=1e-10)
    E = x[:, 1:] - theta @ Phi
    assert np.allclose(fit.sigma, E @ E.T / (Phi.shape[1] - Phi.shape[0]), rtol=1e-8)


@pytest.mark.parametrize("offset", [False, True, 2])
@pytest.mark.parametrize("recorded", [False, True])
def test_iv_fit_equals_explicit_two_stage_least_squares(recorded, offset):
    """fit_iv from the window factor (the instruments as combinations of its columns) is the
    textbook 2SLS on k = 1 ... N-1: project the regressors on the instruments, then lstsq;
    its covariance factor is (P^T P)^-1 of the projected regressors P."""
    x, u = _window(noise=1e-2, offset=offset)
    n, m = x.shape[0], u.shape[0]
    N = u.shape[1]
    one = _terms(N, offset)
    if recorded:
        V = np.random.default_rng(5).uniform(-1, 1, u.shape)  # any recorded instrument
    else:
        X = np.vstack([x[:, :-1]] + one)
        V = u - np.linalg.lstsq(X.T, u.T, rcond=None)[0].T @ X
    fit = evidence.fit_iv(x, u, V if recorded else None, offset)
    Z = np.vstack([V[:, 1:], x[:, : N - 1], u[:, : N - 1]] + [o[:, 1:] for o in one])
    Phi = np.vstack([x[:, 1:N], u[:, 1:]] + [o[:, 1:] for o in one])
    Y = x[:, 2:]
    P = Z.T @ np.linalg.lstsq(Z.T, Phi.T, rcond=None)[0]  # projected regressors (N-1) x q
    theta = np.linalg.lstsq(P, Y.T, rcond=None)[0].T
    assert np.allclose(np.hstack([fit.A, fit.B]), theta[:, : n + m], rtol=0, atol=1e-9)
    if offset:
        assert np.allclose(fit.c, theta[:, n + m], rtol=0, atol=1e-9)
    if offset == 2:
        assert np.allclose(fit.d, theta[:, -1], rtol=0, atol=1e-9)
    E = Y - theta @ Phi
    assert np.allclose(fit.sigma, E @ E.T / (N - 1 - Phi.shape[0]), rtol=1e-7)
    G = np.linalg.inv(P.T @ P)
    assert np.allclose(fit.ginv, G, rtol=1e-7, atol=1e-9 * np.abs(G).max())


def test_combinations_of_the_factor_are_the_explicit_columns():
    """WindowQR.stack and r_of: the R factor of [D_x, D (y - A x - B u)] has the Gram matrix
    of the explicit columns (k = 1 ... N-1); xmax is the largest |x| of each state."""
    x, u = _window()
    n, m = x.shape[0], u.shape[0]
    A, B = np.random.default_rng(2).standard_normal((n, n)), np.ones((n, m))
    w = WindowQR(x, u)
    R = w.r_of("x", w.stack(("y", np.eye(n)), ("x", -A.T), ("u", -B.T)))
    C = np.vstack([x[:, 1:-1], x[:, 2:] - A @ x[:, 1:-1] - B @ u[:, 1:]]).T
    G = C.T @ C
    assert np.allclose(R.T @ R, G, rtol=0, atol=1e-11 * np.abs(G).max())
    assert np.array_equal(w.xmax, np.abs(x).max(axis=1))
    with pytest.raises(InvalidParameterError, match="names"):
        w.r("x", "xl")  # no x(k-1) at the first sample


@pytest.mark.parametrize("centre", [False, True])
def test_compressed_blocks_have_the_gram_of_the_data(centre):
    """WindowQR.compressed gives pseudo-samples with the Gram matrix of (x(k+1), x(k), u(k))
    (centred: of the centred data), as identity.compress does."""
    x, u = _window(offset=0.5)
    W = np.vstack([x[:, 1:], x[:, :-1], u])
    if centre:
        W = W - W.mean(axis=1, keepdims=True)
    Wc = np.vstack(WindowQR(x, u).compressed(centre))
    G = W @ W.T
    assert np.allclose(Wc @ Wc.T, G, rtol=0, atol=1e-11 * np.abs(G).max())
    if not centre:
        Wq = np.vstack(compress(x[:, 1:], x[:, :-1], u))
        assert np.allclose(Wq @ Wq.T, Wc @ Wc.T, rtol=0, atol=1e-11 * np.abs(G).max())


def test_fits_are_equivariant_under_channel_units_of_any_magnitude():
    """The window factor has no column scaling (Householder QR is columnwise backward
    stable): states in units 1e-9 ... 1e6 and inputs in 1e4 / 1e-5 give the LS and IV models
    of the unscaled window mapped by the units, to 1e-9 relative per entry."""
    x, u = _window(offset=0.3)
    sx, su = np.array([1e-9, 1.0, 1e6, 1e-3]), np.array([1e4, 1e-5])
    xs, us = x * sx[:, None], u * su[:, None]
    for fit_ in (lambda a, b, w: evidence.fit_ls(a, b, True, w),
                 lambda a, b, w: evidence.fit_iv(a, b, None, True, wqr=w)):
        ref, got = fit_(x, u, WindowQR(x, u)), fit_(xs, us, WindowQR(xs, us))
        A = sx[:, None] * ref.A / sx[None, :]
        B = sx[:, None] * ref.B / su[None, :]
        assert np.allclose(got.A, A, rtol=1e-9, atol=0)
        assert np.allclose(got.B, B, rtol=1e-9, atol=0)
        assert np.allclose(got.c, sx * ref.c, rtol=1e-9, atol=0)


def test_scaled_factor_is_the_factor_of_the_scaled_window():
    x, u = _window()
    V = np.random.default_rng(1).uniform(-1, 1, u.shape)
    sx, su = np.array([1e-3, 1.0, 10.0, 2.0]), np.array([5.0, 1e2])
    a = WindowQR(x, u, V).scaled(sx, su)
    b = WindowQR(x / sx[:, None], u / su[:, None], V / su[:, None])
    # R factors are unique up to the signs of their rows: compare R^T R
    assert np.allclose(a.R.T @ a.R, b.R.T @ b.R, rtol=1e-10, atol=1e-12)
    assert np.allclose(a.row0, b.row0)
    assert np.array_equal(a.xmax, b.xmax)  # |x| / s is monotone in |x|: the same maxima


def test_long_windows_are_factored_in_chunks():
    """More rows than window_qr.CHUNK: the chunked factor equals the one-shot QR's Gram."""
    from ddpp_opt import window_qr

    x, u = _window(n=3, m=1, K=window_qr.CHUNK + 500)
    w = WindowQR(x, u)
    N = u.shape[1]
    D = np.vstack([x[:, 1:N], u[:, 1:], np.ones((1, N - 1)), x[:, 2:], x[:, : N - 1],
                   u[:, : N - 1], np.arange(1, N)[None, :] / N]).T
    G = D.T @ D
    assert np.allclose(w.R.T @ w.R, G, rtol=0, atol=1e-10 * np.abs(G).max())


@pytest.mark.parametrize("offset,recorded", [(False, False), (True, False), (False, True),
                                             (2, False), (2, True)])
def test_noise_variance_from_the_factor_equals_the_one_from_the_residuals(offset, recorded):
    """evidence.noise_variance with the window factor (C0, C1 as small products of R) gives
    the estimates and z-values of the explicit residual time series (issue 13: no 2000-sample
    residual in the verdict)."""
    x, u = _window(noise=1e-2, offset=offset)
    V = np.random.default_rng(2).uniform(-1, 1, u.shape) if recorded else None
    w = WindowQR(x, u, V)
    iv = evidence.fit_iv(x, u, V, offset, evidence.fit_ls(x, u, offset, w), w)
    s1, z1, se1 = evidence.noise_variance(x, u, iv, offset, w)
    # the docstring's formulas on the explicit residual r(k) = x(k+1) - A x(k) - B u(k) - c
    N = u.shape[1]
    r = x[:, 1:] - iv.A @ x[:, :-1] - iv.B @ u - iv.c[:, None]
    if offset == 2:  # and the trend d k / N
        r -= iv.d[:, None] * np.arange(N)[None, :] / N
    c0, C1 = np.sum(r * r, axis=1) / N, r[:, 1:] @ r[:, :-1].T / (N - 1)
    a2 = np.sum(iv.A ** 2, axis=0)
    s0 = -np.einsum("ij,ij->j", iv.A, C1) / a2
    se0 = np.sqrt(np.einsum("ij,i,j->j", iv.A ** 2, c0, c0) / N) / a2
    z0 = s0 / se0
    assert np.allclose(s1, np.maximum(s0, 0), rtol=1e-10, atol=1e-14 * np.abs(s0).max())
    assert np.allclose(se1, se0, rtol=1e-9, atol=0)
    assert np.allclose(z1, z0, rtol=1e-9, atol=1e-9)
    assert (z0 > evidence.NOISE_Z).any()  # the data do carry measurement noise


@pytest.mark.parametrize("offset,recorded", [(False, False), (True, False), (False, True),
                                             (2, False), (2, True)])
def test_bias_compensated_fit_from_the_factor_equals_the_explicit_formula(offset, recorded):
    """evidence.fit_bc from the R factors (no pass over the data) gives the docstring's
    ``Theta = Y Phi^T (Phi Phi^T - N M)^-1``, residual covariance and sandwich covariance
    computed on the explicit 2000-sample regressors."""
    x, u = _window(noise=1e-2, offset=offset)
    F_rec = random_closed_loop(4, 2, seed=3)[2]  # u = F0 x0 + v, x0 the measured state
    V = u - F_rec @ x[:, :-1] if recorded else None
    n, m, N = x.shape[0], u.shape[0], u.shape[1]
    s = np.full(n, 1e-4)
    bc = evidence.fit_bc(x, u, V, s, offset)
    Phi = np.vstack([x[:, :-1], u] + _terms(N, offset))
    Y, q = x[:, 1:], Phi.shape[0]
    reg = np.vstack([x[:, :-1]] + _terms(N, offset))
    F0 = np.linalg.lstsq(reg.T, (u if V is None else u - V).T, rcond=None)[0].T[:, :n]
    M = np.zeros((q, q))
    M[:n, :n], M[:n, n:n + m] = np.diag(s), np.diag(s) @ F0.T
    G = Phi @ Phi.T
    Gi = np.linalg.inv(G - N * M)
    theta = Y @ Phi.T @ Gi
    E = Y - theta @ Phi
    assert np.allclose(np.hstack([bc.A, bc.B]), theta[:, :n + m], rtol=0, atol=1e-9)
    if offset:
        assert np.allclose(bc.c, theta[:, n + m], rtol=0, atol=1e-9)
    if offset == 2:
        assert np.allclose(bc.d, theta[:, -1], rtol=0, atol=1e-9)
    assert np.allclose(bc.sigma, E @ E.T / (N - q), rtol=1e-8, atol=0)
    assert np.allclose(bc.ginv, Gi @ G @ Gi.T, rtol=1e-8, atol=1e-14)


@pytest.mark.parametrize("shape", [(400, 9), (1999, 69), (70, 45), (45, 70), (300, 150)])
def test_r_factor_is_the_r_of_numpys_qr(shape):
    """window_qr._r_factor (dgeqrt for tall matrices, dgeqrf otherwise) gives numpy's R up to
    the signs of its rows, and does not depend on the memory order of its input."""
    from ddpp_opt.window_qr import _r_factor

    M = np.random.default_rng(4).standard_normal(shape)
    R0 = np.linalg.qr(M, mode="r")
    for A in (np.asfortranarray(M), np.ascontiguousarray(M)):
        R = _r_factor(A.copy())
        s = np.sign(np.diag(R)) * np.sign(np.diag(R0))
        assert R.shape == R0.shape
        assert np.allclose(s[:, None] * R, R0, rtol=0, atol=1e-12 * np.abs(R0).max())
    assert _r_factor(np.zeros((0, 3))).shape == (0, 3)

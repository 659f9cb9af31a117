"""The refined normal equations (ddpp_opt.backends.refined) and the identity as an operator
(ddpp_opt.operator), issue 13: the same least-squares solution as the QR and the dense lstsq,
without forming X, and a fall back to the QR where they do not apply."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from problems import random_closed_loop

from ddpp_opt import Trajectory, place
from ddpp_opt.backends import numpy_, refined
from ddpp_opt.identity import IdentityProblem, kron_system
from ddpp_opt.operator import gradient, residual_matrix
from ddpp_opt.target import Target


@pytest.mark.parametrize("n,m", [(3, 1), (3, 2), (4, 2), (5, 3)])
def test_operator_is_the_explicit_system(n, m):
    """residual_matrix / gradient are U - [X C] eta and [X C]^T r of the explicit (1.17),
    including the input-coupling columns (n = 3, m = 2 and n = 5, m = 3 have unequal
    indices)."""
    _, _, _, traj = random_closed_loop(n, m, seed=1, K=60, noise=1e-3)
    t = Target.from_poles(np.linspace(-0.7, 0.7, n), m)
    problem = IdentityProblem.from_window(*traj.window(), t)
    X, U = problem.XU
    rng = np.random.default_rng(0)
    eta = rng.standard_normal(problem.p)
    blocks = (problem.Y1, problem.Y0, problem.U0)
    E = residual_matrix(eta, blocks, t)
    assert np.allclose(E.ravel(), U - X @ eta, rtol=0, atol=1e-12 * np.abs(U).max())
    r = rng.standard_normal(X.shape[0])
    assert np.allclose(gradient(r.reshape(E.shape), blocks, t), X.T @ r, rtol=0,
                       atol=1e-12 * np.abs(X.T @ r).max())
    assert np.isclose(problem.residual(eta), np.linalg.norm(U - X @ eta), rtol=1e-12)


def _fast_sampled(h: float, seed: int = 0) -> IdentityProblem:
    """A random 4-state plant sampled at h (ZOH), process noise 1e-4: cond(X) grows as h
    falls (1e5 at h = 0.05, 2e6 at h = 0.001)."""
    from scipy.linalg import expm
    from scipy.signal import place_poles

    rng = np.random.default_rng(seed)
    n, m, K = 4, 1, 400
    M = expm(np.block([[rng.standard_normal((n, n)), rng.standard_normal((n, m))],
                       [np.zeros((m, n + m))]]) * h)
    A, B = M[:n, :n], M[:n, n:]
    F = -place_poles(A, B, np.exp(-np.linspace(1, 3, n) * h)).gain_matrix
    x, u = np.zeros((n, K + 1)), np.zeros((m, K))
    x[:, 0] = rng.standard_normal(n)
    for k in range(K):
        u[:, k] = F @ x[:, k] + rng.uniform(-1, 1, m)
        x[:, k + 1] = A @ x[:, k] + B @ u[:, k] + 1e-4 * rng.standard_normal(n)
    return IdentityProblem.from_window(x, u, Target.from_poles(np.exp(-np.linspace(2, 4, n) * h),
                                                               m))


def _problems():
    """Windows from noiseless to noisy, single and multi input, cond(X) from 1e2 (random
    closed loops) to 2e6 (fast-sampled plants)."""
    for n, m, noise, seed in [(4, 1, 0.0, 0), (4, 1, 1e-2, 1), (6, 2, 1e-3, 2), (8, 2, 0.0, 3),
                              (10, 3, 1e-3, 4), (12, 4, 1e-1, 5)]:
        _, _, _, traj = random_closed_loop(n, m, seed=seed, K=400, noise=noise)
        t = Target.from_poles(np.linspace(-0.8, 0.8, n), m)
        yield IdentityProblem.from_window(*traj.window(), t)
    for h in (0.05, 0.01, 0.001):
        yield _fast_sampled(h)


@pytest.mark.parametrize("problem", list(_problems()),
                         ids=lambda p: f"n{p.n}m{p.m}cond{p.cond_X:.0e}")
def test_refined_normal_equations_equal_the_qr_and_the_dense_lstsq(problem):
    """Where ls_refined applies (d = 0, cond < REFINE_COND_MAX) its eta equals the compressed
    QR's triangular solve and numpy's dense lstsq on the explicit Kronecker system."""
    if problem.family_dim:
        assert refined.ls_refined(problem) is None  # a solution family: the QR's business
        return
    out = refined.ls_refined(problem)
    assert out is not None
    eta, steps = out
    assert 1 <= steps <= refined.REFINE_STEPS
    R = replace(problem, memo={}).r_factor("compressed")
    eta_qr = numpy_.solve_triangular_ls(R, problem.p)
    X, U = kron_system(problem.Y1, problem.Y0, problem.U0, problem.target.Ad,
                       problem.target.Bd)
    eta_d = np.linalg.lstsq(X, U, rcond=None)[0]
    scale = np.linalg.norm(eta_d)
    # the dense lstsq itself is exact to about cond eps (4e-10 at cond 2e6)
    tol = max(1e-11, 1e3 * np.finfo(float).eps * problem.cond_X)
    assert np.linalg.norm(eta - eta_d) <= tol * scale
    assert np.linalg.norm(eta - eta_qr) <= tol * scale
    # cond_X read off the Cholesky factor (no QR; C = R up to the signs of its rows) is a
    # dtrcon estimate of cond_1(R): a lower bound, within 3x here
    fresh = replace(problem, memo={})
    refined.ls_refined(fresh)
    R11 = R[: problem.p, : problem.p]
    exact = np.linalg.norm(R11, 1) * np.linalg.norm(np.linalg.inv(R11), 1)
    assert exact / 3 <= fresh.cond_X <= exact * (1 + 1e-6)


def _collinear(n: int, m: int, delta: float) -> IdentityProblem:
    """A window whose last two states differ by ``delta`` times a random signal."""
    _, _, _, traj = random_closed_loop(n, m, seed=7, K=300)
    x = traj.x.copy()
    x[n - 1] = x[n - 2] + delta * x[n - 1]
    return IdentityProblem.from_window(x, traj.u, Target.from_poles(np.linspace(-0.5, 0.5, n), m))


@pytest.mark.parametrize("n,m,delta", [(4, 1, 1e-6), (8, 2, 1e-4), (8, 2, 1e-5)])
def test_refinement_above_the_former_bound_is_as_accurate_as_the_qr(n, m, delta):
    """Condition estimates of 5.7e7 - 2.7e8 (2-norm condition 2e7 - 8e7, above the former
    REFINE_COND_MAX = 1e7): the refinement converges (5 - 8 steps) and its eta is as close to
    the dense lstsq as the compressed QR's (measured 5.8e-10 / 7.6e-10, 7.1e-11 / 6.3e-11,
    7.7e-10 / 7.5e-10)."""
    problem = _collinear(n, m, delta)
    assert 1e7 < problem.cond_X < refined.REFINE_COND_MAX
    out = refined.ls_refined(problem)
    assert out is not None
    X, U = kron_system(problem.Y1, problem.Y0, problem.U0, problem.target.Ad,
                       problem.target.Bd)
    eta_d = np.linalg.lstsq(X, U, rcond=None)[0]
    R = replace(problem, memo={}).r_factor("compressed")
    eta_qr = numpy_.solve_triangular_ls(R, problem.p)
    qr_err = np.linalg.norm(eta_qr - eta_d)
    assert np.linalg.norm(out[0] - eta_d) <= 3 * qr_err + 1e-12 * np.linalg.norm(eta_d)


def test_ill_conditioned_windows_fall_back_to_the_qr():
    """Where the Cholesky factorization fails or the refinement does not contract, the normal
    equations are not used, and ls_fast's answer is the QR's (a nearly collinear pair of
    states: cond(X) ~ 1e9)."""
    problem = _collinear(4, 1, 1e-9)
    assert refined.ls_refined(problem) is None
    eta, message = numpy_.ls_fast(problem, "compressed")
    assert "refinement" not in message
    R = problem.r_factor("compressed")
    ref = numpy_.solve_triangular_ls(R, problem.p)
    if ref is not None:
        assert np.allclose(eta, ref)


def test_place_reports_the_refined_solve_and_matches_the_dense_path():
    """place(..., factorization="compressed") takes the refined path at n = 10, m = 2 and gives
    the gain of the dense factorization; residual and cond_X agree with the dense ones."""
    A, B, _, traj = random_closed_loop(10, 2, seed=11, K=600, noise=1e-3)
    poles = np.linspace(-0.6, 0.6, 10)
    kw = dict(method="ls", verify=False, realization="canonical")
    fast = place(traj, poles, solver_options={"factorization": "compressed"}, **kw)
    dense = place(traj, poles, solver_options={"factorization": "dense"}, **kw)
    assert "refinement" in fast.message
    assert np.allclose(fast.F, dense.F, rtol=0, atol=1e-9 * np.abs(dense.F).max())
    assert fast.residual == pytest.approx(dense.residual, rel=1e-9)
    assert fast.cond_X == pytest.approx(dense.cond_X, rel=0.5)  # two estimates of one number
    assert isinstance(traj, Trajectory)


@pytest.mark.parametrize("offset,prefilter,shared", [(False, None, False), (True, None, True),
                                                     (False, 3, True), (True, None, False)])
def test_residual_from_the_compressed_blocks_is_the_explicit_one(offset, prefilter, shared):
    """IdentityProblem.residual on a problem whose compressed data are at hand (N x fewer
    columns; from the shared window factor when there is one, centred with the offset)
    equals ||U - X eta|| of the explicit Kronecker system of its (centred, filtered) data, at
    any eta."""
    from ddpp_opt.window_qr import WindowQR

    _, _, _, traj = random_closed_loop(6, 2, seed=7, K=500, noise=1e-2)
    X0, U0 = traj.window()
    X0 = X0 + 0.3
    problem = IdentityProblem.from_window(
        X0, U0, Target.from_poles(np.linspace(-0.7, 0.7, 6), 2), prefilter, offset=offset,
        window_qr=WindowQR(X0, U0) if shared else None)
    assert (problem.window_qr() is not None) == shared
    blocks = problem.compressed()
    assert blocks[0].shape[1] < problem.Y1.shape[1]
    X, U = kron_system(problem.Y1, problem.Y0, problem.U0, problem.target.Ad,
                       problem.target.Bd)
    for eta in (np.linalg.lstsq(X, U, rcond=None)[0],
                np.random.default_rng(0).standard_normal(problem.p)):
        assert problem.residual(eta) == pytest.approx(np.linalg.norm(X @ eta - U), rel=1e-10)


def test_cond_X_without_a_solver_factor_comes_from_the_window_factor():
    """A formulation that factors no [X U] (eiv, two-step): cond_X is the dtrcon estimate of
    the R factor of the compressed system built from the shared window factor (no QR of the
    n N rows), the same number as from the dense R up to the estimate (within 3x here)."""
    from ddpp_opt.window_qr import WindowQR

    _, _, _, traj = random_closed_loop(4, 1, seed=3, K=400, noise=1e-3)
    X0, U0 = traj.window()
    t = Target.from_poles(np.linspace(-0.5, 0.5, 4), 1)
    shared = IdentityProblem.from_window(X0, U0, t, window_qr=WindowQR(X0, U0))
    alone = IdentityProblem.from_window(X0, U0, t)
    c_shared, c_alone = shared.cond_X, alone.cond_X
    assert "R/compressed" in shared.memo and "R/dense" not in shared.memo
    assert "R/dense" in alone.memo
    assert c_alone / 3 <= c_shared <= 3 * c_alone
    s = np.linalg.svd(alone.XU[0], compute_uv=False)  # cond_1 and cond_2 differ by <= p
    assert s[0] / s[-1] / shared.p <= c_shared <= shared.p * s[0] / s[-1]

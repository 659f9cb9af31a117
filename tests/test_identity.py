"""The identity (1.8)-(1.19): Kronecker form, recovery, family dimension, rank test (4.1)."""

from __future__ import annotations

import numpy as np
import pytest
from problems import random_closed_loop

from ddpp_opt import IdentityProblem, Target
from ddpp_opt.errors import DimensionError, RankDeficientError
from ddpp_opt.identity import family_dim, kron_system, recover
from ddpp_opt.regression import TLS


def test_kron_system_equals_the_matrix_identity_1_12():
    """X eta - U is the transposed (1.12) residual stacked column by column."""
    rng = np.random.default_rng(0)
    n, m, N = 3, 2, 7
    Y1, Y0 = rng.standard_normal((2, n, N))
    U0 = rng.standard_normal((m, N))
    Ad, Bd = rng.standard_normal((n, n)), rng.standard_normal((n, m))
    T, F = rng.standard_normal((n, n)), rng.standard_normal((m, n))
    X, U = kron_system(Y1, Y0, U0, Ad, Bd)
    assert X.shape == (n * N, (n + m) * n) and U.shape == (n * N,)
    eta = np.concatenate([T.ravel(), F.ravel()])  # (1.16): rows t_i, then rows f_j
    S1 = np.hstack([np.eye(n), np.zeros((n, m))])
    S2 = np.hstack([-Ad, Bd])
    TF = np.vstack([T, F])
    lhs = S1 @ TF @ Y1 + S2 @ TF @ Y0 - Bd @ U0  # (1.12) residual, n x N
    assert np.allclose(X @ eta - U, lhs.T.reshape(-1, order="F"))
    # the problem's (X, U) (built in place, issue 7) is the same system, plus coupling columns
    target = Target.from_poles([0.1, 0.2, 0.3], m)
    problem = IdentityProblem(Y1, Y0, U0, target)
    Xp, Up = problem.XU
    X2, U2 = kron_system(Y1, Y0, U0, target.Ad, target.Bd)
    assert np.array_equal(Xp[:, : X2.shape[1]], X2) and np.array_equal(Up, U2)
    assert Xp.shape[1] == X2.shape[1] + problem.family_dim  # n = 3, m = 2: one coupling column


def test_recover_1_19():
    A, B, _, traj = random_closed_loop(3, 1, seed=0)
    t = Target.from_poles([0.1, 0.2, 0.3])
    problem = IdentityProblem.from_window(*traj.window(), t)
    eta = np.linalg.lstsq(*problem.XU, rcond=None)[0]
    T, F, Ae, Be, W = recover(eta, t)
    assert np.allclose(Ae, np.linalg.solve(T, t.Ad @ T - t.Bd @ F))
    assert np.allclose(Be, np.linalg.solve(T, t.Bd)) and np.allclose(W, 1)
    assert np.allclose(Ae, A) and np.allclose(Be, B)
    # T maps the closed loop onto the reference model: T (A + B F) T^-1 = Ad (1.3)-(1.5)
    assert np.allclose(T @ (A + B @ F) @ np.linalg.inv(T), t.Ad)


@pytest.mark.parametrize("n,m,d", [(2, 1, 0), (4, 1, 0), (4, 2, 0), (3, 2, 1), (5, 2, 1),
                                   (4, 3, 2), (5, 3, 2), (6, 3, 0), (8, 3, 2)])
def test_family_dimension_r_times_m_minus_r(n, m, d):
    t = Target.from_poles(np.linspace(-0.8, 0.8, n), m)
    assert family_dim(t) == d
    # and the regression matrix of exact data has exactly that null space
    _A, _B, _, traj = random_closed_loop(n, m, seed=1)
    s = IdentityProblem.from_window(*traj.window(), t).singular_values
    assert np.sum(s < 1e-10 * s[0]) == d


def test_unequal_indices_need_the_input_coupling():
    """n = 3, m = 2: the printed identity (fixed B_d) has no exact solution for a random plant."""
    _A, _B, _, traj = random_closed_loop(3, 2, seed=0)
    t = Target.from_poles([0.2, 0.5, 0.7], 2)
    problem = IdentityProblem.from_window(*traj.window(), t)
    X, U = kron_system(problem.Y1, problem.Y0, problem.U0, t.Ad, t.Bd)
    printed_residual = np.linalg.norm(X @ np.linalg.lstsq(X, U, rcond=None)[0] - U)
    Xa, _ = problem.XU
    coupled_residual = np.linalg.norm(Xa @ np.linalg.lstsq(Xa, U, rcond=None)[0] - U)
    assert printed_residual > 1e-3 * np.linalg.norm(U)
    assert coupled_residual < 1e-10 * np.linalg.norm(U)


def test_rank_test_4_1_and_4_3_square_case():
    """(4.3): in canonical form with N = n + m, X is nonsingular iff (4.1) holds."""
    A, B, F0, traj = random_closed_loop(3, 1, seed=2)
    t = Target.from_poles([0.1, 0.2, 0.3])
    problem = IdentityProblem.from_window(*traj.window(0, 4), t)
    assert problem.rank == 4 and abs(np.linalg.det(problem.XU[0])) > 1e-12
    X0, U0 = np.zeros((3, 5)), np.zeros((1, 4))
    X0[:, 0] = [1.0, -0.3, 0.2]
    for k in range(4):  # no excitation: u = F0 x, so rank [X0 P2; U0] = 3
        U0[:, k] = F0 @ X0[:, k]
        X0[:, k + 1] = A @ X0[:, k] + B @ U0[:, k]
    X, _ = kron_system(X0[:, 1:], X0[:, :-1], U0, t.Ad, t.Bd)
    assert np.linalg.matrix_rank(X) < X.shape[0]
    with pytest.raises(RankDeficientError, match="rank .* = 3"):
        IdentityProblem.from_window(X0, U0, t)


def test_tls_v22_zero_is_degenerate():
    """A state that is always zero leaves T's column free: V22 = 0 (3.7) has no solution."""
    rng = np.random.default_rng(3)
    Y1, Y0 = rng.standard_normal((2, 2, 10))
    Y1[0] = Y0[0] = 0.0
    t = Target.from_poles([0.1, 0.2])
    problem = IdentityProblem(Y1, Y0, rng.standard_normal((1, 10)), t)
    sol = TLS().solve(problem)
    assert sol.status.value == "degenerate" and "V22" in sol.message


def test_window_shape_errors():
    t = Target.from_poles([0.1, 0.2])
    with pytest.raises(DimensionError, match="X0: expected 6 columns"):
        IdentityProblem.from_window(np.zeros((2, 5)), np.zeros((1, 5)), t)
    with pytest.raises(DimensionError, match="target: data have n = 3"):
        IdentityProblem.from_window(np.zeros((3, 6)), np.zeros((1, 5)), t)


@pytest.mark.parametrize("n,m", [(3, 1), (3, 2), (4, 2), (5, 3)])
def test_structured_paths_give_the_same_R(n, m):
    """compress / structured_gram (issue 7) are exact rewrites of [X U]^T [X U]."""
    from dataclasses import replace

    _, _, _, traj = random_closed_loop(n, m, seed=4, K=200, noise=1e-3)
    t = Target.from_poles(np.linspace(-0.7, 0.7, n), m)
    problem = IdentityProblem.from_window(*traj.window(), t, prefilter=3)
    X, U = problem.XU
    G = np.column_stack([X, U]).T @ np.column_stack([X, U])
    for structure in ("dense", "compressed", "normal"):
        R = replace(problem, structure=structure).R
        assert np.allclose(R.T @ R, G, rtol=0, atol=1e-12 * np.abs(G).max()), structure
    from ddpp_opt.operator import structured_gram

    assert np.allclose(structured_gram(problem.Y1, problem.Y0, problem.U0, t), G,
                       rtol=0, atol=1e-12 * np.abs(G).max())


def test_structure_choice_is_validated():
    from ddpp_opt.errors import InvalidParameterError

    _, _, _, traj = random_closed_loop(2, 1, seed=0)
    with pytest.raises(InvalidParameterError, match="structure: unknown value 'sparse'"):
        IdentityProblem.from_window(*traj.window(), Target.from_poles([0.1, 0.2]),
                                    structure="sparse")


@pytest.mark.parametrize("n,m", [(4, 1), (6, 2), (3, 2), (8, 2)])
def test_cond_x_estimate_brackets_the_exact_value(n, m):
    """cond_X is the dtrcon 1-norm estimate (d = 0; within a factor p of the 2-norm value) or
    the exact value (d > 0)."""
    _A, _B, _, traj = random_closed_loop(n, m, seed=2, noise=1e-3)
    problem = IdentityProblem.from_window(*traj.window(),
                                          Target.from_poles(np.linspace(-0.5, 0.5, n), m))
    est, exact, p = problem.cond_X, problem.cond_X_exact, problem.p
    if problem.family_dim > 0:
        assert est == exact
    else:
        assert exact / p <= est <= p * exact


def test_copies_share_the_r_factor_and_rank_and_targets_hit_the_caches():
    """replace() copies (another structure resolving to the same mode) reuse R and the rank;
    a different target or data do not; equal targets built anew hit the family_dim cache."""
    from dataclasses import replace

    from ddpp_opt.target import _family_dim

    _A, _B, _, traj = random_closed_loop(6, 2, seed=0, K=2000)  # "auto" compresses
    t = Target.from_poles(np.linspace(-0.5, 0.5, 6), 2)
    a = IdentityProblem.from_window(*traj.window(), t)
    b = replace(a, structure="compressed")
    assert b.R is a.R and b.rank == a.rank == 8
    assert replace(a, structure="dense").R is not a.R
    t2 = Target.from_poles(np.linspace(-0.4, 0.4, 6), 2)
    c = replace(a, target=t2)
    assert c.R is not a.R and np.allclose(c.R[-1, -1] ** 2, c.residual(
        np.linalg.lstsq(c.R[:-1, :-1], c.R[:-1, -1], rcond=None)[0]) ** 2)
    d = replace(a, Y1=a.Y1.copy())
    assert d.R is not a.R and np.allclose(np.abs(d.R), np.abs(a.R))
    assert family_dim(Target.from_poles(np.linspace(-0.5, 0.5, 6), 2)) == family_dim(t)
    # a target without the generic indices takes the SVD, cached on its bytes
    hits = _family_dim.cache_info().hits
    brunovsky = [Target(np.eye(4, k=1) - np.diag([0, 0, 1.0], 1), np.eye(4)[:, 2:])
                 for _ in range(2)]
    assert family_dim(brunovsky[0]) == family_dim(brunovsky[1]) >= 1
    assert _family_dim.cache_info().hits >= hits + 1


@pytest.mark.parametrize("n, m", [(4, 2), (3, 2), (5, 2), (7, 3), (6, 4), (20, 4), (8, 5), (4, 1)])
def test_generic_family_dim_equals_the_svd_nullity(n, m):
    """The O(n^2 m) shortcut of family_dim (generic controllability indices: r (m - r)) gives
    the nullity the SVD of the stabilizer map computes, on random pairs and on the
    block-companion targets."""
    import warnings

    from ddpp_opt.target import _family_dim, _generic_family_dim, _target_key

    rng = np.random.default_rng(n * 10 + m)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # random Ad: poles outside the unit circle
        pairs = [Target(rng.standard_normal((n, n)), rng.standard_normal((n, m)))
                 for _ in range(3)]
    pairs.append(Target.from_poles(np.linspace(-0.5, 0.5, n), m))
    q, r = divmod(n, m)
    for t in pairs:
        assert _generic_family_dim(t.Ad, t.Bd) == _family_dim(_target_key(t)) == r * (m - r)


def test_non_generic_indices_fall_back_to_the_svd():
    """Brunovsky indices (3, 1) for n = 4, m = 2 are not the generic (2, 2): the shortcut
    declines and the SVD gives the stabilizer's dimension."""
    from ddpp_opt.target import _generic_family_dim

    Ad = np.eye(4, k=1)
    Ad[2, 3] = 0.0  # chains x1 -> x2 -> x3 (input 1 at x3) and x4 (input 2)
    Bd = np.zeros((4, 2))
    Bd[2, 0] = Bd[3, 1] = 1.0
    assert _generic_family_dim(Ad, Bd) is None
    assert family_dim(Target(Ad, Bd)) >= 1


def test_near_non_generic_refined_targets_take_the_svd():
    """The refined targets of the battery's scipy-car plant (integrator chains) are within 1e-5
    of non-generic indices; the SVD finds a 2-dimensional near-family there, and family_dim
    must report it (the shortcut declines), as before the shortcut existed."""
    from ddpp_opt import battery as bt
    from ddpp_opt import place
    from ddpp_opt.target import _family_dim, _generic_family_dim, _target_key

    case = bt.make_case(bt.make_plant("scipy-car"), bt.CONDITIONS["meas-1e-3"], 0)
    t = place(case.traj, case.poles, method="tls").target
    assert _generic_family_dim(t.Ad, t.Bd) is None
    assert family_dim(t) == _family_dim(_target_key(t)) == 2


def test_family_dimension_is_cached_on_the_target_values():
    """Equal targets built anew (every place() call builds its own) hit the cache of
    family_dim, including the generic Krylov path (issue 13: the cache keyed on an
    identity-hashed Target never hit)."""
    from ddpp_opt import target as target_mod

    poles = np.linspace(-0.5, 0.5, 7)
    first = family_dim(Target.from_poles(poles, 3))
    before = target_mod._family_dim.cache_info()
    assert family_dim(Target.from_poles(poles, 3)) == first == 2  # n = 7, m = 3: r (m - r)
    after = target_mod._family_dim.cache_info()
    assert after.hits == before.hits + 1 and after.misses == before.misses


def test_the_canonical_target_of_given_poles_is_built_once():
    """as_target caches Target.from_poles on the poles' values (a study passes the same poles
    for every window): the same (immutable) Target, equal to a fresh from_poles, for real and
    complex poles given as arrays or lists."""
    from ddpp_opt.target import as_target

    for poles, m in ((np.linspace(-0.8, 0.8, 20), 4), ([0.5 + 0.1j, 0.5 - 0.1j, 0.3], 1)):
        a, b = as_target(poles, m, len(poles)), as_target(list(poles), m, len(poles))
        fresh = Target.from_poles(poles, m)
        assert a is b
        assert np.array_equal(a.Ad, fresh.Ad) and np.array_equal(a.Bd, fresh.Bd)
        assert np.array_equal(a.poles, fresh.poles)
        assert not a.Ad.flags.writeable

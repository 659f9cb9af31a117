"""The CasADi building blocks of the generated step against LAPACK / numpy (no compiler
needed: the SX Functions are evaluated by CasADi)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from problems import tls_window
from scipy.linalg import lapack

ca = pytest.importorskip("casadi")


def _factor(p):
    from ddpp_opt.codegen import symbolic as S
    from ddpp_opt.codegen.condest import inverse_norm1_estimate

    X = ca.SX.sym("X", p, p)
    b = ca.SX.sym("b", p)
    rows = [[X[i, j] for j in range(p)] + [b[i]] for i in range(p)]
    LU = S.lu_pivoted(rows, p)
    x = S.back_substitute(LU, p, [r[p] for r in LU])
    return ca.Function("f", [X, b], [ca.vertcat(*x), S.inverse_norm1(LU, p),
                                     inverse_norm1_estimate(LU, p),
                                     ca.vertcat(*[LU[i][j] for i in range(p)
                                                  for j in range(p)])])


def _matrices(p, count, seed=0):
    rng = np.random.default_rng(seed)
    for t in range(count):
        X = rng.standard_normal((p, p)) * 10.0 ** rng.uniform(-3, 3, (1, p))
        if t % 3 == 0:  # ill-conditioned (cond up to ~1e10)
            X = X @ np.diag(10.0 ** rng.uniform(-6, 0, p)) @ rng.standard_normal((p, p))
        yield X


@pytest.mark.parametrize("p", [1, 2, 5, 8])
def test_pivoted_lu_is_lapacks_and_the_norms_are_right(p):
    f = _factor(p)
    for X in _matrices(p, 60, seed=p):
        b = np.arange(1.0, p + 1)
        x, exact, est, lu = (np.array(v).ravel() for v in f(X, b))
        lu_lapack, piv, info = lapack.dgetrf(X)
        assert info == 0
        assert np.allclose(lu.reshape(p, p), lu_lapack, rtol=1e-6, atol=1e-12 * np.abs(X).max())
        assert np.allclose(x, np.linalg.solve(X, b), rtol=1e-6 * np.linalg.cond(X), atol=0)
        ninv = np.abs(np.linalg.inv(X)).sum(axis=0).max()
        assert exact[0] == pytest.approx(ninv, rel=1e-12 * np.linalg.cond(X, 1))
        rc = lapack.dgecon(lu_lapack, lapack.dlange("1", X), norm="1")[0]
        ref = 1.0 / (rc * lapack.dlange("1", X))  # dgecon's ||X^-1||_1
        assert est[0] == pytest.approx(ref, rel=max(1e-9, 1e-14 * np.linalg.cond(X, 1)))
        assert est[0] <= exact[0] * (1 + 1e-9)


def test_singular_matrix_reads_as_singular():
    from ddpp_opt.codegen import symbolic as S

    f = _factor(3)
    X = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 1.0, 1.0]])
    _, exact, est, _ = (float(np.array(v).ravel()[0]) for v in f(X, np.ones(3)))
    M = ca.SX.sym("M", 2, 2)
    Minv = S.inverse([[M[0, 0], M[0, 1]], [M[1, 0], M[1, 1]]])
    g = ca.Function("g", [M], [S.norm1(Minv)])
    assert not np.isfinite(exact) and float(g(np.ones((2, 2)))) == np.inf
    # inv = [[1/2, -1/8], [0, 1/4]]
    assert float(g(np.array([[2.0, 1.0], [0.0, 4.0]]))) == pytest.approx(0.5)


@pytest.mark.parametrize("warm", [False, True])
def test_tls_inverse_iteration_is_the_python_solvers_and_lapacks(warm):
    """window-tls building block: the SX inverse iteration equals ``TLSSolver.refine`` and
    the smallest right singular vector of LAPACK's SVD (cold: 50 steps; warm: 3)."""
    from ddpp_opt.codegen.condest import triangular_rcond
    from ddpp_opt.codegen.tls import tls_refine
    from ddpp_opt.online.solve import TLSSolver

    p = 6
    Rs, ws = ca.SX.sym("R", p + 1, p + 1), ca.SX.sym("w", p + 1)
    R = [[Rs[i, j] if j >= i else 0 for j in range(p + 1)] for i in range(p + 1)]
    eta, w, exact, nonexistent = tls_refine(R, [ws[i] for i in range(p + 1)], 3 if warm else 50)
    f = ca.Function("f", [Rs, ws], [ca.vertcat(*eta), exact, nonexistent,
                                    triangular_rcond(R, p)])
    rng = np.random.default_rng(5)
    for _ in range(20):
        XU, Rn, eta_ls = tls_window(rng, 40, p)
        solver = TLSSolver(p, 1e10)
        w0 = np.append(eta_ls, -1.0)
        if warm:  # a warm start: the previous sample's vector, slightly off
            solver.refine(Rn, eta_ls)
            w0 = solver.w + 1e-6 * rng.standard_normal(p + 1)
            solver.w = w0.copy()
        ref = solver.refine(Rn, eta_ls)
        out = f(Rn, w0)
        got = np.array(out[0]).ravel()
        assert float(out[1]) == 0 and float(out[2]) == 0
        assert np.allclose(got, ref, rtol=1e-10, atol=1e-12)
        v = np.linalg.svd(XU)[2][-1]
        assert np.allclose(got, v[:p] / -v[p], rtol=1e-7, atol=1e-9)
        rc = lapack.dtrcon(Rn[:p, :p], norm="1")[0]  # of R_11, as LSSolver
        assert float(out[3]) == pytest.approx(rc, rel=1e-9)


def _robot_definition():
    from ddpp_opt.codegen import estimator_of

    return estimator_of(Path(__file__).resolve().parent.parent / "formulations"
                        / "chapter-4-online.toml")


def _window(est, rng, u_scale=1.0):
    """A ring of n + m transitions of a random stable plant under random inputs, and its
    ``[X U]`` as the Python estimator builds it."""
    n, m = est.n, est.m
    A = 0.5 * rng.standard_normal((n, n)) / np.sqrt(n)
    B = rng.standard_normal((n, m))
    x, Z = rng.standard_normal(n), []
    for _ in range(n + m):
        u = u_scale * rng.standard_normal(m)
        x1 = A @ x + B @ u
        Z.append(np.concatenate([x, u, x1]))
        x = x1
    Z = np.array(Z)
    return Z, est.pipeline.data.map.rows(Z).copy()


def test_structured_operator_is_the_inverse_of_x_and_its_transpose():
    """``structured.operator``: ``X^-1 v`` (by the LUs and by the explicit inverses) and, by
    CasADi's reverse mode, ``X^-T v``, against numpy on random windows."""
    from ddpp_opt.codegen import structured as T

    est = _robot_definition()
    n, p = est.n, est.n * (est.n + est.m)
    ring, v = ca.SX.sym("ring", (n + 1) * (2 * n + 1)), ca.SX.sym("v", p)
    fac = T.factors(ring, n)
    a = np.asarray(est.target.Ad)[n - 1]
    vl = [v[i] for i in range(p)]
    ops = [T.operator(fac, a), T.operator(fac, a, explicit=True)]
    ops.append(T.transpose_operator(ops[1], p))
    f = ca.Function("f", [ring, v], [ca.vertcat(*op(vl)) for op in ops])
    rng = np.random.default_rng(11)
    for _ in range(20):
        Z, XU = _window(est, rng)
        X, b = XU[:, :p], rng.standard_normal(p)
        lu, solve, solve_t = (np.array(y).ravel() for y in f(Z.ravel(), b))
        tol = 1e-13 * np.linalg.cond(X, 1)
        for got, ref in ((lu, np.linalg.solve(X, b)), (solve, np.linalg.solve(X, b)),
                         (solve_t, np.linalg.solve(X.T, b))):
            assert np.max(np.abs(got - ref)) <= tol * np.max(np.abs(ref))
    assert T.structured_target(np.asarray(est.target.Ad), np.asarray(est.target.Bd))
    assert not T.structured_target(np.eye(2), np.ones((2, 1)))
    assert not T.structured_target(np.zeros((2, 2)), np.eye(2))


@pytest.mark.parametrize("u_scale", [1.0, 0.0], ids=["structured", "singular-D"])
def test_structured_core_is_the_python_solve_and_falls_back(u_scale):
    """The structured core Function (its conditionals evaluated by CasADi) against the
    Python estimator's solve and recovery: the same verdict, gain and model. With u = 0 the
    regressor D is singular while X is not (eta = 0, T = 0: ``singular_T``): the structured
    solution is not finite, the backward-error test fails and the dense LU decides."""
    from ddpp_opt.codegen import _definition
    from ddpp_opt.codegen import symbolic as S

    est = _robot_definition()
    d = _definition(est)
    core = S.core_function(d, "core")
    solve = S.sx_parts(core)[0]
    pipe = est.pipeline
    rng = np.random.default_rng(3)
    for _ in range(10):
        Z, XU = _window(est, rng, u_scale)
        verdict, rcond, eta = pipe.solver.solve(XU)
        code, rc, F, A, B = (np.array(y).ravel() for y in core(Z.ravel()))
        ok = float(solve(Z.ravel())[1])
        assert ok == (u_scale != 0)
        rec = pipe.recovery.recover(eta) if eta is not None else None
        expected = verdict or ("singular_T" if rec is None else "updated")
        assert S.CORE_CODES[int(code[0])] == expected
        assert rc[0] == pytest.approx(rcond, rel=1e-6)
        if rec is not None:
            assert np.allclose(F, rec[0].ravel(), rtol=1e-9, atol=0)
            assert np.allclose(A, rec[1].ravel(), rtol=1e-8, atol=1e-12)
            assert np.allclose(B, rec[2].ravel(), rtol=1e-8, atol=1e-12)

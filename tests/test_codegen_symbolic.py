"""The CasADi building blocks of the generated step against LAPACK / numpy (no compiler
needed: the SX Functions are evaluated by CasADi)."""
from __future__ import annotations

import numpy as np
import pytest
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
        Z = rng.standard_normal((40, p))
        XU = np.column_stack([Z, Z @ rng.standard_normal(p) + 1e-3 * rng.standard_normal(40)])
        Rn = np.triu(lapack.dgeqrf(XU)[0][: p + 1])
        solver = TLSSolver(p, 1e10)
        eta_ls = lapack.dtrtrs(Rn[:p, :p], Rn[:p, p])[0]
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

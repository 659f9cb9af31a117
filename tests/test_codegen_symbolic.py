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

"""The structured solve of Algorithm 1 (N = n + m, canonical target, m = 1) as CasADi SX
expressions: ``X^-1 v`` from factors of size n + m and n instead of the 20 x 20 LU.

With the window's square regressor ``D = [X0; U0]`` and its model ``[A^ B^] = X1 D^-1``, row
``(j, i)`` of ``X eta`` is entry ``(i, j)`` of ``E D`` with ``E = T [A^ B^] - (A_d T - B_d F)
[I 0]`` (the identity (1.15) of the window). So ``X eta = v`` reads ``E = V D^-1`` for the
``n x N`` arrangement V of v, and for the controllable canonical ``(A_d, B_d = e_n)`` of
:meth:`~ddpp_opt.target.Target.from_poles` the map ``eta -> E`` is inverted by a recursion on
the rows of T (``t_(i+1) = t_i A^ - r_i``), one ``n x n`` solve with the controllability matrix
``C = [B^, A^ B^, ..., A^(n-1) B^]`` for the first row, and ``F = r_n + a^T T - t_n A^`` (a: the
last row of A_d). For the right-hand side of (4.2) this is Ackermann's formula on the window's
model. :func:`operator` returns ``v -> X^-1 v`` (the solve and the products of ``dgecon``'s
estimate); the transposed products are its reverse-mode
derivative (CasADi's ``jtimes``), not a second hand-written recursion.

It factors X through D: when D is (nearly) singular while X is not, the structured solution is
inaccurate or not finite. :mod:`ddpp_opt.codegen.symbolic` therefore tests the normwise
backward error of every structured solution and falls back to the dense pivoted LU (see
docs/codegen.md).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

__all__ = ["Factors", "factors", "lu_apply", "lu_factor", "operator", "structured_target",
           "transpose_operator"]

Rows = list[list[Any]]
Operator = Callable[[list[Any]], list[Any]]


def structured_target(Ad: np.ndarray, Bd: np.ndarray) -> bool:
    """Whether ``(A_d, B_d)`` is the controllable canonical form with one input (ones on the
    superdiagonal of the first n - 1 rows, any last row, ``B_d = e_n``): the case the
    recursion covers."""
    n, m = Bd.shape
    if m != 1 or n < 2:
        return False
    top = np.eye(n, k=1)[: n - 1]
    return bool(np.array_equal(Ad[: n - 1], top) and np.array_equal(Bd[:, 0], np.eye(n)[-1]))


def _matvec(M: Rows, x: list[Any]) -> list[Any]:
    return [sum(r[j] * x[j] for j in range(len(x))) for r in M]


def _row_times(x: list[Any], M: Rows) -> list[Any]:
    """The row vector ``x M``."""
    return [sum(x[i] * M[i][c] for i in range(len(x))) for c in range(len(M[0]))]


def lu_factor(M: Rows) -> list[Any]:
    """The LU of the k x k ``M`` without row exchanges (Gaussian elimination in the given
    order, for callers that verify the result: a small pivot shows as a large backward error),
    for :func:`lu_apply`: the multipliers of the unit lower L below the diagonal, U above it,
    and ``1 / u_ii`` on it (flat, row-major)."""
    k = len(M)
    A = [list(r) for r in M]
    for c in range(k):
        r = 1.0 / A[c][c]
        A[c][c] = r
        for i in range(c + 1, k):
            li = A[i][c] * r
            A[i][c] = li
            A[i][c + 1:] = [A[i][j] - li * A[c][j] for j in range(c + 1, k)]
    return [v for row in A for v in row]


def lu_apply(f: list[Any], k: int, v: list[Any]) -> list[Any]:
    """``M^-1 v`` from :func:`lu_factor`'s ``f``: forward substitution with L, back
    substitution with U."""
    A = [f[i * k:(i + 1) * k] for i in range(k)]
    y = list(v)
    for i in range(k):
        y[i] = y[i] - sum(A[i][j] * y[j] for j in range(i))
    for i in range(k - 1, -1, -1):
        y[i] = (y[i] - sum(A[i][j] * y[j] for j in range(i + 1, k))) * A[i][i]
    return y


@dataclass(frozen=True)
class Factors:
    """What :func:`operator` needs of a window (SX entries): ``A^`` and the rows ``c_k`` of
    ``C^T`` (``C = [B^, A^ B^, ...]``) of the model ``[A^ B^] = X1 D^-1``; the LUs of ``D^T``
    and ``C^T`` (:func:`lu_factor`; None when only the estimate's products are needed) and the
    explicit ``D^-T``, ``C^-T``."""

    Ah: Rows
    cols: Rows
    Di: Rows
    Ci: Rows
    lu_D: list[Any] | None = None
    lu_C: list[Any] | None = None

    def estimate_part(self) -> list[Any]:
        """``A^``, C, ``D^-T``, ``C^-T`` flat: the argument of the estimating Functions."""
        return [v for M in (self.Ah, self.cols, self.Di, self.Ci) for r in M for v in r]

    @classmethod
    def from_estimate_part(cls, v: list[Any], n: int) -> Factors:
        """The inverse of :meth:`estimate_part` (no LUs)."""
        N = n + 1

        def rows(o: int, k: int) -> Rows:
            return [v[o + i * k: o + (i + 1) * k] for i in range(k)]

        return cls(rows(0, n), rows(n * n, n), rows(2 * n * n, N), rows(2 * n * n + N * N, n))

    @staticmethod
    def estimate_size(n: int) -> int:
        """Length of :meth:`estimate_part` for n states."""
        return 3 * n * n + (n + 1) ** 2


def _inverse(f: list[Any], k: int) -> Rows:
    """The explicit inverse from :func:`lu_factor`'s ``f``."""
    cols = [lu_apply(f, k, [1.0 if i == j else 0.0 for i in range(k)]) for j in range(k)]
    return [[cols[j][i] for j in range(k)] for i in range(k)]


def factors(ring: Any, n: int) -> Factors:
    """The :class:`Factors` of the window ``ring`` (row j of ``D^T`` is ``[x_j; u_j]``).

    Both LUs are unpivoted (:func:`lu_factor`; about 700 operations fewer than with partial
    pivoting); a small pivot shows as a large backward error of the solution, and then
    :mod:`~ddpp_opt.codegen.symbolic` uses the dense solve.
    """
    N, q = n + 1, 2 * n + 1
    z = [[ring[j * q + c] for c in range(q)] for j in range(N)]
    lu_D = lu_factor([zj[: n + 1] for zj in z])
    Mt = [lu_apply(lu_D, N, [z[j][n + 1 + b] for j in range(N)]) for b in range(n)]
    Ah = [[Mt[b][c] for c in range(n)] for b in range(n)]
    cols = [[Mt[b][n] for b in range(n)]]  # c_0 = B^, c_(k+1) = A^ c_k
    for _ in range(n - 1):
        cols.append(_matvec(Ah, cols[-1]))
    lu_C = lu_factor(cols)
    return Factors(Ah, cols, _inverse(lu_D, N), _inverse(lu_C, n), lu_D, lu_C)


def operator(f: Factors, a: np.ndarray, explicit: bool = False) -> Operator:
    """``v -> X^-1 v`` for the square X of a window (rows ``(j, i)`` as
    :func:`~ddpp_opt.codegen.symbolic.core_function`'s ``[X U]``) from its :func:`factors`,
    for the canonical target with last row ``a`` of A_d and m = 1 (a few hundred operations
    per product). By the LUs, or with ``explicit`` by the explicit inverses of D^T and C^T
    (fewer operations; not backward stable, so only for the condition estimate)."""
    n = len(f.Ah)
    N, Ah, cols = n + 1, f.Ah, f.cols
    av = [float(v) for v in a]

    def solve_D(x: list[Any]) -> list[Any]:
        return _matvec(f.Di, x) if explicit or f.lu_D is None else lu_apply(f.lu_D, N, x)

    def solve_C(x: list[Any]) -> list[Any]:
        return _matvec(f.Ci, x) if explicit or f.lu_C is None else lu_apply(f.lu_C, n, x)

    def apply(v: list[Any]) -> list[Any]:
        W = [solve_D([v[j * n + i] for j in range(N)]) for i in range(n)]
        R, S = [w[:n] for w in W], [w[n] for w in W]  # V D^-1 = [R S]
        rhs = [S[k] + sum(sum(R[l][b] * cols[k - 1 - l][b] for b in range(n))
                          for l in range(k)) for k in range(n)]
        T = [solve_C(rhs)]  # t_1 C = rhs
        for i in range(1, n):
            T.append([x - y for x, y in zip(_row_times(T[-1], Ah), R[i - 1])])
        last = _row_times(T[-1], Ah)
        F = [R[n - 1][c] + sum(av[i] * T[i][c] for i in range(n) if av[i] != 0) - last[c]
             for c in range(n)]
        return [t for row in T for t in row] + F

    return apply


def transpose_operator(apply: Operator, p: int) -> Operator:
    """``v -> B^T v`` for a linear ``apply`` (``v -> B v`` on p entries): its reverse-mode
    derivative, generated by CasADi."""
    w, s = ca.SX.sym("w", p), ca.SX.sym("s", p)
    bt = ca.jtimes(ca.vertcat(*apply([w[i] for i in range(p)])), w, s, True)
    bt = ca.substitute(bt, w, ca.SX.zeros(p))  # linear: no dependence on w

    def apply_t(v: list[Any]) -> list[Any]:
        out = ca.substitute(bt, s, ca.vertcat(*v))
        return [out[i] for i in range(p)]

    return apply_t

"""LAPACK's 1-norm condition estimate (``dgecon`` with ``dlacn2``) as CasADi SX expressions.

``dgecon`` estimates ``||B||_1`` for ``B = U^-1 L^-1`` (the inverse of the LU factors, which has
the 1-norm of ``X^-1``) by Hager's method as refined by Higham (``dlacn2``, ITMAX = 5): products
with B and ``B^T`` steered by sign vectors and the largest entry, then the alternating test vector
``(-1)^i (1 + i / (p-1))``. Its branches become flags here: every product of the at most 11 is
computed, and ``if_else`` keeps the ones ``dlacn2`` would have used. Given the factors of
:func:`~ddpp_opt.codegen.symbolic.lu_pivoted` in LAPACK's column order (the same pivots as
``dgetrf``) the estimate is LAPACK's up to rounding.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import casadi as ca

__all__ = ["ITMAX", "dlacn2", "dlacn2_alternating", "dlacn2_finish", "dlacn2_iteration",
           "dlacn2_start",
           "inverse_norm1_estimate", "triangular_rcond"]

Rows = list[list[Any]]
ITMAX = 5
"""``dlacn2``'s bound on the iterations."""
Operator = Callable[[list[Any]], list[Any]]


def _solve_B(A: Rows, p: int, x: list[Any]) -> list[Any]:
    """``U^-1 L^-1 x`` (``dgecon``'s kase 1: L unit lower, then U)."""
    y = list(x)
    for i in range(p):
        for k in range(i):
            y[i] = y[i] - A[i][k] * y[k]
    for i in range(p - 1, -1, -1):
        for k in range(i + 1, p):
            y[i] = y[i] - A[i][k] * y[k]
        y[i] = y[i] / A[i][i]
    return y


def _solve_Bt(A: Rows, p: int, x: list[Any]) -> list[Any]:
    """``L^-T U^-T x`` (``dgecon``'s kase 2: U transposed, then L transposed)."""
    y = list(x)
    for i in range(p):
        for k in range(i):
            y[i] = y[i] - A[k][i] * y[k]
        y[i] = y[i] / A[i][i]
    for i in range(p - 1, -1, -1):
        for k in range(i + 1, p):
            y[i] = y[i] - A[k][i] * y[k]
    return y


def _asum(x: list[Any]) -> Any:
    out: Any = 0
    for v in x:
        out = out + ca.fabs(v)
    return out


def _idamax(x: list[Any]) -> list[Any]:
    """One-hot flags of the first largest ``|x_i|`` (BLAS ``idamax``)."""
    best, idx = ca.fabs(x[0]), ca.SX(0)
    for i in range(1, len(x)):
        take = ca.fabs(x[i]) > best
        best, idx = ca.if_else(take, ca.fabs(x[i]), best), _select(take, i, idx)
    return [idx == i for i in range(len(x))]


def _select(flag: Any, a: Any, b: Any) -> Any:
    """``a`` if flag else ``b`` for small integers a, b and a 0/1 flag: ``b + flag (a - b)``
    (exact; 3 operations instead of if_else's 4)."""
    return b + flag * (a - b)


def _signs(x: list[Any]) -> list[Any]:
    """1 for ``x_i >= 0``, else -1 (NaN: -1, as ``if_else``)."""
    return [2 * (v >= 0) - 1 for v in x]


def _pick(flags: list[Any], x: list[Any]) -> Any:
    out: Any = 0
    for f, v in zip(flags, x):
        out = out + ca.if_else(f, v, 0)
    return out


def dlacn2_start(apply: Operator, apply_t: Operator, p: int) -> list[Any]:
    """Iteration 1 of ``dlacn2`` (p >= 2): the state ``[est, active, isgn (p), j (p)]`` (the
    estimate, whether the iteration goes on, the sign vector and the one-hot index j)."""
    x = apply([1.0 / p] * p)
    isgn = _signs(x)
    return [_asum(x), ca.SX(1), *isgn, *_idamax(apply_t(isgn))]


def dlacn2_iteration(apply: Operator, apply_t: Operator, p: int, state: list[Any],
                     last: bool) -> list[Any]:
    """One of ``dlacn2``'s iterations 2 ... ITMAX (label 50: ``x = e_j``, kase 1, then kase 2)
    on the state of :func:`dlacn2_start` (entries after it pass through); ``last``: the
    iteration ITMAX. An inactive state passes unchanged."""
    est, active, isgn, j = state[0], state[1], state[2: 2 + p], state[2 + p: 2 + 2 * p]
    y = apply(j)  # e_j: the flags are 0 or 1
    est_new = _asum(y)
    s = _signs(y)
    same: Any = ca.SX(1)
    for a, b in zip(s, isgn):
        same = ca.logic_and(same, a == b)
    stop = ca.logic_or(same, est_new <= est)  # converged, or cycling (label 90)
    est = ca.if_else(active, est_new, est)
    active = ca.logic_and(active, ca.logic_not(stop))
    isgn = [_select(active, a, b) for a, b in zip(s, isgn)]
    z = apply_t(s)  # kase 2
    j_new = _idamax(z)
    cont = ca.SX(0) if last else (_pick(j, z) != ca.fabs(_pick(j_new, z)))
    j = [_select(active, a, b) for a, b in zip(j_new, j)]
    return [est, ca.logic_and(active, cont), *isgn, *j, *state[2 + 2 * p:]]


def dlacn2_alternating(apply: Operator, p: int) -> Any:
    """Label 120: the estimate from the alternating test vector ``(-1)^i (1 + i / (p-1))``;
    the final estimate is the larger of it and the iteration's (:func:`dlacn2_finish`)."""
    alt = [(1.0 if i % 2 == 0 else -1.0) * (1.0 + i / (p - 1)) for i in range(p)]
    return 2.0 * (_asum(apply(alt)) / (3 * p))


def dlacn2_finish(temp: Any, est: Any) -> Any:
    """The final estimate from :func:`dlacn2_alternating` ``temp`` and the iteration's
    ``est``."""
    return ca.if_else(temp > est, temp, est)


def dlacn2(apply: Operator, apply_t: Operator, p: int) -> Any:
    """``dlacn2``'s estimate of ``||B||_1`` for an operator given by ``apply`` (``B x``) and
    ``apply_t`` (``B^T x``) on lists of p SX entries.

    Follows the reference ``dlacn2`` (LAPACK 3.x: signs by ``x_i >= 0``); ``est`` keeps the
    last value when the iteration stops on a repeated sign vector or on no increase, as
    LAPACK does. All ITMAX iterations are computed (an inactive one changes nothing);
    :mod:`~ddpp_opt.codegen.symbolic` can instead call :func:`dlacn2_iteration` under a
    generated conditional.
    """
    if p == 1:
        return ca.fabs(apply([1.0])[0])
    state = dlacn2_start(apply, apply_t, p)
    for it in range(2, ITMAX + 1):
        state = dlacn2_iteration(apply, apply_t, p, state, it == ITMAX)
    return dlacn2_finish(dlacn2_alternating(apply, p), state[0])


def inverse_norm1_estimate(A: Rows, p: int) -> Any:
    """``dgecon``'s estimate of ``||U^-1 L^-1||_1`` for the factors ``A`` (``dgetrf``
    layout, as :func:`~ddpp_opt.codegen.symbolic.lu_pivoted` returns them)."""
    return dlacn2(lambda x: _solve_B(A, p, x), lambda x: _solve_Bt(A, p, x), p)


def _solve_R(R: Rows, p: int, x: list[Any], trans: bool) -> list[Any]:
    """``R^-1 x`` or ``R^-T x`` for the upper triangle of R."""
    y = list(x)
    rows = range(p) if trans else range(p - 1, -1, -1)
    for i in rows:
        for k in (range(i) if trans else range(i + 1, p)):
            y[i] = y[i] - (R[k][i] if trans else R[i][k]) * y[k]
        y[i] = y[i] / R[i][i]
    return y


def triangular_rcond(R: Rows, p: int) -> Any:
    """``dtrcon('1', 'U', 'N')``: ``1 / (||R||_1 est(||R^-1||_1))`` for the upper triangle of
    R (0 when the estimate is not finite: a zero diagonal)."""
    est = dlacn2(lambda x: _solve_R(R, p, x, False), lambda x: _solve_R(R, p, x, True), p)
    norm: Any = 0
    for c in range(p):
        col: Any = 0
        for r in range(c + 1):
            col = col + ca.fabs(R[r][c])
        norm = ca.fmax(norm, col)
    return ca.if_else(ca.fabs(est) < ca.inf, (1.0 / est) / norm, 0.0)

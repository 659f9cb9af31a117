"""CasADi SX definitions of the numerics of one Algorithm-1 step (what :mod:`ddpp_opt.codegen`
turns into C).

Everything here is built from CasADi SX primitives (``+ - * /``, ``fabs``, ``fmax``, comparisons
and ``if_else``), so that ``Function.generate`` emits plain C99 that needs only ``math.h``.
CasADi has no pivoted LU and no condition estimate, so they are built here:

- :func:`lu_pivoted`: Gaussian elimination with partial pivoting (the pivot is the first
  largest ``|a_ik|``, as LAPACK's ``idamax``; the row swaps are one-hot selections by
  ``if_else``, since SX has no data-dependent indexing);
- :func:`inverse_norm1`: the exact 1-norm ``||X^-1||_1`` from that factorization
  (``X^-1 = U^-1 L^-1 P`` and the column permutation P does not change the 1-norm);
- :func:`column_order`: optionally, a static column order chosen from the structural zeros of
  the row map, so that the elimination skips more of them (about 20 % fewer instructions for
  the robot; rows with a structural zero in the pivot column are skipped in either order).

The Python estimator's statistic is LAPACK's ``dgecon`` 1-norm *estimate* (a lower bound of the
exact one, equal to it on most windows); see docs/codegen.md for how far the two are apart on the
chapter-4 runs.

:func:`core_function` assembles the step: the dense solve above as one SX Function, or (the
default for the canonical target with m = 1) an MX Function around the SX parts of the
structured solve of :mod:`~ddpp_opt.codegen.structured`, with generated conditionals for
``dlacn2``'s later iterations and for the dense solve as the fallback when the structured
solution fails its backward-error test.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from .condest import inverse_norm1_estimate

__all__ = ["CORE_CODES", "StepDefinition", "column_order", "core_function",
           "instruction_count", "inverse_norm1", "lu_pivoted", "predict_function",
           "sx_parts"]

_EPS = float(np.finfo(float).eps)
CORE_CODES = ("updated", "singular", "ill_conditioned", "singular_T", "nonfinite")
"""Codes of the core function's first output (0 ... 4; the C template adds ``warmup``)."""

Rows = list[list[Any]]
_CSE = {"cse": True}  # common subexpressions (e.g. |x_ij| of the norm and of the error test)


def _pick(flags: list[Any], values: list[Any]) -> Any:
    """The value whose flag holds (exactly one does): a sum of ``if_else(flag, v, 0)``."""
    out = ca.if_else(flags[0], values[0], 0)
    for f, v in zip(flags[1:], values[1:]):
        out = out + ca.if_else(f, v, 0)
    return out


def _zero(v: Any) -> bool:
    """Whether ``v`` is a structural zero (the constant 0 of the row map or of fill-in-free
    elimination): such an entry is never a pivot and needs no elimination."""
    return isinstance(v, (int, float)) and v == 0 or (
        isinstance(v, ca.SX) and v.is_zero())


def lu_pivoted(M: Rows, p: int) -> Rows:
    """Gaussian elimination with partial pivoting of the first p columns of ``M`` (rows of SX).

    Returns the rows of ``[L\\U | L^-1 P M[:, p:]]``: U on and above the diagonal of the first
    p columns, the multipliers of the unit lower L below it (stored as LAPACK's ``dgetrf``),
    the other columns transformed by the same row operations. Rows whose entry in the pivot
    column is a structural zero (the sparsity of the row map) are neither pivot candidates nor
    eliminated at that step: the same result, fewer operations.
    """
    A = [list(r) for r in M]
    width = len(A[0])
    for k in range(p):
        cand = [i for i in range(k + 1, p) if not _zero(A[i][k])]
        best, idx = ca.fabs(A[k][k]), ca.SX(k)
        for i in cand:  # idamax: the first largest |a_ik|
            v = ca.fabs(A[i][k])
            take = v > best
            best, idx = ca.if_else(take, v, best), ca.if_else(take, i, idx)
        if cand:
            flags = [idx == i for i in [k, *cand]]
            rowk = A[k]
            A[k] = [_pick(flags, [A[i][c] for i in [k, *cand]]) for c in range(width)]
            for f, i in zip(flags[1:], cand):  # the row swapped with row k receives row k
                nf = ca.logic_not(f)
                A[i] = [ca.if_else(f, rowk[c], 0) + ca.if_else(nf, A[i][c], 0)
                        for c in range(width)]
        piv = A[k][k]
        for i in range(k + 1, p):
            if _zero(A[i][k]):
                continue
            li = A[i][k] / piv
            A[i][k] = li
            A[i][k + 1:] = [A[i][c] - li * A[k][c] for c in range(k + 1, width)]
    return A


def column_order(M: Rows, p: int) -> list[int]:
    """A static order of the first p columns of ``M`` that keeps the elimination sparse.

    Greedy on the structural pattern (chosen at generation time, from the row map's zeros):
    at each step the remaining column with the fewest structural nonzeros in the active
    rows; the rows it touches take the union of their patterns (the fill of the one-hot swap
    and of the elimination). A column order changes the rounding, not the solution of (4.2)
    or ``||X^-1||_1``.
    """
    pat = [[not _zero(r[c]) for c in range(p)] for r in M]
    rest, order = list(range(p)), []
    for k in range(p):
        c = min(rest, key=lambda j: (sum(pat[r][j] for r in range(k, p)), j))
        rest.remove(c)
        order.append(c)
        rows = sorted({k} | {r for r in range(k, p) if pat[r][c]})
        union = [any(pat[r][j] for r in rows) for j in range(p)]
        for r in rows:
            pat[r] = list(union)
    return order


def back_substitute(A: Rows, p: int, b: list[Any]) -> list[Any]:
    """Solve ``U y = b`` with U the upper triangle of the first p columns of ``A``."""
    y: list[Any] = [0] * p
    for i in range(p - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, p):
            s = s - A[i][j] * y[j]
        y[i] = s / A[i][i]
    return y


def _max_finite(sums: list[Any]) -> Any:
    """The largest of the column sums, or inf when any is NaN or inf (``fmax`` alone would
    skip a NaN: a zero pivot must read as a singular matrix, as LAPACK's ``info > 0``)."""
    out: Any = 0
    for v in sums:
        out = ca.fmax(out, v)
    return ca.if_else(sum(sums) < ca.inf, out, ca.inf)


def inverse_norm1(A: Rows, p: int) -> Any:
    """``||(L U)^-1||_1 = ||X^-1||_1`` for the factors of :func:`lu_pivoted` (exact; inf for
    a singular factor)."""
    sums = []
    for j in range(p):  # column j of L^-1 (unit lower): forward substitution of e_j
        col: list[Any] = [0] * p
        col[j] = 1
        for i in range(j + 1, p):
            s: Any = 0
            for k in range(j, i):
                s = s - A[i][k] * col[k]
            col[i] = s
        y = back_substitute(A, p, col)
        sums.append(sum(ca.fabs(v) for v in y))
    return _max_finite(sums)


def _finite_or_inf(value: Any) -> Any:
    """``value``, or inf when it is NaN or inf: a zero pivot makes every product of the
    estimate non-finite, and must read as LAPACK's ``info > 0`` (rcond = 0)."""
    return ca.if_else(ca.fabs(value) < ca.inf, value, ca.inf)


def norm1(M: Rows) -> Any:
    """``||M||_1``: the largest column sum of ``|m_ij|`` (inf when an entry is not finite)."""
    return _max_finite([sum(ca.fabs(r[c]) for r in M) for c in range(len(M[0]))])


def inverse(M: Rows) -> Rows:
    """``M^-1`` (n x n) by :func:`lu_pivoted` of ``[M | I]`` and back substitution."""
    n = len(M)
    A = lu_pivoted([list(r) + [1 if i == j else 0 for j in range(n)]
                    for i, r in enumerate(M)], n)
    cols = [back_substitute(A, n, [A[i][n + j] for i in range(n)]) for j in range(n)]
    return [[cols[j][i] for j in range(n)] for i in range(n)]


@dataclass(frozen=True)
class StepDefinition:
    """The fixed data of one generated step: sizes, the row map, the target and thresholds.

    Attributes
    ----------
    n, m, N : int
        States, inputs, window length (Algorithm 1: ``N = n + m``).
    L : ndarray, shape (2n+m, n (p+1))
        The row map (1.17)-(1.18) of :class:`~ddpp_opt.online.data.RowMap`.
    Ad, Bd : ndarray
        The reference model of the target (1.19).
    cond_max, t_cond_max : float
        Hold thresholds of the estimator.
    F_init, A_init, B_init : ndarray
        Initial gain and model; ``model_given``: whether the initial model predicts dropped
        samples before the first update.
    """

    n: int
    m: int
    N: int
    L: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    cond_max: float
    t_cond_max: float
    F_init: np.ndarray
    A_init: np.ndarray
    B_init: np.ndarray
    model_given: bool

    @property
    def p(self) -> int:
        """Unknowns of (1.16): ``n (n + m)``."""
        return self.n * (self.n + self.m)

    @property
    def q(self) -> int:
        """Length of a transition ``z = [x(j); u(j); x(j+1)]``."""
        return 2 * self.n + self.m


def _system(d: StepDefinition, ring: Any) -> Rows:
    """The square ``[X U]`` (1.17)-(1.18): row ``(j, i)`` is ``z_j^T L_i`` (rows of the ring in
    storage order, as :class:`~ddpp_opt.online.data.SquareWindow`)."""
    n, q, p = d.n, d.q, d.p
    Z = ca.reshape(ring, q, d.N).T  # ring stored row-major: z_j = ring[j q : (j+1) q]
    XU = ca.mtimes(Z, ca.DM(d.L))  # N x n (p+1), then rows (j, i)
    return [[XU[j, i * (p + 1) + c] for c in range(p + 1)] for j in range(d.N)
            for i in range(n)]


def _recover(d: StepDefinition, eta: list[Any]) -> tuple[Any, Rows, Rows, Rows]:
    """(1.19) with the condition of T: ``(cond_1(T), F, A, B)`` as rows of SX."""
    n, m = d.n, d.m
    T = [eta[i * n:(i + 1) * n] for i in range(n)]
    F = [eta[n * n + i * n: n * n + (i + 1) * n] for i in range(m)]
    Ti = inverse(T)
    condT = norm1(T) * norm1(Ti)  # cond_1(T), as Recovery (dlange of T and of T^-1)
    AdT = [[sum(d.Ad[i, k] * T[k][j] for k in range(n)) for j in range(n)] for i in range(n)]
    B = [[sum(Ti[i][k] * d.Bd[k, j] for k in range(n)) for j in range(m)] for i in range(n)]
    A = [[sum(Ti[i][k] * AdT[k][j] for k in range(n)) - sum(B[i][k] * F[k][j]
                                                              for k in range(m))
          for j in range(n)] for i in range(n)]
    return condT, F, A, B


def _recovered(d: StepDefinition, eta: list[Any]) -> list[Any]:
    """``[cond_1(T), eta' eta, F, A, B]`` (flat SX): the recovery (1.19) of eta."""
    condT, F, A, B = _recover(d, eta)
    return [condT, sum(v * v for v in eta), *[v for M in (F, A, B) for r in M for v in r]]


def _code(d: StepDefinition, rcond: Any, rec: list[Any]) -> list[Any]:
    """``[code, rcond, F, A, B]`` from rcond and :func:`_recovered`'s ``rec``: the hold rules
    of the Python estimator (NaN reads as a hold everywhere)."""
    condT, ss = rec[0], rec[1]
    code = ca.if_else(
        rcond > d.p * _EPS,
        ca.if_else(rcond * d.cond_max < 1.0, 2,
                   ca.if_else(ca.fabs(ss) < ca.inf,
                              ca.if_else(condT <= d.t_cond_max, 0, 3), 4)), 1)
    return [code, rcond, *rec[2:]]


def _dense(d: StepDefinition, ring: Any, order: str, statistic: str) -> list[Any]:
    """The outputs of :func:`_code` by the pivoted LU of the 20 x 20 X (LAPACK's pivots for
    ``order="natural"``)."""
    p = d.p
    XU = _system(d, ring)
    # X Q = P^T L U, eta = Q U^-1 L^-1 P U; "natural": Q = I, LAPACK's pivot sequence
    cols = column_order(XU, p) if order == "sparse" else list(range(p))
    LU = lu_pivoted([[r[c] for c in cols] + [r[p]] for r in XU], p)
    y = back_substitute(LU, p, [r[p] for r in LU])
    eta: list[Any] = [0] * p
    for i, c in enumerate(cols):
        eta[c] = y[i]  # (4.2) eta = X^-1 U
    # as dgecon; ||X^-1||_1 = ||Q U^-1 L^-1 P||_1 = ||U^-1 L^-1||_1 (permutations)
    ninv = inverse_norm1(LU, p) if statistic == "exact" else _finite_or_inf(
        inverse_norm1_estimate(LU, p))
    return _code(d, (1.0 / ninv) / norm1([r[:p] for r in XU]), _recovered(d, eta))


def _backward_ok(XU: Rows, eta: list[Any], p: int) -> tuple[Any, Any]:
    """``(ok, ||X||_1)``: ok whether the normwise backward error of eta is at most ``p eps``,
    ``||U - X eta||_1 <= p eps (||X||_1 ||eta||_1 + ||U||_1)`` (false for NaN; the criterion
    of LAPACK's ``dgerfs`` with norms instead of components)."""
    res = [r[p] - sum(r[c] * eta[c] for c in range(p) if not _zero(r[c])) for r in XU]
    norm_x = norm1([r[:p] for r in XU])
    bound = norm_x * sum(ca.fabs(v) for v in eta) + sum(ca.fabs(r[p]) for r in XU)
    return sum(ca.fabs(v) for v in res) <= p * _EPS * bound, norm_x


def _structured_parts(d: StepDefinition, name: str) -> tuple[ca.Function, ...]:
    """The SX Functions of the structured solve (:mod:`~ddpp_opt.codegen.structured`):
    ``solve: ring -> (f, ok, rest, state)`` (the factors f for the estimate, the backward-error
    test, ``rest = [dlacn2_alternating, ||X||_1, _recovered of (4.2)]`` and ``dlacn2``'s state
    after its iteration 2), ``iteration`` and ``last`` (``(f, state) -> state``: iterations
    3 ... ITMAX - 1 and ITMAX) and ``finish: (rest, state) -> outputs of _code``."""
    from .condest import ITMAX, dlacn2_alternating, dlacn2_finish, dlacn2_iteration, dlacn2_start
    from .structured import Factors, factors, operator, transpose_operator

    p, n, a = d.p, d.n, d.Ad[d.n - 1]
    ring = ca.SX.sym("ring", d.N * d.q)
    fac = factors(ring, n)
    XU = _system(d, ring)
    eta = operator(fac, a)([r[p] for r in XU])
    apply = operator(fac, a, explicit=True)
    apply_t = transpose_operator(apply, p)
    state = dlacn2_iteration(apply, apply_t, p, dlacn2_start(apply, apply_t, p), ITMAX == 2)
    ok, norm_x = _backward_ok(XU, eta, p)
    rest = [dlacn2_alternating(apply, p), norm_x, *_recovered(d, eta)]
    vec = ca.vertcat
    solve = ca.Function(f"{name}_solve", [ring], [vec(*fac.estimate_part()), ok, vec(*rest),
                                                   vec(*state)], _CSE)
    f, st = ca.SX.sym("f", Factors.estimate_size(n)), ca.SX.sym("state", len(state))
    sl = [st[i] for i in range(st.numel())]
    op = operator(Factors.from_estimate_part([f[i] for i in range(f.numel())], n), a)
    its = [ca.Function(f"{name}_{label}", [f, st], [vec(*dlacn2_iteration(
        op, transpose_operator(op, p), p, sl, last))], _CSE) for label, last in (
        ("iteration", False), ("last", True))]
    r = ca.SX.sym("rest", len(rest))
    ninv = _finite_or_inf(dlacn2_finish(r[0], sl[0]))
    out = _code(d, (1.0 / ninv) / r[1], [r[i] for i in range(2, len(rest))])
    finish = ca.Function(f"{name}_finish", [r, st], [vec(*out)], _CSE)
    return solve, its[0], its[1], finish


def _structured_function(d: StepDefinition, name: str, order: str,
                         statistic: str) -> tuple[Any, Any]:
    """``(ring, outputs of _code)`` (MX) of the structured solve: ``dlacn2``'s
    iterations 3 ... ITMAX run only while it is active, the dense solve only when the
    backward-error test fails (conditionals in the generated code)."""
    from .condest import ITMAX

    solve, iteration, last, finish = _structured_parts(d, name)
    ring = ca.SX.sym("ring", d.N * d.q)
    dense_sx = ca.Function(f"{name}_dense", [ring], [ca.vertcat(*_dense(d, ring, order,
                                                                        statistic))])
    r = ca.MX.sym("ring", d.N * d.q)
    fac, ok, rest, state = solve(r)
    for it in range(3, ITMAX + 1):
        f, s = ca.MX.sym("f", fac.numel()), ca.MX.sym("s", state.numel())
        keep = ca.Function(f"{name}_keep{it}", [f, s], [s])
        step = ca.Function.conditional(f"{name}_it{it}", [keep],
                                       last if it == ITMAX else iteration)
        state = step(state[1], fac, state)  # 0: inactive, keep the state
    out = finish(rest, state)
    s = ca.MX.sym("s", out.numel())
    keep = ca.Function(f"{name}_keep", [r, s], [s])
    dense = ca.Function(f"{name}_fallback", [r, s], [dense_sx(r)])
    return r, ca.Function.conditional(f"{name}_pick", [dense], keep)(ok, r, out)


def core_function(d: StepDefinition, name: str, order: str = "natural",
                  statistic: str = "dgecon", method: str = "structured") -> ca.Function:
    """The Function ``(ring) -> (code, rcond, F, A, B)`` of one solve of Algorithm 1.

    ``ring`` is the window, row-major ``N x (2n+m)``; ``code`` one of :data:`CORE_CODES`:
    ``singular`` for ``rcond <= p eps``, ``ill_conditioned`` for ``1/rcond > cond_max``,
    ``nonfinite`` for a non-finite ``eta'eta``, ``singular_T`` for ``not cond_1(T) <=
    t_cond_max``. F (m x n), A, B are row-major (meaningful only for code 0).

    ``method="dense"``: an SX Function, (4.2) by the pivoted LU of X and ``rcond = 1 /
    (||X||_1 ||X^-1||_1)`` with LAPACK's estimate (``statistic="dgecon"``,
    :mod:`~ddpp_opt.codegen.condest`) or the exact value (``"exact"``,
    :func:`inverse_norm1`); ``order`` is the column order of the elimination: ``"natural"``
    (LAPACK's pivots and rounding) or ``"sparse"`` (:func:`column_order`).
    ``method="structured"`` (canonical target, m = 1 only): an MX Function that solves by
    :mod:`~ddpp_opt.codegen.structured` (``dlacn2`` on its ``X^-1`` products) and calls the
    dense Function only when the structured solution fails its backward-error test
    (a conditional in the generated code).
    """
    ring = ca.SX.sym("ring", d.N * d.q)
    names = (["ring"], ["code", "rcond", "F", "A", "B"])
    sizes = [1, 1, d.m * d.n, d.n * d.n, d.n * d.m]

    def split(out: Any) -> list[Any]:
        offs = np.cumsum([0, *sizes])
        return [out[int(a):int(b)] for a, b in zip(offs[:-1], offs[1:])]

    if method == "dense":
        return ca.Function(name, [ring], split(ca.vertcat(*_dense(d, ring, order, statistic))),
                           *names)
    r, out = _structured_function(d, name, order, statistic)
    return ca.Function(name, [r], split(out), *names)


def sx_parts(core: ca.Function) -> list[ca.Function]:
    """The SX Functions of :func:`core_function`'s result: itself (``method="dense"``), or the
    parts of the structured solve, its usual path first (``solve``, ``finish``), then
    ``iteration``, ``last`` and the dense fallback."""
    if core.is_a("SXFunction"):
        return [core]
    return [core.find_function(f"{core.name()}_{part}")
            for part in ("solve", "finish", "iteration", "last", "dense")]


def instruction_count(core: ca.Function) -> int:
    """SX instructions of :func:`core_function`'s usual path: the whole SX Function for
    ``method="dense"``; the ``solve`` and ``finish`` parts of the structured solve (without
    the ``dlacn2`` iterations 3 ... 5 and the dense fallback, which its conditionals skip on
    most windows)."""
    return sum(int(f.n_instructions()) for f in sx_parts(core)[:2])


def predict_function(d: StepDefinition, name: str) -> ca.Function:
    """The SX Function ``(A, B, x, u) -> A x + B u`` (row-major A, B): the one-step prediction
    that replaces a dropped sample (``OnlineEstimator._predict`` without a history model)."""
    n, m = d.n, d.m
    A, B = ca.SX.sym("A", n * n), ca.SX.sym("B", n * m)
    x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
    y = [sum(A[i * n + j] * x[j] for j in range(n)) + sum(B[i * m + j] * u[j]
                                                          for j in range(m))
         for i in range(n)]
    return ca.Function(name, [A, B, x, u], [ca.vertcat(*y)], ["A", "B", "x", "u"], ["x_hat"])

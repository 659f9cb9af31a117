"""CasADi SX definitions of the numerics of one ``window-tls`` step (what
:mod:`ddpp_opt.codegen.window_template` turns into C).

The Python estimator (:class:`~ddpp_opt.online.data.SlidingWindow`, ``TLSSolver``, the
safeguards) recomputes the QR factor of the whole window per sample with LAPACK. The generated
step reaches the same factor with a fixed, small amount of work per sample and no downdating
(so no loss of accuracy over a long run):

- :func:`rowadd_function`: one row folded into a ``q x q`` triangular factor by Givens
  rotations (``qr([s R; z^T])``; s = 1 for the window, ``sqrt(lambda)`` for the history model);
- :func:`merge_function`: two factors of disjoint sets of rows merged into the factor of their
  union (the window is merged from the factor of the current block, of the complete blocks and
  of the suffix of the oldest block: see :mod:`~ddpp_opt.codegen.window_template`);
- :func:`ls_function`: from the window's factor ``R_z`` (of the transitions in the order
  :func:`window_order`) to the R factor of ``[X U] = [R_z L_1; ...; R_z L_n]`` (Householder
  over the structural nonzeros of the row map) and the least-squares solution;
  :func:`dtrcon_functions`: LAPACK's ``dtrcon`` estimate of ``R_11`` (``dlacn2``) as pieces
  whose loop the template runs;
- :func:`tls_functions`: the TLS refinement (``TLSSolver.refine``, as
  :func:`~ddpp_opt.codegen.tls.tls_refine`) as one inverse-iteration step whose loop the
  template runs: cold (at most 50 steps from the LS solution) or warm (3 from the stored
  vector), stopping at convergence;
- :func:`recover_function`: (1.19) with ``cond_1(T)`` and the finiteness of ``eta' eta``;
- :func:`history_fit_function`, :func:`gate_function`, :func:`inside_function`,
  :func:`radius_function`: the safeguards (least-squares fit of the history model, innovation
  gate, stability check without an eigenvalue solver: the characteristic polynomial by
  Faddeev-LeVerrier and the Schur-Cohn test of its roots against a radius; the spectral radius
  by bisection on that test).

Triangular factors are passed packed: the upper triangle row by row, ``q (q + 1) / 2`` entries.
The diagonal of every factor is >= 0 (LAPACK's may have either sign: the factors differ by the
signs of their rows, which changes neither ``R^T R`` nor the solutions).
"""
from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from ..online.safeguards import _GATE_LAMBDA, _GATE_MIN, _GATE_PATIENCE
from .condest import dlacn2
from .symbolic import StepDefinition, _recover

__all__ = ["dtrcon_functions", "gate_function", "history_fit_function", "inside_function",
           "ls_function", "merge_function", "packed", "radius_function", "recover_function",
           "rowadd_function", "tls_functions", "unpack", "window_order"]

_EPS = float(np.finfo(float).eps)
_TINY = float(np.finfo(float).tiny)
Rows = list[list[Any]]


def window_order(n: int, m: int) -> list[int]:
    """The order of the entries of ``z = [x(j); u(j); x(j+1)]`` in the window's factors:
    ``[x(j+1); x(j); u(j)]`` (the R factor of ``[X U]`` then takes about 20 % fewer
    operations: fewer rows of the stack have nonzeros in the first columns)."""
    return [*range(n + m, 2 * n + m), *range(n), *range(n, n + m)]


def packed(q: int) -> int:
    """Entries of a packed upper triangle of order q."""
    return q * (q + 1) // 2


def unpack(v: Any, q: int) -> Rows:
    """Rows of the upper-triangular matrix packed (row by row) in the SX vector ``v``."""
    rows, o = [], 0
    for i in range(q):
        rows.append([ca.SX(0)] * i + [v[o + j] for j in range(q - i)])
        o += q - i
    return rows


def _pack(R: Rows) -> Any:
    return ca.vertcat(*[R[i][j] for i in range(len(R)) for j in range(i, len(R))])


def _zero(v: Any) -> bool:
    return (isinstance(v, (int, float)) and v == 0) or (isinstance(v, ca.SX) and v.is_zero())


def _fold(R: Rows, v: list[Any], start: int = 0) -> None:
    """Fold the row ``v`` into the upper-triangular ``R`` (in place) by Givens rotations
    (skipping structural zeros of ``v``); the diagonal stays >= 0."""
    width = len(R)
    v = list(v)
    for k in range(start, width):
        if _zero(v[k]):
            continue
        if all(_zero(e) for e in R[k]):  # an empty row of R: v becomes it (sign: diag >= 0)
            sign = ca.if_else(v[k] < 0, -1.0, 1.0)
            R[k] = [ca.SX(0)] * k + [e if _zero(e) else sign * e for e in v[k:]]
            return
        a, b = R[k][k], v[k]
        r = ca.sqrt(a * a + b * b)
        ok = r > 0
        rinv = 1.0 / r
        c, s = ca.if_else(ok, a * rinv, 1.0), ca.if_else(ok, b * rinv, 0.0)
        Rk = R[k]
        new = list(Rk)
        new[k] = r
        for j in range(k + 1, width):
            if _zero(Rk[j]) and _zero(v[j]):
                continue
            new[j] = c * Rk[j] + s * v[j]
            v[j] = c * v[j] - s * Rk[j]
        R[k] = new


def _householder(rows: Rows, width: int) -> Rows:
    """The R factor (diagonal >= 0) of the rows by Householder reflections that touch only
    the rows with a (structural) nonzero in the pivot column: one square root and one
    division per column (Givens needs one per eliminated entry, on the critical path)."""
    A = [list(r) for r in rows]
    R: Rows = []
    for k in range(width):
        act = [i for i in range(len(A)) if not _zero(A[i][k])]
        if not act:
            R.append([ca.SX(0)] * width)
            continue
        x = [A[i][k] for i in act]
        if len(act) == 1:  # nothing to eliminate: the row itself (sign: diag >= 0)
            row = A.pop(act[0])
            sign = ca.if_else(x[0] < 0, -1.0, 1.0)
            R.append([ca.SX(0)] * k + [e if _zero(e) else sign * e for e in row[k:]])
            continue
        nrm = ca.sqrt(sum(t * t for t in x))
        sgn = ca.if_else(x[0] >= 0, 1.0, -1.0)
        v = [x[0] + sgn * nrm, *x[1:]]
        vtv = sum(t * t for t in v)
        beta = ca.if_else(vtv > 0, 2.0 / vtv, 0.0)
        for j in range(k + 1, width):
            col = [A[i][j] for i in act]
            if all(_zero(c) for c in col):
                continue
            t = beta * sum(a * c for a, c in zip(v, col) if not _zero(c))
            for a, i, c in zip(v, act, col):
                A[i][j] = c - t * a
        # the reflected pivot row has r_kk = -sgn nrm: flip it so that the diagonal is >= 0
        top = A[act[0]]
        R.append([ca.SX(0)] * k + [nrm] + [-sgn * top[j] for j in range(k + 1, width)])
        for i in act[1:]:
            A[i][k] = ca.SX(0)
        A.pop(act[0])
    return R


def _solve_tri(R: Rows, inv: list[Any], x: list[Any], trans: bool) -> list[Any]:
    """``R^-1 x`` (``R^-T x`` for ``trans``) for the upper triangle of R, with the reciprocals
    ``inv`` of its diagonal (a product on the critical path instead of a division)."""
    p = len(inv)
    y = list(x)
    for i in (range(p) if trans else range(p - 1, -1, -1)):
        for k in (range(i) if trans else range(i + 1, p)):
            e = R[k][i] if trans else R[i][k]
            if not _zero(e):
                y[i] = y[i] - e * y[k]
        y[i] = y[i] * inv[i]
    return y


def _rcond(R: Rows, inv: list[Any]) -> Any:
    """``dtrcon('1', 'U', 'N')`` of the upper triangle of R (as
    :func:`~ddpp_opt.codegen.condest.triangular_rcond`; 0 when the estimate is not
    finite)."""
    p = len(inv)
    est = dlacn2(lambda x: _solve_tri(R, inv, x, False), lambda x: _solve_tri(R, inv, x, True),
                 p)
    norm: Any = 0
    for c in range(p):
        norm = ca.fmax(norm, sum(ca.fabs(R[r][c]) for r in range(c + 1)))
    return ca.if_else(ca.fabs(est) < ca.inf, (1.0 / est) / norm, 0.0)


def rowadd_function(q: int, name: str) -> ca.Function:
    """``(R, z, s) -> qr([s R; z^T])``: one row folded into a packed ``q x q`` factor."""
    Rv, z, s = ca.SX.sym("R", packed(q)), ca.SX.sym("z", q), ca.SX.sym("s")
    R = [[s * v if not _zero(v) else v for v in row] for row in unpack(Rv, q)]
    _fold(R, [z[i] for i in range(q)])
    return ca.Function(name, [Rv, z, s], [_pack(R)], ["R", "z", "s"], ["R_new"])


def merge_function(q: int, name: str) -> ca.Function:
    """``(R1, R2) -> qr([R1; R2])``: the factor of the union of two sets of rows."""
    R1v, R2v = ca.SX.sym("R1", packed(q)), ca.SX.sym("R2", packed(q))
    R = unpack(R1v, q)
    for i, row in enumerate(unpack(R2v, q)):
        _fold(R, row, i)
    return ca.Function(name, [R1v, R2v], [_pack(R)], ["R1", "R2"], ["R"])


def _stack(L: np.ndarray, n: int, p: int, Rz: Rows) -> Rows:
    """The rows ``R_z L_i`` of ``[X U]`` (i = 1 ... n; L the row map, its rows in the order of
    the factor's columns) with the structural zeros of L and of ``R_z`` kept (as SX zeros)."""
    q = L.shape[0]
    rows = []
    for i in range(n):
        Li = L[:, i * (p + 1):(i + 1) * (p + 1)]
        for r in range(q):
            row = []
            for c in range(p + 1):
                s: Any = ca.SX(0)
                for a in range(q):
                    if Li[a, c] != 0 and not _zero(Rz[r][a]):
                        s = s + Rz[r][a] * float(Li[a, c])
                row.append(s)
            if any(not _zero(v) for v in row):
                rows.append(row)
    return rows


def ls_function(d: StepDefinition, name: str) -> ca.Function:
    """``Rz -> (norm, inv, eta_ls, R)``: the R factor (packed, order p + 1) of ``[X U]`` from
    the window's factor, ``||R_11||_1`` (inf when not finite), the reciprocals of the
    diagonal of ``R_11`` and the least-squares solution ``R_11^-1 r_12``. ``dtrcon``'s
    estimate of ``||R_11^-1||_1`` follows by :func:`dtrcon_functions`."""
    p, q = d.p, d.q
    Rzv = ca.SX.sym("Rz", packed(q))
    R = _householder(_stack(d.L[window_order(d.n, d.m)], d.n, p, unpack(Rzv, q)), p + 1)
    inv = [1.0 / R[i][i] for i in range(p)]
    sums = [sum(ca.fabs(R[r][c]) for r in range(c + 1)) for c in range(p)]
    norm: Any = 0
    for v in sums:
        norm = ca.fmax(norm, v)
    norm = ca.if_else(sum(sums) < ca.inf, norm, ca.inf)
    eta = _solve_tri(R, inv, [R[i][p] for i in range(p)], False)
    return ca.Function(name, [Rzv], [norm, ca.vertcat(*inv), ca.vertcat(*eta), _pack(R)],
                       ["Rz"], ["norm", "inv", "eta_ls", "R"])


def dtrcon_functions(p: int, name: str) -> list[ca.Function]:
    """The pieces of ``dlacn2`` (LAPACK's 1-norm estimate of ``||R_11^-1||_1`` in ``dtrcon``,
    as :func:`~ddpp_opt.codegen.condest.dlacn2`) whose reverse-communication loop the template
    runs, so that only the products LAPACK makes are computed (typically 4 of at most 11):

    - ``NAME_rsolve(R, inv, x) -> R_11^-1 x`` and ``NAME_rtsolve(R, inv, x) -> R_11^-T x``
      (R packed of order p + 1, ``inv`` the reciprocals of the diagonal);
    - ``NAME_lacn_signs(x, isgn, est) -> (est_new, signs, stop)``: ``est_new = ||x||_1``, the
      signs of x (+1 for x_i >= 0), ``stop`` when they repeat ``isgn`` or ``est_new <= est``;
    - ``NAME_lacn_pick(z, z_last) -> (j, more)``: the first largest ``|z_j|`` (``idamax``,
      0-based), ``more`` when ``z_last != |z_j|``;
    - ``NAME_lacn_end(y, est, norm) -> rcond``: the alternating test vector's estimate
      ``2 ||y||_1 / (3 p)`` if larger, ``rcond = 1 / (norm est)`` (0 when not finite).
    """
    Rv, iv, x = ca.SX.sym("R", packed(p + 1)), ca.SX.sym("inv", p), ca.SX.sym("x", p)
    R = unpack(Rv, p + 1)
    inv, xs = [iv[i] for i in range(p)], [x[i] for i in range(p)]
    fs = [ca.Function(f"{name}_rsolve", [Rv, iv, x], [ca.vertcat(*_solve_tri(R, inv, xs, False))],
                      ["R", "inv", "x"], ["y"]),
          ca.Function(f"{name}_rtsolve", [Rv, iv, x], [ca.vertcat(*_solve_tri(R, inv, xs, True))],
                      ["R", "inv", "x"], ["y"])]
    isgn, est = ca.SX.sym("isgn", p), ca.SX.sym("est")
    est_new = sum(ca.fabs(v) for v in xs)
    signs = [ca.if_else(v >= 0, 1.0, -1.0) for v in xs]
    same: Any = ca.SX(1)
    for a, i in zip(signs, range(p)):
        same = ca.logic_and(same, a == isgn[i])
    fs.append(ca.Function(f"{name}_lacn_signs", [x, isgn, est],
                          [est_new, ca.vertcat(*signs), ca.logic_or(same, est_new <= est)],
                          ["x", "isgn", "est"], ["est_new", "signs", "stop"]))
    z_last = ca.SX.sym("z_last")
    best, idx = ca.fabs(xs[0]), ca.SX(0)
    for i in range(1, p):
        take = ca.fabs(xs[i]) > best
        best, idx = ca.if_else(take, ca.fabs(xs[i]), best), ca.if_else(take, i, idx)
    fs.append(ca.Function(f"{name}_lacn_pick", [x, z_last], [idx, z_last != best],
                          ["z", "z_last"], ["j", "more"]))
    norm = ca.SX.sym("norm")
    temp = 2.0 * (sum(ca.fabs(v) for v in xs) / (3 * p))
    e = ca.if_else(temp > est, temp, est)
    fs.append(ca.Function(f"{name}_lacn_end", [x, est, norm],
                          [ca.if_else(ca.fabs(e) < ca.inf, (1.0 / e) / norm, 0.0)],
                          ["y", "est", "norm"], ["rcond"]))
    return fs


def tls_functions(d: StepDefinition, name: str) -> list[ca.Function]:
    """The pieces of ``TLSSolver.refine`` whose loop the template runs (at most 50 iterations
    from a cold start, 3 from a warm one, stopping at convergence as the Python loop):

    - ``NAME_tls_start(v) -> v / ||v||`` (v = ``[eta_ls; -1]`` cold, the stored w warm);
    - ``NAME_tls_iter(R, w) -> (y, bad, converged)``: one step ``y = (R^T R)^-1 w``
      normalized with the sign of ``w_p``; ``bad`` when ``||y||`` is 0 or not finite (exact
      data: R singular, the LS solution stands), ``converged`` when ``w' y > 1 - 1e-15``;
    - ``NAME_tls_end(w) -> (eta, nonexistent)``: ``eta = w[:p] / -w[p]``, nonexistent when
      ``|w_p| < 1e3 eps`` (no TLS solution).
    """
    p, q = d.p, d.p + 1
    v = ca.SX.sym("v", q)
    nrm0 = ca.sqrt(sum(v[i] * v[i] for i in range(q)))
    start = ca.Function(f"{name}_tls_start", [v], [v / nrm0], ["v"], ["w"])
    Rv, wv = ca.SX.sym("R", packed(q)), ca.SX.sym("w", q)
    R = unpack(Rv, q)
    w = [wv[i] for i in range(q)]
    inv = [1.0 / R[i][i] for i in range(q)]
    y = _solve_tri(R, inv, _solve_tri(R, inv, w, True), False)  # (R^T R)^-1 w
    nrm = ca.sqrt(sum(t * t for t in y))
    bad = ca.logic_not(ca.logic_and(nrm > 0, nrm < ca.inf))
    scale = ca.if_else(y[p] * w[p] >= 0, nrm, -nrm)
    y = [t / scale for t in y]
    converged = sum(a * b for a, b in zip(w, y)) > 1.0 - 1e-15
    step = ca.Function(f"{name}_tls_iter", [Rv, wv], [ca.vertcat(*y), bad, converged],
                       ["R", "w"], ["y", "bad", "converged"])
    eta = ca.vertcat(*[wv[i] / -wv[p] for i in range(p)])
    end = ca.Function(f"{name}_tls_end", [wv], [eta, ca.fabs(wv[p]) < 1e3 * _EPS], ["w"],
                      ["eta", "nonexistent"])
    return [start, step, end]


def recover_function(d: StepDefinition, name: str) -> ca.Function:
    """``eta -> (code, F, A, B)``: code 0 (a model), 1 (``singular_T``: not ``cond_1(T) <=
    t_cond_max``) or 2 (``nonfinite``: ``eta' eta`` not finite), as the Python estimator."""
    p = d.p
    e = ca.SX.sym("eta", p)
    eta = [e[i] for i in range(p)]
    condT, F, A, B = _recover(d, eta)
    ss = sum(v * v for v in eta)
    code = ca.if_else(ca.fabs(ss) < ca.inf, ca.if_else(condT <= d.t_cond_max, 0, 1), 2)

    def flat(M: Rows) -> Any:
        return ca.vertcat(*[v for r in M for v in r])

    return ca.Function(name, [e], [code, flat(F), flat(A), flat(B)], ["eta"],
                       ["code", "F", "A", "B"])


def history_fit_function(n: int, m: int, name: str) -> ca.Function:
    """``Rh -> (ok, theta)``: ``HistoryModel._fit`` from the packed factor of the weighted
    ``[x(j); u(j); x(j+1)]`` rows: ``theta = R_11^-1 R_12`` ((n + m) x n, row-major), ok
    when ``dtrcon(R_11) > (n + m) eps``."""
    q, r = 2 * n + m, n + m
    Rv = ca.SX.sym("Rh", packed(q))
    R = unpack(Rv, q)
    inv = [1.0 / R[i][i] for i in range(r)]
    ok = _rcond(R, inv) > r * _EPS
    cols = [_solve_tri(R, inv, [R[i][r + j] for i in range(r)], False) for j in range(n)]
    theta = [cols[j][i] for i in range(r) for j in range(n)]
    return ca.Function(name, [Rv], [ok, ca.vertcat(*theta)], ["Rh"], ["ok", "theta"])


def hpredict_function(n: int, m: int, name: str) -> ca.Function:
    """``(theta, z) -> z[:n+m]^T theta``: the history model's one-step prediction."""
    theta, z = ca.SX.sym("theta", (n + m) * n), ca.SX.sym("z", n + m)
    y = [sum(z[i] * theta[i * n + j] for i in range(n + m)) for j in range(n)]
    return ca.Function(name, [theta, z], [ca.vertcat(*y)], ["theta", "z"], ["x_hat"])


def gate_function(n: int, gate: float, name: str, lam: float = _GATE_LAMBDA,
                  min_count: int = _GATE_MIN, patience: int = _GATE_PATIENCE) -> ca.Function:
    """``(s2, count, run, x, x_hat) -> (outlier, s2, count, run)``:
    :meth:`~ddpp_opt.online.safeguards.InnovationGate.outlier` (its defaults: memory 0.99,
    25 samples before it acts, restart after 100 outliers in a row). ``min`` is Python's
    (the first argument unless the second is smaller), so that NaN propagates as there."""
    s2, x, xh = ca.SX.sym("s2", n), ca.SX.sym("x", n), ca.SX.sym("x_hat", n)
    count, run = ca.SX.sym("count"), ca.SX.sym("run")
    g2 = gate * gate
    e2 = [(x[i] - xh[i]) * (x[i] - xh[i]) for i in range(n)]
    restart = ca.logic_or(count == 0, run >= patience)
    beyond: Any = ca.SX(0)
    for i in range(n):
        beyond = ca.logic_or(beyond, e2[i] > g2 * s2[i] + 1e-16 * x[i] * x[i])
    out = ca.logic_and(ca.logic_and(ca.logic_not(restart), count >= min_count), beyond)
    new = [ca.if_else(restart, e2[i] + _TINY,
                      lam * s2[i] + (1.0 - lam) * ca.if_else(g2 * s2[i] < e2[i], g2 * s2[i],
                                                             e2[i]) + _TINY)
           for i in range(n)]
    s2_new = ca.vertcat(*[ca.if_else(out, s2[i], new[i]) for i in range(n)])
    count_new = ca.if_else(out, count, ca.if_else(restart, 0, count) + 1)
    run_new = ca.if_else(out, run + 1, 0)
    return ca.Function(name, [s2, count, run, x, xh], [out, s2_new, count_new, run_new],
                       ["s2", "count", "run", "x", "x_hat"],
                       ["outlier", "s2_new", "count_new", "run_new"])


def _charpoly(M: Rows) -> list[Any]:
    """Coefficients ``[1, c_1, ..., c_n]`` of ``det(z I - M)`` (Faddeev-LeVerrier)."""
    n = len(M)
    coef: list[Any] = [1.0]
    Mk: Rows = [[0.0] * n for _ in range(n)]  # M_0 = 0
    for k in range(1, n + 1):
        # M_k = M M_{k-1} + c_{k-1} I, c_k = -tr(M M_k) / k
        Mk = [[sum(M[i][a] * Mk[a][j] for a in range(n) if not _zero(Mk[a][j]))
               + (coef[-1] if i == j else 0.0) for j in range(n)] for i in range(n)]
        tr = sum(M[i][a] * Mk[a][i] for i in range(n) for a in range(n))
        coef.append(-tr / k)
    return coef


def _schur_cohn(coef: list[Any], r: Any) -> Any:
    """SX flag: all roots of ``sum_i coef_i z^(d-i)`` strictly inside ``|z| < r`` (the
    Schur-Cohn recursion on the polynomial scaled to the unit circle; false for NaN)."""
    d = len(coef) - 1
    b = [coef[i] / r ** i for i in range(d + 1)]
    inside: Any = ca.SX(1)
    for deg in range(d, 0, -1):
        k = b[deg] / b[0]
        inside = ca.logic_and(inside, ca.fabs(k) < 1.0)
        b = [b[i] - k * b[deg - i] for i in range(deg)]
    return inside


def _closed_loop(n: int, m: int, theta: Any, F: Any) -> Rows:
    """Rows of ``(A_ref + B_ref F)^T = A_ref^T + F^T B_ref^T`` from ``theta = [A_ref^T;
    B_ref^T]`` ((n + m) x n, row-major) and F (m x n, row-major): the same eigenvalues."""
    return [[theta[i * n + j] + sum(F[a * n + i] * theta[(n + a) * n + j] for a in range(m))
             for j in range(n)] for i in range(n)]


def inside_function(n: int, m: int, name: str) -> ca.Function:
    """``(theta, F, r) -> rho(A_ref + B_ref F) < r`` (1 or 0): the stability check's test."""
    theta, F, r = ca.SX.sym("theta", (n + m) * n), ca.SX.sym("F", m * n), ca.SX.sym("r")
    inside = _schur_cohn(_charpoly(_closed_loop(n, m, theta, F)), r)
    return ca.Function(name, [theta, F, r], [inside], ["theta", "F", "r"], ["inside"])


def radius_function(n: int, m: int, name: str, steps: int = 64) -> ca.Function:
    """``(theta, F) -> rho``: the spectral radius of ``A_ref + B_ref F`` from above, by
    ``steps`` bisections of the Schur-Cohn test on ``[0, 1 + max |c_i|]`` (Cauchy's bound)."""
    theta, F = ca.SX.sym("theta", (n + m) * n), ca.SX.sym("F", m * n)
    coef = _charpoly(_closed_loop(n, m, theta, F))
    hi: Any = 1.0
    for c in coef[1:]:
        hi = ca.fmax(hi, 1.0 + ca.fabs(c))
    hi = ca.if_else(sum(ca.fabs(c) for c in coef) < ca.inf, hi, ca.inf)
    lo: Any = ca.SX(0)
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        ins = _schur_cohn(coef, mid)
        hi, lo = ca.if_else(ins, mid, hi), ca.if_else(ins, lo, mid)
    return ca.Function(name, [theta, F], [hi], ["theta", "F"], ["rho"])

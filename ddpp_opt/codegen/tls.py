"""Building block for the ``window-tls`` variant (not yet wired into :func:`generate`): the TLS
solution (3.7)-(3.8) by a fixed number of inverse-iteration steps, in CasADi SX.

:func:`tls_refine` states :meth:`~ddpp_opt.online.solve.TLSSolver.refine` for a given number of
iterations (50 from a cold start, 3 from a warm one): ``w <- (R^T R)^-1 w`` normalized with the
sign of the previous last entry, frozen once ``w' y > 1 - 1e-15``; ``exact`` when the iteration
meets a singular R (exact data: the LS solution stands), ``nonexistent`` when ``|w_p| < 1e3 eps``
(no TLS solution: NaN). See docs/codegen.md for what the variant needs besides.
"""
from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from .condest import _solve_R

__all__ = ["tls_refine"]

_EPS = float(np.finfo(float).eps)
Rows = list[list[Any]]


def tls_refine(R: Rows, w0: list[Any], iterations: int) -> tuple[list[Any], list[Any], Any, Any]:
    """``(eta, w, exact, nonexistent)`` for the ``(p+1) x (p+1)`` upper factor R of ``[X U]``
    and the start vector ``w0`` (``[eta_LS; -1]`` cold, the previous w warm).

    ``eta = w[:p] / -w[p]``; ``exact`` (SX flag): R was singular along the way (use the LS
    solution, forget the warm start); ``nonexistent``: ``|w[p]| < 1e3 eps`` (eta NaN).
    """
    q = len(w0)
    p = q - 1
    nrm0 = ca.sqrt(sum(v * v for v in w0))
    w = [v / nrm0 for v in w0]
    done: Any = ca.SX(0)
    exact: Any = ca.SX(0)
    for _ in range(iterations):
        y = _solve_R(R, q, _solve_R(R, q, w, True), False)  # (R^T R)^-1 w
        nrm = ca.sqrt(sum(v * v for v in y))
        bad = ca.logic_not(ca.logic_and(nrm > 0, nrm < ca.inf))
        exact = ca.logic_or(exact, ca.logic_and(bad, ca.logic_not(done)))
        scale = ca.if_else(y[p] * w[p] >= 0, nrm, -nrm)
        y = [v / scale for v in y]
        converged = sum(a * b for a, b in zip(w, y)) > 1.0 - 1e-15
        w = [ca.if_else(done, a, b) for a, b in zip(w, y)]
        done = ca.logic_or(done, converged)
    nonexistent = ca.fabs(w[p]) < 1e3 * _EPS
    eta = [v / -w[p] for v in w[:p]]
    return eta, w, exact, nonexistent

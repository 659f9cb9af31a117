"""Least squares of the identity by the normal equations with iterative refinement (issue 13).

The compressed QR (:func:`ddpp_opt.identity.compress`, then ``dgeqrf`` of the ``n r x (p + 1)``
system, r = 2n + m) costs O(n r p^2); at n = 20, m = 4 that is the 880 x 481 QR that dominates
``place()``. The Gram matrix of ``[X U]`` needs no QR: :func:`~ddpp_opt.operator.gram_parts`
builds it from the n x n data Gram blocks, and its Cholesky factor costs p^3 / 3, a sixth of the
QR. The normal equations alone square the condition number, so the solution is refined
(fixed-precision iterative refinement): ``eta <- eta + (X^T X)^-1 X^T (U - X eta)`` with the
residual and the gradient computed from the compressed data by the Kronecker structure of
(1.17) (:func:`ddpp_opt.operator.residual_matrix`, :func:`~ddpp_opt.operator.gradient`;
O(n^2 r) each, X is never formed). Each step multiplies the error by about
``cond(X)^2 eps``; the limit is set by the rounding of the residual, as for the QR (Higham,
*Accuracy and Stability of Numerical Algorithms*, 2nd ed., ch. 20). Measured: the same eta as
the compressed QR and the dense lstsq, to 4e-12 relative at cond(X) = 2e6, in two steps
(tests/test_refined.py). The path is taken when the Cholesky factorization succeeds, its
condition estimate is below :data:`REFINE_COND_MAX` and the refinement has converged with a
measured contraction of at most :data:`REFINE_CONTRACTION`; otherwise the caller uses the QR.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..identity import IdentityProblem
from ..operator import gradient, gram_parts, residual_matrix

__all__ = ["REFINE_COND_MAX", "REFINE_CONTRACTION", "GramFactor", "gram_factor", "ls_refined"]

REFINE_COND_MAX = 1e10
"""Largest 1-norm condition estimate of the Cholesky factor (= that of X) for which the refined
normal equations are tried. The estimate is of ``cond_1``, which exceeds the ``cond_2`` that
sets the convergence (each step multiplies the error by about ``cond_2^2 eps``) by up to the
number of unknowns p: at n = 20, m = 4 (p = 480) estimates of 5e7 and 3e8 were 2-norm
conditions of 1e6 and 1.2e7, which converged in 2 and 3 steps to the QR's eta within 8e-12
(the former bound 1e7 sent them to the 20-45 ms QR). Above 1e10, ``cond_2 >= 1e10 / p``: each
step would gain at most about one digit, if the factorization succeeds at all (it fails near
``cond_2 = eps^-1/2 = 7e7``), so the QR is used at once."""

REFINE_STEPS = 10
"""At most this many refinement steps (two sufficed up to cond 2e6: tests/test_refined.py)."""

REFINE_CONTRACTION = 0.5
"""A correction after the first is accepted only when it is at most this times the one before:
with a measured contraction rho the error left is about ``rho / (1 - rho)`` times the last
correction, i.e. below it (an estimate: the ratio of two corrections does not bound a
non-normal iteration). The first correction is accepted alone when it is below
:data:`REFINE_TOL` (well-conditioned windows: one step)."""

REFINE_TOL = 1e-10
"""Converged when the last correction is at most this relative to eta (in the 2-norm) and, after
the first step, has contracted by :data:`REFINE_CONTRACTION`: the error left is then below
the correction, unless the rounding floor of the residual (that of the QR) is higher.
Measured on collinear windows up to cond_2 = 2e8: every accepted eta within 0.5-2x of the QR's
error against the dense lstsq (tests/test_refined.py, and the review of session 7)."""


@dataclass(frozen=True)
class GramFactor:
    """The Cholesky factor ``C`` (upper, ``C^T C = X^T X``) of the identity's Gram matrix, the
    right-hand side ``X^T U`` of the normal equations, and the LAPACK ``dtrcon`` reciprocal
    1-norm condition estimate of C (that of X's R factor: C equals R up to the signs of its
    rows)."""

    C: np.ndarray
    XtU: np.ndarray
    rcond: float


def gram_factor(problem: IdentityProblem) -> GramFactor | None:
    """:class:`GramFactor` of the problem's compressed data (shared with its copies), or None
    when the Gram matrix is not numerically positive definite. The Gram matrix is factored in
    place (its transpose is Fortran-ordered): no copy of the p x p matrix."""
    from scipy.linalg import lapack

    def compute() -> GramFactor | None:
        K, g, _ = gram_parts(*problem.compressed(), problem.target)
        C, info = lapack.dpotrf(K.T, lower=0, clean=1, overwrite_a=1)
        if info != 0:
            return None
        rcond = float(lapack.dtrcon(C, norm="1", uplo="U", diag="N")[0])
        return GramFactor(C, g, rcond)

    return problem._shared("gram", (problem.Y1, problem.Y0, problem.U0, problem.target),
                           compute)


def ls_refined(problem: IdentityProblem) -> tuple[np.ndarray, int] | None:
    """The least-squares eta of the problem by the refined normal equations (module docstring)
    and the number of refinement steps taken, or None when they do not apply: a solution
    family (d > 0), a Gram matrix that is not numerically positive definite, a condition
    estimate above :data:`REFINE_COND_MAX`, or no convergence (a correction of at most
    :data:`REFINE_TOL` relative after a contraction of at most :data:`REFINE_CONTRACTION`) in
    :data:`REFINE_STEPS` steps."""
    from scipy.linalg import lapack

    if problem.family_dim > 0:
        return None
    fac = gram_factor(problem)
    if fac is None or not fac.rcond * REFINE_COND_MAX >= 1.0:
        return None
    blocks = problem.compressed()
    eta = lapack.dpotrs(fac.C, fac.XtU, lower=0)[0]
    last = np.inf
    for step in range(REFINE_STEPS):
        d = lapack.dpotrs(fac.C, gradient(residual_matrix(eta, blocks, problem.target), blocks,
                                          problem.target), lower=0)[0]
        eta = eta + d
        if not np.isfinite(eta).all():
            return None
        size = float(np.linalg.norm(d))
        if size <= REFINE_TOL * np.linalg.norm(eta) and size <= REFINE_CONTRACTION * last:
            return eta, step + 1
        last = size
    return None

"""Total least squares (3.7)-(3.8): ``min ||[dX dU]||_F`` s.t. ``(X + dX) eta = U + dU``.

For fixed eta the smallest correction has ``||[dX dU]||_F^2 = ||X eta - U||^2 / (1 + ||eta||^2)``
(the residual projected on the normal ``[eta; -1]``), so TLS minimises that Rayleigh quotient of
``[X U]^T [X U] = R^T R`` over eta: the numpy backend reads the minimiser off the SVD (3.8), the
casadi backend maximises the equivalent whitened quotient with IPOPT (:meth:`TLS.solve_casadi`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np
import scipy.linalg

from ..backends.numpy_ import tls_subspace_fast
from ..identity import IdentityProblem, best_member
from ..result import Status
from .base import Formulation, Solution

V22_TOL = 1e3 * np.finfo(float).eps
IPOPT_TOL = 1e-10  # on the whitened quotient, scaled to 1 at the start


def _sphere_solver(p: int, d: int) -> Any:
    """IPOPT for ``max_z c0 ||M z||^2 - c1 ||Q^T z||^2`` s.t. ``z^T z = 1``.

    The parameter is ``(vec M, vec Q, c0, c1)`` with M ``(p+1) x (p+1)`` and Q ``(p+1) x d``.
    """
    from ..backends.casadi_ import casadi, ipopt_options

    ca = casadi()
    z = ca.SX.sym("z", p + 1)
    M = ca.SX.sym("M", p + 1, p + 1)
    Q = ca.SX.sym("Q", p + 1, d)
    c = ca.SX.sym("c", 2)
    f = -c[0] * ca.sumsqr(ca.mtimes(M, z)) + c[1] * ca.sumsqr(ca.mtimes(Q.T, z))
    nlp = {"x": z, "p": ca.vertcat(ca.vec(M), ca.vec(Q), c), "f": f, "g": ca.sumsqr(z)}
    return ca.nlpsol("tls", "ipopt", nlp, ipopt_options(tol=IPOPT_TOL, max_iter=100))


def _from_subspace(W: np.ndarray, problem: IdentityProblem) -> Solution:
    """eta from the d + 1 smallest right singular vectors W ((p + 1) x (d + 1)) of [X U],
    ordered as the SVD returns them (the smallest last).

    (3.7) for d = 0; for d > 0 the member of the family ``{W c : last entry -1}`` with the
    best-conditioned T. ``V22 ~ 0`` gives ``Status.DEGENERATE``.
    """
    # fix the sign of each vector (its largest entry positive): the family basis below, and so
    # the member best_member finds, then do not depend on how the backend signed them
    W = W * np.sign(W[np.argmax(np.abs(W), axis=0), np.arange(W.shape[1])])
    w = W[-1]
    if np.linalg.norm(w) <= V22_TOL:
        return Solution(None, Status.DEGENERATE,
                        f"TLS solution does not exist: |V22| = {np.linalg.norm(w):.3g} ~ 0 (3.7)")
    eta0 = W[:-1] @ (-w / (w @ w))
    d = W.shape[1] - 1
    basis = W[:-1] @ scipy.linalg.null_space(w[None, :]) if d else np.zeros((problem.p, 0))
    return Solution(best_member(eta0, basis, problem.n))


@dataclass(frozen=True)
class TLS(Formulation):
    """Total least squares through the SVD of ``[X U]`` (3.8): ``eta = -V12 / V22`` (3.7).

    When the solution family has dimension d > 0 the last d + 1 right singular vectors span
    ``[eta; -1]`` and the family; the member with ``-1`` in the last entry and the
    best-conditioned T is returned. ``V22 ~ 0`` (no TLS solution: the data are compatible with
    ``eta`` at infinity) gives ``Status.DEGENERATE``.

    Backends: ``numpy`` (SVD of the R factor, which shares the right singular vectors with
    ``[X U]``), ``casadi`` (IPOPT on the reduced problem, see :meth:`solve_casadi`), and
    ``structured`` / ``normal`` (R without forming X, inverse iteration; issue 7).
    """

    name: ClassVar[str] = "tls"
    backends: ClassVar[tuple[str, ...]] = ("numpy", "casadi", "structured", "normal")

    def solve_numpy(self, problem: IdentityProblem) -> Solution:
        """Solve with numpy's SVD of the augmented matrix."""
        _, _, Vt = np.linalg.svd(problem.R)  # same right singular vectors as [X U] (3.8)
        return _from_subspace(Vt[-(problem.family_dim + 1):].T, problem)

    def solve_structured(self, problem: IdentityProblem) -> Solution:
        """Compressed-QR R factor (never forms X), smallest singular vectors by inverse
        iteration (issue 7)."""
        problem = replace(problem, structure="compressed")
        return _from_subspace(tls_subspace_fast(problem), problem)

    def solve_normal(self, problem: IdentityProblem) -> Solution:
        """Cholesky factor of the Kronecker-identity Gram matrix, inverse iteration: the
        fastest path; it squares the condition number (issue 7)."""
        problem = replace(problem, structure="normal")
        return _from_subspace(tls_subspace_fast(problem), problem)

    def solve_casadi(self, problem: IdentityProblem) -> Solution:
        """Minimise the reduced TLS objective with IPOPT (exact Hessian), started from LS.

        The constrained problem ``min ||[dX dU]||_F^2`` s.t. ``(X + dX) eta = U + dU`` is
        minimised over ``dX, dU`` in closed form, which leaves the Rayleigh quotient
        ``||R w||^2 / ||w||^2`` of the compressed factor R over ``w = [eta; -1]``. IPOPT works
        on it in the whitened variable ``z = R w / ||R w||``: ``max ||R^-1 z||^2`` s.t.
        ``||z|| = 1``, where the LS solution is ``z = e_(p+1)`` (the start). Whitening keeps the
        stopping test relative to the singular-value gaps; on the plain quotient the gradient
        carries ``cond(R)^2`` rounding and IPOPT stalls (``Search_Direction_Becomes_Too_Small``).
        ``R^-1`` is formed from ``R + tau sign(diag R)`` with ``tau = 10 eps ||R||_F``, a
        perturbation at the rounding level of the SVD itself, so that exactly consistent
        (noiseless) data, where R is singular, need no special case.

        With a family (d > 0) the d + 1 smallest right singular vectors are needed: they are
        found one after another, each vector already found being deflated by a penalty
        ``c1 (q^T z)^2`` larger than any value of the objective; the member is then chosen as
        in the numpy backend.
        """
        from ..backends import casadi_ as cb

        t0 = time.perf_counter()
        p, d, R = problem.p, problem.family_dim, problem.R
        tau = 10 * np.finfo(float).eps * max(float(np.linalg.norm(R)), np.finfo(float).tiny)
        sign = np.where(np.diag(R) < 0, -1.0, 1.0)
        M = scipy.linalg.solve_triangular(R + tau * np.diag(sign), np.eye(p + 1))
        solver, _, built = cb.get_solver(("tls", p, d), lambda: _sphere_solver(p, d))
        setup = time.perf_counter() - t0
        shift = 2.0 * float(np.sum(M**2))  # > max ||M z||^2: deflated directions never win
        zs: list[np.ndarray] = []
        runs = []
        for j in range(d + 1):
            Q = np.column_stack(zs + [np.zeros(p + 1)] * (d - j)) if d else np.zeros((p + 1, 0))
            z0 = np.eye(p + 1)[-1] if j == 0 else np.ones(p + 1)  # LS, then a generic start
            z0 = z0 - Q @ (Q.T @ z0)
            z0 /= np.linalg.norm(z0)
            c0 = 1.0 / float(np.sum((M @ z0) ** 2))
            par = np.concatenate([M.ravel("F"), Q.ravel("F"), [c0, c0 * shift]])
            runs.append(cb.solve_nlp(solver, z0, par, 1.0, 1.0))
            zs.append(runs[-1].x / np.linalg.norm(runs[-1].x))
        worst = max(runs, key=lambda r: list(Status).index(r.status))
        info = {"iterations": sum(r.info.get("iterations", 0) for r in runs),
                "return_status": worst.info.get("return_status", "unknown"), "cached": not built}
        sol = Solution(None, worst.status, worst.message)
        if worst.status.ok:
            W = M @ np.column_stack(zs[::-1])  # in the order of the SVD: smallest last
            sol = _from_subspace(W / np.linalg.norm(W, axis=0), problem)
            if sol.status.ok:
                sol = Solution(sol.eta, worst.status, worst.message)
        return Solution(sol.eta, sol.status, sol.message, setup=setup,
                        solve=time.perf_counter() - t0 - setup, info=info)

"""Least squares: ``min ||X eta - U||_2`` for the identity (1.15), optionally with gain bounds."""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np

from ..backends import cvxpy_
from ..backends.numpy_ import equilibrate, ls_fast, ls_split, rank_message
from ..identity import IdentityProblem
from ..result import Status
from .base import Solution
from .constrained import GainBounded, solve_compressed, timed


@dataclass(frozen=True)
class LS(GainBounded):
    """Ordinary least squares on (1.15), the method of [5] and Table 3.1 (a)-(b).

    Solved through the SVD of the column-equilibrated R factor of ``[X U]``
    (:attr:`IdentityProblem.R`; the LS solution does not depend on column scaling, its
    accuracy does). When the solution family has dimension d > 0 (multi-input, unequal
    controllability indices) the d weakest singular directions are that family: the solution is
    the truncated (rank p - d) solution plus the member with the best-conditioned T
    (:func:`ddpp_opt.identity.best_member`). With d = 0 this is plain least squares.

    With ``backend="cvxpy"`` the same problem is solved by a conic solver on the compressed
    R factor, ``min ||R11 D y - c||^2`` with ``eta = D y`` (``D`` the column equilibration);
    for d > 0 the unknowns are restricted to the complement of the family
    (``eta = D V_r y + e_f``) and the family part ``e_f`` is the move of :func:`best_member`
    from the numpy truncated solution (a non-convex step, done once in numpy), so both backends
    return the same member. ``backend="structured"`` and ``"normal"`` compute R without
    forming X (:attr:`IdentityProblem.structure`) and solve by a triangular solve. The gain
    bounds ``f_max`` / ``f_norm_max``
    (:mod:`~ddpp_opt.regression.constrained`) select the CVXPY backend.

    Parameters
    ----------
    f_max, f_norm_max, f_norm, solver
        Gain bounds and CVXPY solver (:class:`~ddpp_opt.regression.constrained.GainBounded`);
        all keyword-only, all unset by default (plain LS).
    """

    name: ClassVar[str] = "ls"
    backends: ClassVar[tuple[str, ...]] = ("numpy", "cvxpy", "structured", "normal")

    def solve_numpy(self, problem: IdentityProblem) -> Solution:
        """Solve with numpy's SVD."""
        split = ls_split(problem)
        if split.eta is None:
            return Solution(None, Status.DEGENERATE, split.message)
        return Solution(split.eta)

    def solve_structured(self, problem: IdentityProblem) -> Solution:
        """Compressed-QR R factor (never forms X) and a triangular solve (issue 7)."""
        eta, message = ls_fast(replace(problem, structure="compressed"))
        return Solution(eta, Status.OPTIMAL if eta is not None else Status.DEGENERATE, message)

    def solve_normal(self, problem: IdentityProblem) -> Solution:
        """Normal equations from the Kronecker Gram identities, Cholesky, triangular solve:
        the fastest path; it squares the condition number of X (issue 7)."""
        eta, message = ls_fast(replace(problem, structure="normal"))
        return Solution(eta, Status.OPTIMAL if eta is not None else Status.DEGENERATE, message)

    def solve_cvxpy(self, problem: IdentityProblem) -> Solution:
        """Solve with CVXPY (Clarabel by default) on the compressed R factor."""
        t0 = time.perf_counter()
        p, d = problem.p, problem.family_dim
        bounds = self._bound_structure(problem)
        R11, c = problem.R[:p, :p], problem.R[:p, p]
        if d == 0 and not bounds:  # numpy only for the rank test
            scale = equilibrate(R11)
            message = rank_message(np.linalg.svd(R11 * scale, compute_uv=False), p)
            if message:
                return Solution(None, Status.DEGENERATE, message)
            E, e0, eta_ref = np.diag(scale), np.zeros(p), None
        else:
            split = ls_split(problem, pick_member=d > 0)
            if split.eta is None:
                return Solution(None, Status.DEGENERATE, split.message)
            eta_ref = split.eta  # the reference of the bound test
            if d:  # complement from the solver; the family part is best_member's move
                E, e0 = split.complement, split.eta - split.eta0
            else:
                E, e0 = np.diag(split.scale), np.zeros(p)
        structure = cvxpy_.Structure(p, E.shape[1], problem.n, problem.m, **bounds)
        values = {"A": R11 @ E, "b": c - R11 @ e0, **self._bound_values(problem, E)}
        _, sol = solve_compressed(problem, structure, values, E, e0, self.solver)
        return timed(self._check_bounds(problem, sol, eta_ref), t0)

"""Least squares: ``min ||X eta - U||_2`` for the identity (1.15), optionally with gain bounds."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..backends import cvxpy_
from ..backends.numpy_ import equilibrate, ls_split, rank_message
from ..identity import IdentityProblem
from ..result import Status
from .base import Solution
from .constrained import GainBounded
from .kinds import Conic, LeastSquares, Posed
from .registry import Kind, register_formulation


@register_formulation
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
    return the same member. The numpy solver's ``factorization`` option
    (``solver_options={"factorization": "compressed"}`` or ``"normal"``, formerly the backends
    ``"structured"`` and ``"normal"``) computes R without forming X and solves by a triangular
    solve (docs/solvers.md). The gain bounds ``f_max`` / ``f_norm_max``
    (:mod:`~ddpp_opt.regression.constrained`) select the CVXPY backend.

    Parameters
    ----------
    f_max, f_norm_max, f_norm, solver
        Gain bounds and CVXPY solver (:class:`~ddpp_opt.regression.constrained.GainBounded`);
        all keyword-only, all unset by default (plain LS).
    """

    name: ClassVar[str] = "ls"
    poses: ClassVar[Mapping[str, Kind]] = {"numpy": Kind.LEAST_SQUARES, "cvxpy": Kind.CONIC}

    def pose(self, problem: IdentityProblem, backend: str) -> Posed | Solution:
        """numpy: the identity's least squares; cvxpy: the conic problem on the compressed R
        factor (:meth:`pose_conic`)."""
        if backend == "cvxpy":
            return self.pose_conic(problem)
        return LeastSquares(problem)

    def pose_conic(self, problem: IdentityProblem) -> Conic | Solution:
        """The compressed problem ``min ||R11 E y - (c - R11 e0)||`` with the gain bounds
        (the class docstring), or a Solution when the rank test fails."""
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
        return Conic(problem, structure, values, E, e0, self.solver, eta_ref)

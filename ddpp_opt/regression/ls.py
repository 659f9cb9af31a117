"""Least squares: ``min ||X eta - U||_2`` for the identity (1.15)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..identity import IdentityProblem, best_member
from ..result import Status
from .base import Formulation, Solution


@dataclass(frozen=True)
class LS(Formulation):
    """Ordinary least squares on (1.15), the method of [5] and Table 3.1 (a)-(b).

    Solved through the SVD of the column-equilibrated R factor of ``[X U]``
    (:attr:`IdentityProblem.R`; the LS solution does not depend on column scaling, its
    accuracy does). When the solution family has dimension d > 0 (multi-input, unequal
    controllability indices) the d weakest singular directions are that family: the solution is
    the truncated (rank p - d) solution plus the member with the best-conditioned T
    (:func:`ddpp_opt.identity.best_member`). With d = 0 this is plain least squares.
    """

    name: ClassVar[str] = "ls"
    backends: ClassVar[tuple[str, ...]] = ("numpy",)

    def solve_numpy(self, problem: IdentityProblem) -> Solution:
        """Solve with numpy's SVD."""
        p = problem.p
        R11, c = problem.R[:p, :p], problem.R[:p, p]
        norms = np.linalg.norm(R11, axis=0)
        scale = 1.0 / np.where(norms > 0, norms, 1.0)
        Us, s, Vt = np.linalg.svd(R11 * scale)
        r = p - problem.family_dim
        if s[r - 1] <= np.finfo(float).eps * s[0] * p:
            return Solution(None, Status.DEGENERATE,
                            f"the regression matrix has rank < {r} (cond {s[0] / s[r - 1]:.3g})")
        eta0 = scale * (Vt[:r].T @ ((Us[:, :r].T @ c) / s[:r]))
        return Solution(best_member(eta0, scale[:, None] * Vt[r:].T, problem.n))

"""Total least squares (3.7)-(3.8): ``min ||[dX dU]||_F`` s.t. ``(X + dX) eta = U + dU``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import scipy.linalg

from ..identity import IdentityProblem, best_member
from ..result import Status
from .base import Formulation, Solution

V22_TOL = 1e3 * np.finfo(float).eps


@dataclass(frozen=True)
class TLS(Formulation):
    """Total least squares through the SVD of ``[X U]`` (3.8): ``eta = -V12 / V22`` (3.7).

    When the solution family has dimension d > 0 the last d + 1 right singular vectors span
    ``[eta; -1]`` and the family; the member with ``-1`` in the last entry and the
    best-conditioned T is returned. ``V22 ~ 0`` (no TLS solution: the data are compatible with
    ``eta`` at infinity) gives ``Status.DEGENERATE``.
    """

    name: ClassVar[str] = "tls"
    backends: ClassVar[tuple[str, ...]] = ("numpy",)

    def solve_numpy(self, problem: IdentityProblem) -> Solution:
        """Solve with numpy's SVD of the augmented matrix."""
        _, _, Vt = np.linalg.svd(problem.R)  # same right singular vectors as [X U] (3.8)
        d = problem.family_dim
        W = Vt[-(d + 1):].T  # (p + 1) x (d + 1)
        w = W[-1]
        if np.linalg.norm(w) <= V22_TOL:
            return Solution(None, Status.DEGENERATE,
                            f"TLS solution does not exist: |V22| = {np.linalg.norm(w):.3g} ~ 0 "
                            "(3.7)")
        eta0 = W[:-1] @ (-w / (w @ w))
        basis = W[:-1] @ scipy.linalg.null_space(w[None, :]) if d else np.zeros((problem.p, 0))
        return Solution(best_member(eta0, basis, problem.n))

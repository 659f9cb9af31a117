"""What every regression formulation is: a frozen configuration that solves an IdentityProblem."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..errors import InvalidParameterError
from ..identity import IdentityProblem
from ..result import Status

__all__ = ["Formulation", "Solution"]


@dataclass(frozen=True)
class Solution:
    """What a formulation returns to :func:`ddpp_opt.place`.

    Attributes
    ----------
    eta : ndarray or None
        The unknowns (1.16); None for formulations that return F, A, B directly.
    status : Status
    message : str
    F, A, B : ndarray or None
        Only for formulations without eta (``two-step``).
    setup, solve : float
        Seconds spent building the problem and in the solver.
    info : dict
        Backend extras (iterations, solver name, ...).
    """

    eta: np.ndarray | None
    status: Status = Status.OPTIMAL
    message: str = "solved"
    F: np.ndarray | None = None
    A: np.ndarray | None = None
    B: np.ndarray | None = None
    setup: float = 0.0
    solve: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Formulation:
    """Base class of the regression formulations (frozen dataclasses of hyperparameters).

    A subclass sets ``name`` (its registry key), ``backends`` (supported backends, the
    first is the default) and implements ``solve_<backend>(problem) -> Solution`` for each.
    """

    name: ClassVar[str] = ""
    backends: ClassVar[tuple[str, ...]] = ("numpy",)

    def check_backend(self, backend: str | None) -> str:
        """Return the backend to use (the default when ``None``); reject unsupported ones."""
        if backend is None:
            return self.backends[0]
        if backend not in self.backends:
            raise InvalidParameterError(
                f"backend: '{self.name}' does not support backend {backend!r}; "
                f"valid: {', '.join(self.backends)}")
        return backend

    def solve(self, problem: IdentityProblem, backend: str | None = None) -> Solution:
        """Solve ``problem`` on ``backend``; the wall time of the call is the solve time
        unless the backend reports a setup/solve split itself."""
        backend = self.check_backend(backend)
        t0 = time.perf_counter()
        sol: Solution = getattr(self, f"solve_{backend}")(problem)
        if sol.setup == 0.0 and sol.solve == 0.0:
            sol = Solution(sol.eta, sol.status, sol.message, sol.F, sol.A, sol.B, 0.0,
                           time.perf_counter() - t0, sol.info)
        return sol

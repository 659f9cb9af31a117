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
    uses_realization: ClassVar[bool] = True
    """False for formulations whose answer does not depend on the reference model's
    realization (``two-step`` uses its poles only): :func:`ddpp_opt.place` then skips the
    refinement of :mod:`ddpp_opt.realization`."""

    uses_ls_model: ClassVar[bool] = False
    """True when the gain comes from the least-squares model of the window (``two-step``): the
    verdict then checks it on the instrumental model only (:func:`ddpp_opt.evidence.assess`)."""

    def in_units(self, scaling: Any) -> Formulation | None:
        """This formulation for data in the internal units of ``scaling``
        (:class:`~ddpp_opt.scaling.Scaling`): hyperparameters with units (noise levels, priors)
        mapped, or None when they cannot be (then :func:`ddpp_opt.place` does not normalize).
        The default, for unit-free hyperparameters, is the formulation itself."""
        return self

    def fixed_target(self) -> bool:
        """True when the hyperparameters refer to the given reference model's coordinates (a
        prior eta), so the realization must not be changed."""
        return False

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

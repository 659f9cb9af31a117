"""What every regression formulation is: a frozen configuration that poses an IdentityProblem.

A formulation poses a problem of a :class:`~.registry.Kind` for a backend
(:meth:`Formulation.pose`); the solver registered for that (kind, backend) pair solves it;
:meth:`Formulation.finish` turns the solver's answer into the formulation's (bound checks, the
gain of a fitted model, ...).
docs/solvers.md describes the registry.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from ..identity import IdentityProblem
from ..result import Status
from .registry import Kind, RegistrationError, SolverEntry, resolve_backend

if TYPE_CHECKING:
    from .kinds import Posed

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

    A subclass sets ``name`` (its registry key) and ``poses``, the kind of problem it poses on
    each backend it supports (the first is the default), and implements :meth:`pose` (and,
    when the solver's answer needs work, :meth:`finish`). Registering it with
    :func:`~ddpp_opt.regression.registry.register_formulation` checks that a solver is
    registered for every declared pair.
    """

    name: ClassVar[str] = ""
    poses: ClassVar[Mapping[str, Kind]] = {}
    """backend -> the :class:`~.registry.Kind` of problem posed on it; the first is the
    default backend."""
    backends: ClassVar[tuple[str, ...]] = ()
    """The backends of ``poses``, in order (set from ``poses`` for every subclass)."""
    uses_realization: ClassVar[bool] = True
    """False for formulations whose answer does not depend on the reference model's
    realization (``two-step`` uses its poles only): :func:`ddpp_opt.place` then skips the
    refinement of :mod:`ddpp_opt.realization`."""

    uses_ls_model: ClassVar[bool] = False
    """True when the gain comes from the least-squares model of the window (``two-step``): the
    verdict then checks it on the instrumental model only (:func:`ddpp_opt.evidence.assess`)."""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.backends = tuple(cls.poses)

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

    def required_backend(self) -> tuple[str, str] | None:
        """``(backend, reason)`` when this configuration can only run on one backend (gain
        bounds need CVXPY), else None (the default)."""
        return None

    def pose(self, problem: IdentityProblem, backend: str) -> Posed | Solution:
        """The problem of kind ``poses[backend]`` for ``problem``, or a Solution when the
        answer is known without a solver (a failed rank test, an inactive constraint)."""
        raise NotImplementedError(f"{type(self).__name__}.pose")

    def finish(self, problem: IdentityProblem, posed: Posed, sol: Solution) -> Solution:
        """The formulation's answer from the solver's ``sol`` for ``posed`` (default: as is)."""
        return sol

    def check_backend(self, backend: str | None) -> str:
        """Return the backend to use (the default when ``None``); reject unsupported ones.

        Raises
        ------
        InvalidParameterError
            The backend is not declared, or the configuration needs another one.
        """
        return resolve_backend(self, backend)[0]

    def solver_for(self, backend: str | None = None,
                   solver_options: Mapping[str, Any] | None = None
                   ) -> tuple[str, SolverEntry, dict[str, Any]]:
        """``(backend, registered solver, validated solver options)`` for this formulation
        (:func:`~.registry.resolve_backend`)."""
        return resolve_backend(self, backend, solver_options)

    def solve(self, problem: IdentityProblem, backend: str | None = None,
              solver_options: Mapping[str, Any] | None = None) -> Solution:
        """Pose ``problem`` for ``backend``, solve it with the registered solver, finish.

        The wall time of the call is the solve time unless the solver reports a setup/solve
        split itself; then everything but its solve time is setup.

        Raises
        ------
        InvalidParameterError
            An unsupported backend or bad ``solver_options``.
        RegistrationError
            :meth:`pose` returned a problem of another kind than ``poses`` declares.
        """
        backend, entry, options = self.solver_for(backend, solver_options)
        t0 = time.perf_counter()
        posed = self.pose(problem, backend)
        if isinstance(posed, Solution):
            sol = posed
        elif posed.kind is not entry.kind:
            raise RegistrationError(
                f"{type(self).__name__}.pose: returned a {posed.kind.value} problem for backend "
                f"{backend!r}, where poses declares {entry.kind.value}")
        else:
            sol = self.finish(problem, posed, entry.fn(posed, options))
        if sol.setup == 0.0 and sol.solve == 0.0:
            return replace(sol, solve=time.perf_counter() - t0)
        return replace(sol, setup=time.perf_counter() - t0 - sol.solve)

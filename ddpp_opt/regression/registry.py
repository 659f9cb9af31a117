"""Problem kinds, the solver registry and the formulation registry.

A formulation *poses* a problem of a :class:`Kind` for a backend (:meth:`Formulation.pose
<ddpp_opt.regression.base.Formulation.pose>`); a *solver* registered for that (kind, backend)
pair solves it. Registering is one line next to the solver::

    @register_solver(Kind.LEAST_SQUARES, "numpy", options={"factorization": check_factorization})
    def solve_least_squares(posed: LeastSquares, options: Mapping[str, Any]) -> Solution: ...

and a formulation is registered with :func:`register_formulation`, which checks that every
(backend, kind) pair it declares in ``poses`` has a registered solver, so a broken declaration
raises :class:`RegistrationError` when its module is imported, not when a user first asks for
that backend. docs/solvers.md describes the design.
"""

from __future__ import annotations

import enum
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeVar

from ..errors import DDPPError, InvalidParameterError

if TYPE_CHECKING:
    from .base import Formulation, Solution

__all__ = ["DEPRECATED_BACKENDS", "FORMULATIONS", "Kind", "RegistrationError", "SolverEntry",
           "check_formulation", "find_solver", "register_formulation", "register_solver",
           "resolve_backend", "solvers"]


class Kind(str, enum.Enum):
    """The kinds of problem a formulation can pose (see docs/solvers.md)."""

    LEAST_SQUARES = "least-squares"
    """``min ||X eta - U||`` of the identity (1.15) with its solution family, on an R factor of
    ``[X U]`` (:class:`~ddpp_opt.regression.kinds.LeastSquares`)."""
    DENSE_LEAST_SQUARES = "dense-least-squares"
    """``min ||M eta - b||`` for an explicit matrix (a projected or stacked system), column
    equilibrated, with a family of given dimension
    (:class:`~ddpp_opt.regression.kinds.DenseLeastSquares`)."""
    TLS_SUBSPACE = "tls-subspace"
    """Total least squares (3.7)-(3.8): the smallest right singular subspace of ``[X U]``
    (:class:`~ddpp_opt.regression.kinds.TLSSubspace`)."""
    CONIC = "conic"
    """A compressed least squares with cone constraints (gain bounds, LMIs): an SOCP/SDP
    (:class:`~ddpp_opt.regression.kinds.Conic`)."""
    MODEL_FIT = "model-fit"
    """The model (1.1) fitted to the window by least squares
    (:class:`~ddpp_opt.regression.kinds.ModelFit`)."""
    STRUCTURED_EIV = "structured-eiv"
    """The errors-in-variables (structured TLS) fit of the model (3.1)-(3.6), (3.14)
    (:class:`~ddpp_opt.regression.kinds.EIVFit`)."""


class RegistrationError(DDPPError, TypeError):
    """A formulation declares a (backend, kind) pair no solver is registered for, or a solver
    is registered twice for one pair."""


SolverFn = Callable[[Any, Mapping[str, Any]], "Solution"]
"""A solver: ``fn(posed, options) -> Solution``; ``posed`` is the problem object of its kind."""
OptionCheck = Callable[[Any], Any]
"""Validates (and normalizes) one solver option value; raises InvalidParameterError."""
_F = TypeVar("_F", bound=Callable[..., Any])
_C = TypeVar("_C", bound="type[Formulation]")


@dataclass(frozen=True)
class SolverEntry:
    """One registered solver.

    Attributes
    ----------
    kind : Kind
    backend : str
    fn : callable
        ``fn(posed, options) -> Solution``.
    options : dict
        The solver options it accepts, each with its validator.
    """

    kind: Kind
    backend: str
    fn: SolverFn
    options: Mapping[str, OptionCheck] = field(default_factory=dict)

    def check_options(self, options: Mapping[str, Any] | None) -> dict[str, Any]:
        """Validated solver options (unknown names raise, naming ``solver_options``)."""
        options = dict(options or {})
        unknown = sorted(set(options) - set(self.options))
        if unknown:
            valid = ", ".join(sorted(self.options)) or "(none)"
            raise InvalidParameterError(
                f"solver_options: unknown option(s) {unknown} for the {self.backend} solver of "
                f"{self.kind.value} problems; valid: {valid}")
        return {k: self.options[k](v) for k, v in options.items()}


_SOLVERS: dict[tuple[Kind, str], SolverEntry] = {}
FORMULATIONS: dict[str, type[Formulation]] = {}
"""The formulation registry: ``method`` name -> class (:func:`register_formulation`)."""

DEPRECATED_BACKENDS: dict[str, tuple[str, dict[str, Any]]] = {
    "structured": ("numpy", {"factorization": "compressed"}),
    "normal": ("numpy", {"factorization": "normal"}),
}
"""Old backend names that were factorizations of the numpy solver: name -> (backend, solver
options). They still work, with a DeprecationWarning, for the formulations whose numpy kind
takes a ``factorization`` (``ls``, ``tls``)."""


def register_solver(kind: Kind, backend: str, *, options: Mapping[str, OptionCheck] | None = None
                    ) -> Callable[[_F], _F]:
    """Decorator registering ``fn(posed, options) -> Solution`` for ``(kind, backend)``.

    Parameters
    ----------
    kind : Kind
    backend : str
        The backend name users pass as ``place(..., backend=...)``.
    options : dict, optional
        Accepted solver options (``place(..., solver_options=...)``), name -> validator.

    Raises
    ------
    RegistrationError
        A solver is already registered for the pair.
    """
    def deco(fn: _F) -> _F:
        key = (Kind(kind), backend)
        if key in _SOLVERS and _SOLVERS[key].fn is not fn:
            raise RegistrationError(
                f"register_solver: a solver for ({key[0].value}, {backend!r}) is already "
                f"registered ({_SOLVERS[key].fn.__module__}.{_SOLVERS[key].fn.__qualname__})")
        _SOLVERS[key] = SolverEntry(key[0], backend, fn, dict(options or {}))
        return fn
    return deco


def solvers() -> dict[tuple[Kind, str], SolverEntry]:
    """A copy of the solver registry."""
    return dict(_SOLVERS)


def find_solver(kind: Kind, backend: str) -> SolverEntry:
    """The solver registered for ``(kind, backend)``.

    Raises
    ------
    RegistrationError
        None is registered.
    """
    try:
        return _SOLVERS[(kind, backend)]
    except KeyError:
        raise RegistrationError(
            f"no solver registered for ({kind.value}, {backend!r}); registered: "
            f"{', '.join(f'({k.value}, {b})' for k, b in sorted(_SOLVERS))}") from None


def check_formulation(cls: type[Formulation]) -> None:
    """Check that every ``(backend, kind)`` pair ``cls.poses`` declares has a solver.

    Raises
    ------
    RegistrationError
        A missing solver, an empty declaration or no ``name``.
    """
    if not cls.name:
        raise RegistrationError(f"{cls.__qualname__}: a registered formulation needs a name")
    if not cls.poses:
        raise RegistrationError(f"{cls.__qualname__}: poses declares no (backend, kind) pair")
    for backend, kind in cls.poses.items():
        if (kind, backend) not in _SOLVERS:
            raise RegistrationError(
                f"{cls.__qualname__} ('{cls.name}') poses {kind.value} problems on backend "
                f"{backend!r}, but no solver is registered for ({kind.value}, {backend!r})")


def register_formulation(cls: _C) -> _C:
    """Class decorator: check ``cls`` (:func:`check_formulation`) and add it to
    :data:`FORMULATIONS` under ``cls.name``.

    Raises
    ------
    RegistrationError
        A broken declaration, or another class already registered under the name.
    """
    check_formulation(cls)
    old = FORMULATIONS.get(cls.name)
    if old is not None and old is not cls and old.__qualname__ != cls.__qualname__:
        raise RegistrationError(f"register_formulation: '{cls.name}' is already registered "
                                f"({old.__module__}.{old.__qualname__})")
    FORMULATIONS[cls.name] = cls
    return cls


def resolve_backend(form: Formulation, backend: str | None,
                    solver_options: Mapping[str, Any] | None = None
                    ) -> tuple[str, SolverEntry, dict[str, Any]]:
    """The backend, its solver and the validated solver options for ``form``.

    ``None`` selects the formulation's default (its first declared backend, or the one its
    configuration requires, :meth:`Formulation.required_backend`). A deprecated backend name
    (:data:`DEPRECATED_BACKENDS`) warns and maps to its backend and solver options.

    Raises
    ------
    InvalidParameterError
        An unsupported backend (the message lists the valid ones), a backend the configuration
        rules out, or bad solver options.
    """
    opts = dict(solver_options or {})
    poses = form.poses
    if isinstance(backend, str) and backend not in poses and backend in DEPRECATED_BACKENDS:
        new, implied = DEPRECATED_BACKENDS[backend]
        kind = poses.get(new)
        if kind is not None and set(implied) <= set(find_solver(kind, new).options):
            warnings.warn(
                f"backend={backend!r} is deprecated: use backend={new!r} with "
                f"solver_options={implied!r} (a factorization of the numpy solver)",
                DeprecationWarning, stacklevel=4)
            backend, opts = new, {**implied, **opts}
    required = form.required_backend()
    if backend is None:
        backend = required[0] if required else next(iter(poses))
    if not isinstance(backend, str) or backend not in poses:
        raise InvalidParameterError(
            f"backend: '{form.name}' does not support backend {backend!r}; "
            f"valid: {', '.join(poses)}")
    if required and backend != required[0]:
        raise InvalidParameterError(
            f"backend: {required[1]} need(s) backend={required[0]!r}, got {backend!r}")
    entry = find_solver(poses[backend], backend)
    return backend, entry, entry.check_options(opts)

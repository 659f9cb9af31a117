"""The problem objects a formulation poses, one class per :class:`~.registry.Kind`.

Each is a small frozen record of what its solvers need; the solvers registered for its kind
(:func:`~ddpp_opt.regression.registry.register_solver`) turn it into a
:class:`~ddpp_opt.regression.base.Solution`. ``context`` carries what the posing formulation
needs back in :meth:`~ddpp_opt.regression.base.Formulation.finish` (no solver reads it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..identity import IdentityProblem
from .registry import Kind

__all__ = ["Conic", "DenseLeastSquares", "EIVFit", "LeastSquares", "ModelFit", "Posed",
           "TLSSubspace"]


@dataclass(frozen=True)
class Posed:
    """Base of the posed problems: the identity problem it came from and the kind."""

    kind: ClassVar[Kind]
    problem: IdentityProblem
    context: dict[str, Any] = field(default_factory=dict, kw_only=True)


@dataclass(frozen=True)
class LeastSquares(Posed):
    """``min ||X eta - U||`` of the identity (1.15) with its solution family
    (:attr:`IdentityProblem.family_dim`): the member with the best-conditioned T. The solver
    chooses how the R factor of ``[X U]`` is computed (its ``factorization`` option)."""

    kind: ClassVar[Kind] = Kind.LEAST_SQUARES


@dataclass(frozen=True)
class DenseLeastSquares(Posed):
    """``min ||M eta - b||`` for an explicit ``M`` (k x p), column equilibrated, with a
    solution family of dimension ``family_dim`` (the weakest singular directions; the member
    with the best-conditioned T). ``label`` names M in the rank-test message, ``hint`` is
    appended to it."""

    kind: ClassVar[Kind] = Kind.DENSE_LEAST_SQUARES
    M: np.ndarray
    b: np.ndarray
    family_dim: int = 0
    label: str = "the regression matrix"
    hint: str = ""


@dataclass(frozen=True)
class TLSSubspace(Posed):
    """Total least squares (3.7)-(3.8) of the identity: the ``d + 1`` smallest right
    singular vectors of ``[X U]`` (d the family dimension) and the member with ``-1`` in the
    last entry and the best-conditioned T."""

    kind: ClassVar[Kind] = Kind.TLS_SUBSPACE


@dataclass(frozen=True)
class Conic(Posed):
    """A compressed least squares with cone constraints, in ``y`` with ``eta = E y + e0``.

    ``structure`` (:class:`~ddpp_opt.backends.cvxpy_.Structure`) fixes the constraint kinds,
    ``values`` the data (``A``, ``b``, and the constraint data), ``solver`` the CVXPY solver
    (None: the default for the structure). ``reference`` is the same formulation's solution
    without the constraints, when known.
    """

    kind: ClassVar[Kind] = Kind.CONIC
    structure: Any
    values: dict[str, Any]
    E: np.ndarray
    e0: np.ndarray | float
    solver: str | None = None
    reference: np.ndarray | None = None


@dataclass(frozen=True)
class ModelFit(Posed):
    """The model ``[A B] = X0 P1 [X0 P2; U0]^+`` (1.1) fitted to the window; the solution
    carries A and B (no eta)."""

    kind: ClassVar[Kind] = Kind.MODEL_FIT


@dataclass(frozen=True)
class EIVFit(Posed):
    """The errors-in-variables fit of (A, B[, c]) to the raw window (X0, U0), started from
    (A0, B0); ``noise_std`` per state channel; ``exact_tol``, ``tol``, ``max_iter`` and
    ``offset`` as in :class:`~ddpp_opt.regression.eiv.EIV`, ``steps`` the samples of steps of
    the constant (:attr:`~ddpp_opt.identity.IdentityProblem.steps`). The solution carries A,
    B and in ``info`` the noise estimate ``E``, the offset ``c`` (with steps: the constant at
    the window's end) and the trend ``d`` (offset level 2)."""

    kind: ClassVar[Kind] = Kind.STRUCTURED_EIV
    X0: np.ndarray
    U0: np.ndarray
    noise_std: np.ndarray
    A0: np.ndarray
    B0: np.ndarray
    exact_tol: float = 0.03
    tol: float = 1e-8
    max_iter: int = 200
    offset: int = 0
    steps: tuple[int, ...] = ()

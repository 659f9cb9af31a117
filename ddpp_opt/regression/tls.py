"""Total least squares (3.7)-(3.8): ``min ||[dX dU]||_F`` s.t. ``(X + dX) eta = U + dU``.

For fixed eta the smallest correction has ``||[dX dU]||_F^2 = ||X eta - U||^2 / (1 + ||eta||^2)``
(the residual projected on the normal ``[eta; -1]``), so TLS minimises that Rayleigh quotient of
``[X U]^T [X U] = R^T R`` over eta: the numpy solver reads the minimiser off the SVD (3.8), the
casadi solver maximises the equivalent whitened quotient with IPOPT
(:func:`ddpp_opt.backends.casadi_.solve_tls_subspace`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar

from ..backends import casadi_ as _casadi  # noqa: F401  (registers the casadi solver)
from ..backends.numpy_ import V22_TOL, tls_from_subspace
from ..identity import IdentityProblem
from .base import Formulation
from .kinds import TLSSubspace
from .registry import Kind, register_formulation

__all__ = ["TLS", "V22_TOL", "tls_from_subspace"]


@register_formulation
@dataclass(frozen=True)
class TLS(Formulation):
    """Total least squares through the SVD of ``[X U]`` (3.8): ``eta = -V12 / V22`` (3.7).

    When the solution family has dimension d > 0 the last d + 1 right singular vectors span
    ``[eta; -1]`` and the family; the member with ``-1`` in the last entry and the
    best-conditioned T is returned. ``V22 ~ 0`` (no TLS solution: the data are compatible with
    ``eta`` at infinity) gives ``Status.DEGENERATE``.

    Backends: ``numpy`` (SVD of the R factor, which shares the right singular vectors with
    ``[X U]``; its ``factorization`` option ``"compressed"`` / ``"normal"`` computes R
    without forming X and uses inverse iteration for large R, issue 7) and ``casadi`` (IPOPT
    on the reduced problem, :func:`ddpp_opt.backends.casadi_.solve_tls_subspace`).
    """

    name: ClassVar[str] = "tls"
    poses: ClassVar[Mapping[str, Kind]] = {"numpy": Kind.TLS_SUBSPACE,
                                           "casadi": Kind.TLS_SUBSPACE}

    def pose(self, problem: IdentityProblem, backend: str) -> TLSSubspace:
        """The TLS subspace problem (the same on every backend)."""
        return TLSSubspace(problem)

"""Ridge regression towards a prior: ``min ||X eta - U||^2 + lam ||W (eta - eta_prior)||^2``.

The prior ``eta_prior = (T0, F0)`` (1.16) usually comes from the model that was available before
the experiment, e.g. the uncertain model (3.32) with the initial gain (3.35): T0 solves the
model-based identity ``T0 (A0 + B0 F0) = A_d T0``, ``T0 B0 = B_d``
(:func:`~ddpp_opt.backends.numpy_.model_identity`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..backends import cvxpy_
from ..backends.numpy_ import lsq_split, model_identity
from ..errors import DimensionError, InvalidParameterError
from ..identity import IdentityProblem
from ..result import Status
from ..validate import as_float, as_matrix, as_vector
from .base import Solution
from .constrained import GainBounded
from .kinds import Conic, DenseLeastSquares, Posed
from .ls import LS
from .registry import Kind, register_formulation

__all__ = ["Prior", "Ridge", "as_prior", "prior_eta"]


def _freeze(a: np.ndarray) -> tuple:
    return tuple(map(tuple, a)) if a.ndim == 2 else tuple(a)


@dataclass(frozen=True)
class Prior:
    """A validated prior of :class:`Ridge` and :class:`~ddpp_opt.regression.StableT`:
    either the unknowns ``eta`` or an initial model ``(A0, B0[, F0])``, frozen (hashable and
    comparable, so a formulation holding it is too). Build it with :func:`as_prior`.

    Attributes
    ----------
    eta_values : tuple of float or None
        ``eta_prior`` (T row-major, then F, then any input-coupling entries).
    model : tuple or None
        ``(A0, B0, F0 or None)`` as nested tuples; the arrays are the properties ``A0``,
        ``B0``, ``F0`` (``eta`` for ``eta_values``).
    """

    eta_values: tuple[float, ...] | None = None
    model: tuple[tuple, tuple, tuple | None] | None = None

    @property
    def is_model(self) -> bool:
        """True for a model prior ``(A0, B0[, F0])``."""
        return self.model is not None

    @property
    def eta(self) -> np.ndarray | None:
        """``eta_prior`` as an array (None for a model prior)."""
        return None if self.eta_values is None else np.array(self.eta_values)

    @property
    def A0(self) -> np.ndarray | None:
        """The model's A0 (None for an eta prior)."""
        return None if self.model is None else np.array(self.model[0])

    @property
    def B0(self) -> np.ndarray | None:
        """The model's B0 (None for an eta prior)."""
        return None if self.model is None else np.array(self.model[1])

    @property
    def F0(self) -> np.ndarray | None:
        """The model's gain F0 (None when not given)."""
        return None if self.model is None or self.model[2] is None else np.array(self.model[2])

    def value(self) -> Any:
        """The prior as the user gives it: ``eta`` or ``(A0, B0)`` / ``(A0, B0, F0)``."""
        if self.model is None:
            return self.eta
        return (self.A0, self.B0) if self.model[2] is None else (self.A0, self.B0, self.F0)


def as_prior(value: Any) -> Prior | None:
    """Validate a ``prior=`` option and freeze it (:class:`Prior`).

    Accepted: None; a :class:`Prior`; a vector ``eta_prior`` of length p (T row-major, then
    F, then any input-coupling entries); a model ``(A0, B0)``; a model with gain
    ``(A0, B0, F0)``.

    Raises
    ------
    DimensionError, NonFiniteError, InvalidParameterError
    """
    if value is None or isinstance(value, Prior):
        return value
    if isinstance(value, (tuple, list)) and len(value) in (2, 3) \
            and all(np.ndim(v) == 2 for v in value):
        A0 = as_matrix("prior[0] (A0)", value[0])
        A0 = as_matrix("prior[0] (A0)", A0, cols=A0.shape[0])
        B0 = as_matrix("prior[1] (B0)", value[1], rows=A0.shape[0])
        F0 = None
        if len(value) == 3:
            F0 = _freeze(as_matrix("prior[2] (F0)", value[2], rows=B0.shape[1],
                                   cols=A0.shape[0]))
        return Prior(model=(_freeze(A0), _freeze(B0), F0))
    try:
        eta = as_vector("prior", value)
    except DimensionError as exc:
        raise InvalidParameterError(
            "prior: expected None, a vector eta_prior, (A0, B0) or (A0, B0, F0)") from exc
    return Prior(eta_values=_freeze(eta))


def prior_eta(prior: Prior | None, problem: IdentityProblem) -> np.ndarray:
    """The prior as a vector of length p for ``problem`` (zeros when None).

    A model ``(A0, B0[, F0])`` gives the unknowns ``(T0, F0~, Z0)`` of the model-based identity
    (:func:`~ddpp_opt.backends.numpy_.model_identity`).

    Raises
    ------
    DimensionError
        The prior does not fit the sizes of the problem.
    """
    p, n, m = problem.p, problem.n, problem.m
    if prior is None:
        return np.zeros(p)
    if prior.model is None:
        eta = np.array(prior.eta_values)
        if eta.size != p:
            raise DimensionError(f"prior: expected eta_prior with p = {p} entries for n = {n}, "
                                 f"m = {m}, got {eta.size}")
        return eta
    A0, B0 = np.array(prior.model[0]), np.array(prior.model[1])
    if B0.shape != (n, m):
        raise DimensionError(f"prior: the model has n = {B0.shape[0]}, m = {B0.shape[1]}, the "
                             f"data n = {n}, m = {m}")
    return model_identity(A0, B0, problem.target, prior.F0)


@register_formulation
@dataclass(frozen=True)
class Ridge(GainBounded):
    """Ridge (Tikhonov) regression of the identity towards a prior.

    ``min_eta ||X eta - U||^2 + lam ||W (eta - eta_prior)||^2`` with ``W = diag(weight)``
    (1.15)-(1.18). ``lam -> 0`` gives least squares (``lam = 0`` *is* :class:`LS`,
    including its choice of family member when d > 0); ``lam > 0`` makes the solution unique
    and, for d > 0, picks the member closest to the prior. Note that ``||X eta - U||^2`` grows
    with the window length and the data amplitude, so choose ``lam`` relative to
    ``||X||_2^2`` (the square of the largest singular value).

    Parameters
    ----------
    lam : float
        ``>= 0``.
    prior : array_like or tuple, optional
        ``eta_prior`` (length p), an initial model ``(A0, B0)`` (T0 and F0 from the model-based
        identity) or ``(A0, B0, F0)`` (the given gain, e.g. (3.35), and T0 for it); None
        shrinks towards 0.
    weight : array_like, optional
        Nonnegative diagonal of W (length p); default all ones.
    f_max, f_norm_max, f_norm, solver
        Gain bounds and CVXPY solver (:class:`~ddpp_opt.regression.constrained.GainBounded`).

    Notes
    -----
    numpy: the stacked system ``[R11; sqrt(lam) W] eta = [c; sqrt(lam) W eta_prior]`` (R11, c
    from :attr:`IdentityProblem.R`) by column-equilibrated least squares (a dense
    least-squares problem with the rank test of :func:`~ddpp_opt.backends.numpy_.rank_message`).
    cvxpy: the QR
    factor of that stack (p rows, so the compiled problem is the one of ``ls``), with optional
    gain bounds.
    """

    name: ClassVar[str] = "ridge"
    poses: ClassVar[Mapping[str, Kind]] = {"numpy": Kind.DENSE_LEAST_SQUARES,
                                           "cvxpy": Kind.CONIC}

    lam: float = 1e-3
    prior: Prior | None = None
    weight: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "lam", as_float("lam", self.lam, lo=0.0))
        object.__setattr__(self, "prior", as_prior(self.prior))
        if self.weight is not None:
            w = as_vector("weight", self.weight)
            if (w < 0).any():
                raise InvalidParameterError(f"weight: expected nonnegative values, got "
                                            f"{w.tolist()}")
            object.__setattr__(self, "weight", _freeze(w))

    def in_units(self, scaling: Any) -> Ridge | None:
        """Ridge is not unit-invariant by design (the penalty acts on eta in the given units):
        no normalization unless ``lam = 0`` (plain LS)."""
        return self if self.lam == 0.0 and not self.bounded else None

    def fixed_target(self) -> bool:
        """The penalty lives in the given reference model's coordinates."""
        return self.lam > 0.0

    def _stack(self, problem: IdentityProblem) -> tuple[np.ndarray, np.ndarray]:
        p = problem.p
        w = np.ones(p) if self.weight is None else np.array(self.weight)
        if w.size != p:
            raise DimensionError(f"weight: expected p = {p} entries, got {w.size}")
        sw = np.sqrt(self.lam) * w
        A = np.vstack([problem.R[:p, :p], np.diag(sw)])
        b = np.concatenate([problem.R[:p, p], sw * prior_eta(self.prior, problem)])
        return A, b

    def _ls(self) -> LS:
        return LS(f_max=self.f_max, f_norm_max=self.f_norm_max, f_norm=self.f_norm,
                  solver=self.solver)

    def pose(self, problem: IdentityProblem, backend: str) -> Posed | Solution:
        """numpy: the stacked system as a dense least squares (``lam = 0``: the LS problem on
        R with its family, as :class:`LS`); cvxpy: :meth:`pose_conic`."""
        if backend == "cvxpy":
            return self.pose_conic(problem)
        p = problem.p
        if self.lam == 0.0:
            return DenseLeastSquares(problem, problem.R[:p, :p], problem.R[:p, p],
                                     problem.family_dim)
        A, b = self._stack(problem)
        return DenseLeastSquares(problem, A, b, 0, label="the stacked ridge matrix",
                                 hint=" (zero weights on unidentifiable directions?)")

    def pose_conic(self, problem: IdentityProblem) -> Conic | Solution:
        """The QR factor of the stacked system (p rows: the compiled problem of ``ls``) with
        the gain bounds; ``lam = 0`` is :meth:`LS.pose_conic`."""
        if self.lam == 0.0:
            return self._ls().pose_conic(problem)
        bounds = self._bound_structure(problem)
        A, b = self._stack(problem)
        p = problem.p
        R = np.asarray(np.linalg.qr(np.column_stack([A, b]), mode="r"))  # 2p rows -> p
        A, b = R[:p, :p], R[:p, p]
        split = lsq_split(A, b, 0, problem.n)  # the rank test; the reference of the bounds
        if split.eta is None:
            return Solution(None, Status.DEGENERATE, split.message)
        E = np.diag(split.scale)
        structure = cvxpy_.Structure(A.shape[0], problem.p, problem.n, problem.m, **bounds)
        values = {"A": A * split.scale, "b": b, **self._bound_values(problem, E)}
        return Conic(problem, structure, values, E, 0.0, self.solver,
                     split.eta if bounds else None)

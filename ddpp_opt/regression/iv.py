"""Instrumental variables for the identity (1.15) under measurement noise (3.1)-(3.6).

With noisy states the residual of (1.15) at sample k is ``-(dX eta)(k)``, a combination of
``eps(k)`` and ``eps(k+1)`` only (the inputs are exact), so LS is biased by the correlation of
the regressors with their own noise. Any signal ``z(k)`` uncorrelated with the noise but
correlated with the regressors is an instrument: ``sum_k z(k) (X eta - U)_k -> 0`` for the true
eta. The excitation v of (1.2) is such a signal: it is chosen by the experimenter, independent
of the noise, and it drives both ``x(k+1)`` and ``u(k)``. The formulation stacks
``z(k) = [v(k); ...; v(k-L+1)]`` and, by default (``instruments="v+x"``), the lagged
measurements ``x0(k-M), u(k-M), ..., x0(k-M-L+1), u(k-M-L+1)``, which are uncorrelated with
``eps(k)`` and ``eps(k+1)`` for white noise and predict ``x(k)`` well, and solves the two-stage
least-squares problem

.. math::

    \\min_\\eta \\| P_Z (X \\eta - U) \\|_2, \\qquad P_Z = Z (Z^T Z)^{-1} Z^T,
    \\qquad Z = I_n \\otimes [z(k)^T]_k,

i.e. ``Z^T X eta = Z^T U`` in the least-squares sense weighted by ``(Z^T Z)^-1``. Lagged states
alone are not enough under feedback: their projection of ``u(k)`` is ``F0 x(k)``, collinear
with ``x(k)``, and ``T B = B_d`` is not identified.

v is taken from the window when the trajectory records it (``IdentityProblem.V0``); otherwise it
is reconstructed as the residual of ``u(k) = F0 x0(k) + v(k)`` (1.2), with the constant initial
gain F0 fitted by least squares over the window. When u was computed from the measured states
(as in the experiments) that fit is consistent, v being uncorrelated with ``x0(k)``: the
reconstruction error is O(N^-1/2) (10 % of v for Table 3.1, N = 400) and correlates with the
noise only through it, which biases the estimate by O(1/N) only. With a prefilter of order M
(3.13) the instruments are filtered likewise, and the state lags start at M so that they do not
overlap the filtered noise.

Noiseless data give the exact eta; under white measurement noise the estimate is consistent
(its error shrinks like ``N^-1/2``), unlike LS and TLS.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np

from ..errors import InvalidParameterError
from ..identity import IdentityProblem
from ..prefilter import apply_prefilter
from ..result import Status
from ..validate import as_int, check_choice
from .base import Formulation, Solution
from .kinds import DenseLeastSquares, Posed
from .registry import Kind, register_formulation

__all__ = ["IV", "excitation"]


def excitation(problem: IdentityProblem) -> np.ndarray:
    """The excitation window v (m x N, unfiltered): ``problem.V0`` or its reconstruction
    ``v = U0 - F0 X0 P2`` with ``F0 = U0 (X0 P2)^+`` (1.2), see the module docstring."""
    if problem.V0 is not None:
        return np.asarray(problem.V0, float)
    if problem.raw is None:
        raise InvalidParameterError(
            "problem: iv needs the unfiltered window (build it with IdentityProblem.from_window)")
    X0, U0 = problem.raw
    F0 = np.linalg.lstsq(X0[:, :-1].T, U0.T, rcond=None)[0].T
    return U0 - F0 @ X0[:, :-1]


def _lagged(S: np.ndarray, lags: range, start: int) -> np.ndarray:
    """Rows ``S(k - j)`` for j in ``lags``, for the columns ``k = start ... end``."""
    N = S.shape[1]
    return np.vstack([S[:, start - j: N - j] for j in lags])


@register_formulation
@dataclass(frozen=True)
class IV(Formulation):
    """Instrumental variables (two-stage least squares) with the excitation as instrument.

    Parameters
    ----------
    instruments : {"v+x", "v"}
        ``"v+x"`` (default): ``z(k) = [v(k); x0(k-M); u(k-M)]`` and L - 1 further lags of
        each; ``"v"``: the excitation and its lags only (valid for coloured noise too, but
        weaker: Table 3.1 medians dA1 0.14-0.5 against 0.06).
    lags : int, optional
        Number of lags L of each signal (default 1 for ``"v+x"`` and ``n + m + 1`` for
        ``"v"``, the fewest that identify all unknowns; more lags add finite-sample bias).
        The first ``L - 1`` (plus ``M`` with ``"v+x"``) samples of the window serve only as
        instruments.
    """

    name: ClassVar[str] = "iv"
    poses: ClassVar[Mapping[str, Kind]] = {"numpy": Kind.DENSE_LEAST_SQUARES}

    instruments: str = "v+x"
    lags: int | None = None

    def __post_init__(self) -> None:
        check_choice("instruments", self.instruments, ("v", "v+x"))
        if self.lags is not None:
            object.__setattr__(self, "lags", as_int("lags", self.lags, lo=1))

    def pose(self, problem: IdentityProblem, backend: str) -> DenseLeastSquares | Solution:
        """The projected system ``(I kron Q)^T X eta = (I kron Q)^T U`` (Q from the QR of the
        instruments) as a dense least squares, or a Solution when the window is too short."""
        n, m, p, d = problem.n, problem.m, problem.p, problem.family_dim
        M = problem.prefilter or 1
        L = self.lags or (1 if self.instruments == "v+x" else n + m + 1)
        V = excitation(problem)
        if M > 1:
            V = apply_prefilter(V, M)
        # x0(k - M) ... x0(k - M - L + 1) are clear of the (filtered) noise of sample k
        start = L - 1 + (M if self.instruments == "v+x" else 0)
        N = problem.N
        if N - start < n + m:
            return Solution(None, Status.DEGENERATE,
                            f"iv: the window has N = {N} samples, too few for {L} lags")
        rows = [_lagged(V, range(L), start)]
        if self.instruments == "v+x":
            rows.append(_lagged(np.vstack([problem.Y0, problem.U0]), range(M, M + L), start))
        Zk = np.vstack(rows).T  # (N - start) x q
        Q = np.linalg.qr(Zk)[0]
        X, U = problem.XU
        keep = np.concatenate([np.arange(i * N + start, (i + 1) * N) for i in range(n)])
        X, U = X[keep], U[keep]
        K = N - start
        XP = np.vstack([Q.T @ X[i * K:(i + 1) * K] for i in range(n)])  # (I kron Q)^T X
        UP = np.concatenate([Q.T @ U[i * K:(i + 1) * K] for i in range(n)])
        if XP.shape[0] < p:
            return Solution(None, Status.DEGENERATE,
                            f"iv: {XP.shape[0]} instrument equations for {p} unknowns; "
                            "raise lags")
        return DenseLeastSquares(problem, XP, UP, d, label="iv: Z^T X",
                                 hint="; the instruments do not excite every unknown",
                                 context={"instruments": Zk.shape[1], "lags": L})

    def finish(self, problem: IdentityProblem, posed: Posed, sol: Solution) -> Solution:
        """The solution with ``info["instruments"]`` and ``info["lags"]`` when solved."""
        return replace(sol, info=dict(posed.context)) if sol.status.ok else sol

"""Per-sample solvers of the identity (1.15) and the recovery (1.19) of the online estimator.

:class:`SquareSolver` is Algorithm 1's ``eta = X^-1 U`` (4.2) by LU; :class:`LSSolver` the
least-squares solution from the R factor of ``[X U]``; :class:`TLSSolver` the total least
squares solution (3.7)-(3.8) by inverse iteration on that factor, warm-started from the previous
sample (its state). Each returns ``(verdict, rcond, eta)``: the verdict is ``""`` or the kind of
hold (``singular``: a reciprocal condition estimate below ``p eps``, the floating-point reading
of ``rank(X) == n N`` in Algorithm 1; ``ill_conditioned``: ``cond > cond_max``). LAPACK is
called directly; the condition number is LAPACK's 1-norm estimate (``dgecon`` / ``dtrcon``),
judged by the solver's :class:`~ddpp_opt.online.safeguards.ConditionGuard`.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import lapack

from ..target import Layout
from .safeguards import ConditionGuard

__all__ = ["LSSolver", "Recovery", "SquareSolver", "TLSSolver"]

_EPS = np.finfo(float).eps
_TLS_WARM_ITERATIONS = 3  # bound on the TLS inverse iterations per sample from a warm start

Solution = tuple[str, float, "np.ndarray | None"]


class _Solver:
    """What the solvers share: p unknowns and the hold verdict of a
    :class:`~ddpp_opt.online.safeguards.ConditionGuard` (stateless unless overridden)."""

    square = False  # whether :meth:`solve` takes the square [X U] (else its R factor)

    def __init__(self, p: int, cond_max: float) -> None:
        self.p = p
        self.guard = ConditionGuard(p, cond_max)
        self.verdict = self.guard.verdict

    def reset(self) -> None:
        """Forget any warm start."""


class SquareSolver(_Solver):
    """(4.2) ``eta = X^-1 U`` for the square ``[X U]`` by LU, with the condition estimate."""

    square = True

    def solve(self, XU: np.ndarray) -> Solution:
        """``(verdict, rcond, eta)``; eta None when held."""
        p = self.p
        X = XU[:, :p]
        lu, piv, info = lapack.dgetrf(X)
        rcond = lapack.dgecon(lu, lapack.dlange("1", X), norm="1")[0] if info == 0 else 0.0
        verdict = self.verdict(rcond)
        if verdict:
            return verdict, rcond, None
        return "", rcond, lapack.dgetrs(lu, piv, XU[:, p])[0]


class LSSolver(_Solver):
    """Least squares from the R factor of ``[X U]``: ``eta = R_11^-1 r_12``."""

    def solve(self, R: np.ndarray) -> Solution:
        """``(verdict, rcond, eta)`` for the factor ``R`` (upper triangle of ``dgeqrf``)."""
        p = self.p
        R = R[: p + 1]
        # rows signed so that the diagonal is >= 0: the same R^T R and solutions (bit for bit),
        # and dtrcon's estimate (which depends on the signs) that of the unique such factor,
        # the one the generated C step computes (docs/codegen.md)
        R = R * np.where(np.diag(R) < 0, -1.0, 1.0)[:, None]
        rcond = lapack.dtrcon(R[:p, :p], norm="1")[0]
        verdict = self.verdict(rcond)
        if verdict:
            return verdict, rcond, None
        eta = lapack.dtrtrs(R[:p, :p], R[:p, p])[0]
        if self.tls and R.shape[0] > p:  # (p rows: [X U] is p x (p+1), TLS = LS)
            eta = self.refine(R, eta)
        return "", rcond, eta

    tls = False  # whether :meth:`refine` turns the LS solution into the TLS one

    def refine(self, R: np.ndarray, eta_ls: np.ndarray) -> np.ndarray:
        """The least-squares solution itself."""
        return eta_ls


class TLSSolver(LSSolver):
    """TLS (3.7)-(3.8): the smallest right singular vector ``[eta; -1]`` of ``[X U]`` (of its
    R factor) by inverse iteration ``w <- (R^T R)^-1 w`` to convergence, warm-started from the
    previous sample's vector (typically two iterations; from the LS solution at a cold start).

    The error shrinks by ``(s_{p+1} / s_p)^2`` per iteration; when that ratio is close to 1
    (barely identifiable data) a warm start stops after three iterations and the next samples
    continue (tracking). NaN when the TLS solution does not exist (``V22 ~ 0``).
    """

    tls = True

    def __init__(self, p: int, cond_max: float) -> None:
        super().__init__(p, cond_max)
        self.reset()

    def reset(self) -> None:
        """Forget the warm start."""
        self.w: np.ndarray | None = None

    def refine(self, R: np.ndarray, eta_ls: np.ndarray) -> np.ndarray:
        """The TLS solution, from the LS one at a cold start."""
        p = self.p
        cold = self.w is None
        w = np.append(eta_ls, -1.0) if self.w is None else self.w
        w = w / math.sqrt(float(w @ w))
        for _ in range(50 if cold else _TLS_WARM_ITERATIONS):
            y = lapack.dtrtrs(R, lapack.dtrtrs(R, w, trans=1)[0])[0]
            nrm = math.sqrt(float(y @ y))
            if not 0.0 < nrm < math.inf:  # exact data: R singular, LS is exact
                self.w = None
                return eta_ls
            y /= nrm if y[p] * w[p] >= 0 else -nrm
            converged = float(w @ y) > 1.0 - 1e-15
            w = y
            if converged:
                break
        if abs(w[p]) < 1e3 * _EPS:
            self.w = None
            return np.full(p, np.nan)
        self.w = w
        return w[:p] / -w[p]


class Recovery:
    """(1.19): ``A = T^-1 (A_d T - B_d F)``, ``B = T^-1 B_d``, with T and F split from eta by
    the target's :class:`~ddpp_opt.target.Layout`; ``singular_T`` when T is singular or its
    1-norm condition exceeds ``t_cond_max``."""

    def __init__(self, layout: Layout, Ad: np.ndarray, Bd: np.ndarray, t_cond_max: float) -> None:
        self.layout, self.t_cond_max = layout, t_cond_max
        self._Ad, self._Bd = np.array(Ad), np.array(Bd)
        # the layout's slices and shapes, read once (Layout.split per sample costs ~1 us)
        self._T, self._F = layout.T, layout.F
        self._Tshape, self._Fshape = (layout.n, layout.n), (layout.m, layout.n)

    def recover(self, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``(F, A, B)``, or None for a singular T."""
        T, F = eta[self._T].reshape(self._Tshape), eta[self._F].reshape(self._Fshape)
        lu, piv, info = lapack.dgetrf(T)
        if info != 0:
            return None
        Ti = lapack.dgetri(lu, piv)[0]  # n x n inverse (no multi-RHS triangular solve)
        if not lapack.dlange("1", T) * lapack.dlange("1", Ti) <= self.t_cond_max:  # cond_1(T)
            return None
        B = Ti @ self._Bd
        return F, Ti @ (self._Ad @ T) - B @ F, B

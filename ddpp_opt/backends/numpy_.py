"""Dense numpy helpers shared by the formulations and the CVXPY backend.

All of them work on the compressed R factor of ``[X U]`` (:attr:`IdentityProblem.R`), so their
cost depends on the number of unknowns p, not on the window length.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..identity import IdentityProblem, best_member, coupling_bases
from ..target import Target

__all__ = ["LSSplit", "equilibrate", "ls_split", "model_identity", "rank_message",
           "two_step_model"]


@dataclass(frozen=True)
class LSSplit:
    """Least squares (1.15) on the column-equilibrated R factor, split along the family.

    With ``D = diag(scale)`` (unit-norm columns of ``R11 D``) and the SVD
    ``R11 D = Us diag(s) Vt``, the first ``r = p - d`` right singular vectors span the
    complement of the exact-solution family (dimension d, :attr:`IdentityProblem.family_dim`)
    and the last d span the family.

    Attributes
    ----------
    scale : ndarray, shape (p,)
    Us, s, Vt : ndarray
        SVD of ``R11 D``.
    r : int
        ``p - d``.
    eta0 : ndarray or None
        The truncated (rank r) LS solution; None when ``R11`` has rank < r (``message`` says
        why).
    eta : ndarray or None
        ``eta0`` moved along the family to the member with the best-conditioned T
        (:func:`~ddpp_opt.identity.best_member`); equals ``eta0`` when d = 0.
    message : str
    """

    scale: np.ndarray
    Us: np.ndarray
    s: np.ndarray
    Vt: np.ndarray
    r: int
    eta0: np.ndarray | None
    eta: np.ndarray | None
    message: str

    @property
    def complement(self) -> np.ndarray:
        """p x r map from complement coordinates to eta (``D V_r``)."""
        return self.scale[:, None] * self.Vt[: self.r].T


def equilibrate(M: np.ndarray) -> np.ndarray:
    """Column scaling ``scale`` such that ``M * scale`` has unit-norm (or zero) columns."""
    norms = np.linalg.norm(M, axis=0)
    return 1.0 / np.where(norms > 0, norms, 1.0)


def rank_message(s: np.ndarray, r: int) -> str | None:
    """None if the singular values ``s`` (descending) of a p x p matrix show rank >= r, else
    the message of ``Status.DEGENERATE``."""
    if s[r - 1] <= np.finfo(float).eps * s[0] * s.size:
        return f"the regression matrix has rank < {r} (cond {s[0] / s[r - 1]:.3g})"
    return None


def ls_split(problem: IdentityProblem, pick_member: bool = True) -> LSSplit:
    """Least squares on the R factor (1.15), with the rank test and the family split.

    Parameters
    ----------
    problem : IdentityProblem
    pick_member : bool
        Run :func:`~ddpp_opt.identity.best_member` (only matters when d > 0).
    """
    p = problem.p
    R11, c = problem.R[:p, :p], problem.R[:p, p]
    scale = equilibrate(R11)
    Us, s, Vt = np.linalg.svd(R11 * scale)
    r = p - problem.family_dim
    message = rank_message(s, r)
    if message:
        return LSSplit(scale, Us, s, Vt, r, None, None, message)
    eta0 = scale * (Vt[:r].T @ ((Us[:, :r].T @ c) / s[:r]))
    eta = best_member(eta0, scale[:, None] * Vt[r:].T, problem.n) if pick_member else eta0
    return LSSplit(scale, Us, s, Vt, r, eta0, eta, "solved")


def model_identity(A: np.ndarray, B: np.ndarray, target: Target,
                   F: np.ndarray | None = None) -> np.ndarray:
    """The unknowns eta (1.16) of the identity for a known model (A, B).

    Solves the model-based identity ``T A - A_d T + B_d F~ = 0``, ``T B = B_d W`` (the identity
    (1.8) with the model in place of the data: ``T (A + B F) T^-1 = A_d``) in the
    least-squares sense, with the input-coupling unknowns ``W = I + L Z S^T`` when the target
    has them (see :mod:`ddpp_opt.identity`). With ``F`` given (an initial gain such as (3.35))
    it is kept: ``F~ = W F`` is substituted and only T (and Z) are solved for. When the
    solutions form a family (d > 0), the member with the best-conditioned T is returned (as LS
    does for the data).

    Returns
    -------
    ndarray, shape (p,)
        Row-major T, then F~, then Z: the layout of :attr:`IdentityProblem.p` unknowns.
    """
    n, m = B.shape
    Ad, Bd = target.Ad, target.Bd
    L, S = coupling_bases(target)
    eye = np.eye(n)
    TB = np.hstack([np.kron(eye, B.T), -np.kron(Bd @ L, S)])  # vec(T B - B_d L Z S^T)
    TA = np.kron(eye, A.T) - np.kron(Ad, eye)  # vec(T A - A_d T)
    if F is None:  # unknowns (T, F~, Z)
        nz = TB.shape[1] - n * n
        M = np.vstack([np.hstack([TB[:, : n * n], np.zeros((n * m, m * n)), TB[:, n * n:]]),
                       np.hstack([TA, np.kron(Bd, eye), np.zeros((n * n, nz))])])
        b = np.concatenate([Bd.ravel(), np.zeros(n * n)])
    else:  # unknowns (T, Z) with F~ = W F = F + L Z S^T F substituted
        F = np.asarray(F, float)
        M = np.vstack([TB, np.hstack([TA, np.kron(Bd @ L, (S.T @ F).T)])])
        b = np.concatenate([Bd.ravel(), -(Bd @ F).ravel()])
    sol = np.linalg.lstsq(M, b, rcond=None)[0]
    _, sv, Vt = np.linalg.svd(M)
    null = Vt[np.sum(sv > 1e-9 * sv[0]):].T
    sol = best_member(sol, null, n)
    if F is None:
        return sol
    lay = target.layout
    T, z = sol[: n * n], sol[n * n:].reshape(lay.d_rows, lay.d_cols)
    return lay.pack(T, F + L @ z @ S.T @ F, z)


def two_step_model(problem: IdentityProblem) -> tuple[np.ndarray, np.ndarray]:
    """``[A B] = X0 P1 [X0 P2; U0]^+``: the model (1.1) fitted to the window by least squares."""
    W = np.vstack([problem.Y0, problem.U0])
    AB = np.linalg.lstsq(W.T, problem.Y1.T, rcond=None)[0].T
    return AB[:, : problem.n], AB[:, problem.n:]


def ls_fast(problem: IdentityProblem) -> tuple[np.ndarray | None, str]:
    """Least squares through a triangular solve on R (O(p^2) after R), for the structured
    backends; falls back to :func:`ls_split` (SVD) when the solution family is not trivial or
    ``R[:p, :p]`` is ill-conditioned. Returns ``(eta, message)``."""
    from ..identity import solve_triangular_ls

    if problem.family_dim == 0:
        eta = solve_triangular_ls(problem.R, problem.p, r11_rcond=problem.r11_rcond)
        if eta is not None:
            return eta, "solved (triangular solve on R)"
    split = ls_split(problem)
    return split.eta, split.message


SVD_MAX = 160
"""Up to this size of R the structured TLS takes a full SVD (measured faster than inverse
iteration's Python loop on this project's machine: 0.1 ms against 2 ms at 25, break-even near
175)."""


def tls_subspace_fast(problem: IdentityProblem) -> np.ndarray:
    """The d + 1 right singular vectors of R for its smallest singular values (d the family
    dimension): the TLS subspace of (3.8). A full SVD for R up to ``SVD_MAX`` rows, above that
    inverse iteration (:func:`~ddpp_opt.identity.smallest_right_singular`) with the full SVD
    as fallback (SciPy's LAPACK, like the rest of the structured path)."""
    from scipy.linalg import svd

    from ..identity import smallest_right_singular

    k = problem.family_dim + 1
    R = problem.R
    W = smallest_right_singular(R, k) if R.shape[0] > SVD_MAX else None
    if W is None:
        W = svd(R)[2][-k:].T
    return W

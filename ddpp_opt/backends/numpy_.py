"""The numpy backend: the registered numpy solvers and the dense helpers they share.

Solvers (:mod:`ddpp_opt.regression.registry`) for the kinds least squares (option
``factorization``), dense least squares, TLS subspace (option ``factorization``) and model
fit. They work on an R factor of ``[X U]`` (:meth:`IdentityProblem.r_factor`), so their cost
depends on the number of unknowns p, not on the window length.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..identity import IdentityProblem, best_member, coupling_bases
from ..regression.base import Solution
from ..regression.kinds import DenseLeastSquares, LeastSquares, ModelFit, TLSSubspace
from ..regression.registry import Kind, register_solver
from ..result import Status
from ..target import Target

__all__ = ["FACTORIZATIONS", "LSSplit", "RANK_RTOL", "V22_TOL", "check_factorization",
           "equilibrate", "ls_fast", "ls_split", "lsq_split", "model_identity", "rank_message",
           "smallest_right_singular", "solve_triangular_ls", "tls_from_subspace",
           "tls_subspace_fast", "two_step_model"]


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


RANK_RTOL = float(np.finfo(float).eps)
"""The one rank test of the least-squares solvers: a p-column matrix has rank < r when its
r-th singular value is at most ``RANK_RTOL * p * sigma_1`` (:func:`rank_message`)."""


def rank_message(s: np.ndarray, r: int) -> str | None:
    """None if the singular values ``s`` (descending) of a matrix with ``s.size`` columns show
    rank >= r (:data:`RANK_RTOL`), else the message of ``Status.DEGENERATE``."""
    if s[r - 1] <= RANK_RTOL * s[0] * s.size:
        return f"the regression matrix has rank < {r} (cond {s[0] / s[r - 1]:.3g})"
    return None


def lsq_split(M: np.ndarray, b: np.ndarray, d: int, n: int, pick_member: bool = True
              ) -> LSSplit:
    """Column-equilibrated least squares ``min ||M eta - b||`` split along a family of
    dimension ``d`` (the weakest singular directions), with the rank test :func:`rank_message`.

    Parameters
    ----------
    M : ndarray, shape (k, p), k >= p
    b : ndarray, shape (k,)
    d : int
        Family dimension.
    n : int
        Number of states (T is the leading n x n block of eta, for the member choice).
    pick_member : bool
        Run :func:`~ddpp_opt.identity.best_member` (only matters when d > 0).
    """
    p = M.shape[1]
    scale = equilibrate(M)
    Us, s, Vt = np.linalg.svd(M * scale, full_matrices=M.shape[0] == p)
    r = p - d
    message = rank_message(s, r)
    if message:
        return LSSplit(scale, Us, s, Vt, r, None, None, message)
    eta0 = scale * (Vt[:r].T @ ((Us[:, :r].T @ b) / s[:r]))
    eta = best_member(eta0, scale[:, None] * Vt[r:].T, n) if pick_member else eta0
    return LSSplit(scale, Us, s, Vt, r, eta0, eta, "solved")


def ls_split(problem: IdentityProblem, pick_member: bool = True,
             R: np.ndarray | None = None) -> LSSplit:
    """Least squares on the R factor (1.15), with the rank test and the family split.

    Parameters
    ----------
    problem : IdentityProblem
    pick_member : bool
        Run :func:`~ddpp_opt.identity.best_member` (only matters when d > 0).
    R : ndarray, optional
        The R factor to use (default :attr:`IdentityProblem.R`).
    """
    p = problem.p
    R = problem.R if R is None else R
    return lsq_split(R[:p, :p], R[:p, p], problem.family_dim, problem.n, pick_member)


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


def solve_triangular_ls(R: np.ndarray, p: int, rcond_min: float = 1e-13,
                        r11_rcond: tuple[np.ndarray, float] | None = None) -> np.ndarray | None:
    """LS solution ``R[:p, :p]^-1 R[:p, p]`` from the R factor, or None when ``R[:p, :p]`` is
    too ill-conditioned (LAPACK ``dtrcon`` estimate below ``rcond_min``) for a triangular solve.
    O(p^2); the structured backends use it instead of an SVD. ``r11_rcond``:
    :meth:`IdentityProblem.r11_rcond_of` this R, if known."""
    from scipy.linalg import lapack

    if r11_rcond is None:
        R11 = np.asfortranarray(R[:p, :p])
        rcond, info = lapack.dtrcon(R11, norm="1", uplo="U", diag="N")
    else:
        (R11, rcond), info = r11_rcond, 0
    if info != 0 or not rcond >= rcond_min:
        return None
    eta, info = lapack.dtrtrs(R11, R[:p, p], lower=0)
    return eta if info == 0 else None


def smallest_right_singular(R: np.ndarray, k: int = 1, iters: int = 60,
                            tol: float = 1e-13) -> np.ndarray | None:
    """The k right singular vectors of the square triangular R for its smallest singular values.

    Subspace inverse iteration with ``R^T R`` through two triangular solves per step (O(p^2)),
    re-orthonormalised by QR; returns None if it does not converge (the caller falls back to a
    full SVD). Used by the structured TLS (3.7)-(3.8).
    """
    from scipy.linalg import solve_triangular

    q = R.shape[0]
    R = R.copy()
    diag = np.abs(np.diag(R))
    floor = np.finfo(float).eps * max(float(diag.max()), np.finfo(float).tiny)
    R[np.diag_indices(q)] = np.where(diag < floor, np.copysign(floor, np.diag(R) + 0.0),
                                     np.diag(R))  # exact zeros: shift to eps
    V = np.linalg.qr(np.random.default_rng(0).standard_normal((q, k)))[0]
    for _ in range(iters):
        W = solve_triangular(R, solve_triangular(R, V, trans="T"))
        if not np.isfinite(W).all():
            return None
        V_new = np.linalg.qr(W)[0]
        # converged when the subspace no longer moves
        if np.linalg.norm(V_new - V @ (V.T @ V_new)) <= tol * np.sqrt(k):
            return V_new
        V = V_new
    return None


FACTORIZATIONS = ("auto", "dense", "compressed", "normal")
"""The ``factorization`` option of the numpy least-squares and TLS solvers (docs/solvers.md):
how the R factor of ``[X U]`` is computed (:meth:`IdentityProblem.r_factor`). ``"auto"``
(default: the problem's own ``structure``) and ``"dense"`` solve by an SVD of R;
``"compressed"`` (QR after :func:`~ddpp_opt.identity.compress`, never forms X) and ``"normal"``
(Cholesky of the Kronecker Gram identities, squares the condition number) by a triangular solve
(LS) or inverse iteration (TLS, large R), the fast paths of issue 7."""


def check_factorization(value: object) -> str:
    """Validate the ``factorization`` solver option.

    Raises
    ------
    InvalidParameterError
        Not one of :data:`FACTORIZATIONS` (the message lists them).
    """
    from ..validate import check_choice

    return check_choice("factorization", value, FACTORIZATIONS)


def ls_fast(problem: IdentityProblem, factorization: str = "compressed"
            ) -> tuple[np.ndarray | None, str]:
    """Least squares through a triangular solve on the R factor of ``factorization`` (O(p^2)
    after R), for the fast paths; falls back to :func:`ls_split` (SVD) when the solution
    family is not trivial or ``R[:p, :p]`` is ill-conditioned. ``"compressed"`` first tries
    the refined normal equations (:func:`~ddpp_opt.backends.refined.ls_refined`: no QR, the
    same solution) and takes the QR when they do not apply. Returns ``(eta, message)``."""
    if factorization == "compressed":
        from .refined import ls_refined

        refined = ls_refined(problem)
        if refined is not None:
            return refined[0], f"solved (normal equations, {refined[1]} refinement steps)"
    R = problem.r_factor(factorization)
    if problem.family_dim == 0:
        eta = solve_triangular_ls(R, problem.p, r11_rcond=problem.r11_rcond_of(R))
        if eta is not None:
            return eta, "solved (triangular solve on R)"
    split = ls_split(problem, R=R)
    return split.eta, split.message


SVD_MAX = 160
"""Up to this size of R the fast TLS takes a full SVD (measured faster than inverse
iteration's Python loop on this project's machine: 0.1 ms against 2 ms at 25, break-even near
175)."""


def tls_subspace_fast(problem: IdentityProblem, R: np.ndarray | None = None) -> np.ndarray:
    """The d + 1 right singular vectors of R (default :attr:`IdentityProblem.R`) for its
    smallest singular values (d the family dimension): the TLS subspace of (3.8). A full SVD
    for R up to ``SVD_MAX`` rows, above that inverse iteration
    (:func:`smallest_right_singular`) with the full SVD as fallback (SciPy's
    LAPACK, like the rest of the fast path)."""
    from scipy.linalg import svd

    k = problem.family_dim + 1
    R = problem.R if R is None else R
    W = smallest_right_singular(R, k) if R.shape[0] > SVD_MAX else None
    if W is None:
        W = svd(R)[2][-k:].T
    return W


V22_TOL = 1e3 * np.finfo(float).eps
"""``|V22|`` at or below this: no TLS solution (3.7)."""


def tls_from_subspace(W: np.ndarray, problem: IdentityProblem) -> Solution:
    """eta from the d + 1 smallest right singular vectors W ((p + 1) x (d + 1)) of [X U],
    ordered as the SVD returns them (the smallest last).

    (3.7) for d = 0; for d > 0 the member of the family ``{W c : last entry -1}`` with the
    best-conditioned T. ``V22 ~ 0`` gives ``Status.DEGENERATE``.
    """
    import scipy.linalg

    # fix the sign of each vector (its largest entry positive): the family basis below, and so
    # the member best_member finds, then do not depend on how the backend signed them
    W = W * np.sign(W[np.argmax(np.abs(W), axis=0), np.arange(W.shape[1])])
    w = W[-1]
    if np.linalg.norm(w) <= V22_TOL:
        return Solution(None, Status.DEGENERATE,
                        f"TLS solution does not exist: |V22| = {np.linalg.norm(w):.3g} ~ 0 (3.7)")
    eta0 = W[:-1] @ (-w / (w @ w))
    d = W.shape[1] - 1
    basis = W[:-1] @ scipy.linalg.null_space(w[None, :]) if d else np.zeros((problem.p, 0))
    return Solution(best_member(eta0, basis, problem.n))


# ------------------------------------------------------------------ the registered solvers

FACTORIZATION = {"factorization": check_factorization}


@register_solver(Kind.LEAST_SQUARES, "numpy", options=FACTORIZATION)
def solve_least_squares(posed: LeastSquares, options: Mapping[str, Any]) -> Solution:
    """The identity's least squares: SVD of R (``factorization`` "dense", and "auto" for
    problems whose structure resolves to dense) or :func:`ls_fast` ("compressed", "normal",
    and "auto" for large windows, whose structure resolves to compressed)."""
    problem, factorization = posed.problem, options.get("factorization", "auto")
    if factorization == "auto" and problem.resolved() == "compressed":
        factorization = "compressed"  # a large window: the fast path, the same solution
    if factorization in ("compressed", "normal"):
        eta, message = ls_fast(problem, factorization)
        return Solution(eta, Status.OPTIMAL if eta is not None else Status.DEGENERATE, message)
    R = problem.R if factorization == "auto" else problem.r_factor(factorization)
    split = ls_split(problem, R=R)
    if split.eta is None:
        return Solution(None, Status.DEGENERATE, split.message)
    return Solution(split.eta)


@register_solver(Kind.DENSE_LEAST_SQUARES, "numpy")
def solve_dense_least_squares(posed: DenseLeastSquares, options: Mapping[str, Any]
                              ) -> Solution:
    """Column-equilibrated SVD least squares on an explicit matrix (:func:`lsq_split`)."""
    split = lsq_split(posed.M, posed.b, posed.family_dim, posed.problem.n)
    if split.eta is None:
        message = split.message.replace("the regression matrix", posed.label, 1) + posed.hint
        return Solution(None, Status.DEGENERATE, message)
    return Solution(split.eta)


@register_solver(Kind.TLS_SUBSPACE, "numpy", options=FACTORIZATION)
def solve_tls_subspace(posed: TLSSubspace, options: Mapping[str, Any]) -> Solution:
    """TLS (3.7)-(3.8) from the SVD of R (``factorization`` "auto", "dense"; R shares its
    right singular vectors with ``[X U]``) or the fast subspace of :func:`tls_subspace_fast`
    ("compressed", "normal")."""
    problem, factorization = posed.problem, options.get("factorization", "auto")
    if factorization == "auto" and problem.resolved() == "compressed":
        factorization = "compressed"  # a large window: the fast path, the same solution
    if factorization in ("compressed", "normal"):
        W = tls_subspace_fast(problem, problem.r_factor(factorization))
    else:
        R = problem.R if factorization == "auto" else problem.r_factor(factorization)
        W = np.linalg.svd(R)[2][-(problem.family_dim + 1):].T
    return tls_from_subspace(W, problem)


@register_solver(Kind.MODEL_FIT, "numpy")
def solve_model_fit(posed: ModelFit, options: Mapping[str, Any]) -> Solution:
    """``[A B]`` by least squares (:func:`two_step_model`)."""
    A, B = two_step_model(posed.problem)
    return Solution(None, A=A, B=B)

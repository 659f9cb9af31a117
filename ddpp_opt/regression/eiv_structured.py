"""The EIV problem of :mod:`ddpp_opt.regression.eiv` by variable projection, O(N n^3) per step.

For a fixed model ``Theta = [A B c]`` the constraints of the maximum-likelihood problem
(3.1)-(3.6), (3.14) are linear in the corrections. In the units of :mod:`~.eiv` (the state
noise ``z(k) = diag(sigma)^-1 eps(k)``, the equation error ``w(k)`` of the exact rows, every
plant equation divided by ``d_i = sigma_i``, resp. ``gamma`` for an exact channel) they read

.. math::

    \\hat e(k) + \\hat A z(k) - S z(k + 1) - \\Gamma w(k) = 0, \\quad k = 0, \\dots, N - 1,

with ``e(k) = x0(k+1) - A x0(k) - B u(k) - c`` the equation error of the measured data,
``hat e = D^-1 e``, ``hat A = D^-1 A diag(sigma)``, ``S = diag(sigma_i > 0)`` and
``Gamma = I - S``. The minimum of ``||z||^2 + ||w||^2`` subject to them is
``f(Theta) = hat e^T Q^-1 hat e`` with the block-tridiagonal, block-Toeplitz

.. math::

    Q = \\mathrm{tridiag}(-\\hat A S,\\; I + \\hat A \\hat A^T,\\; -S \\hat A^T)
    \\quad (N \\text{ blocks of } n \\times n),

positive definite for every A (the blocks ``[-S, -Gamma]`` of z(k + 1), w(k) have full row
rank). Its banded Cholesky factor (LAPACK ``dpbtrf``, bandwidth 2n - 1) gives f and
``y = Q^-1 hat e`` in O(N n^3); the corrections are ``z(k) = S y(k-1) - hat A^T y(k)``,
``w(k) = Gamma y(k)``, the estimated noise ``E = diag(sigma) z`` and the corrected states
``xhat = X0 - E``. The gradient is exact and cheap (derived from ``df = 2 y^T d hat e -
y^T dQ y``):

.. math::

    -\\tfrac12 \\nabla_\\Theta f = \\sum_k D^{-1} y(k)\\, \\varphi(k)^T, \\quad
    \\varphi(k) = (\\hat x(k), u(k), 1),

which is ``G^T y`` for the Gauss-Newton Jacobian ``Q^{-1/2} G``, ``G(k) = D^-1
(varphi(k)^T kron I_n)``: the Jacobian of the constraints linearized at the current
corrections (the standard variable-projection approximation: the derivative of ``Q^{-1/2}``
is dropped, its contribution to the gradient is not). Levenberg-Marquardt on
``G^T Q^-1 G`` then converges to a stationary point of f, i.e. to the optimum of the IPOPT
backend, which solves the same problem in ``(A, B, Z, W)``.

The iteration needs a reasonable start, as variable projection does in general: at
``A = B = 0`` the corrected states of the noisy channels are 0 and the Gauss-Newton matrix is
singular, and from there the iterates run along the degenerate direction towards the trivial
fit ``E = X0`` (status ``MAX_ITER`` or ``SOLVER_ERROR``, where IPOPT in the full space
converges). The starts of :class:`~ddpp_opt.regression.eiv.EIV` (LS or TLS on the
prefiltered window) and the previous window's estimate converge in 3-7 iterations.

The Gauss-Newton matrix needs ``Q^{-1/2} G`` for ``n (n + m [+1])`` columns, 10-20 times the
cost of f; it is kept from one iteration to the next while the steps shrink by at least
``REUSE`` per iteration (a chord step: the gradient, the objective, hence the optimum and the
stopping test are always exact) and recomputed otherwise or after a rejected step.
"""

from __future__ import annotations

import contextlib
import operator
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import lapack

from ..errors import DimensionError, InaccurateSolutionWarning, InvalidParameterError
from ..result import Status
from .base import Solution
from .kinds import EIVFit
from .registry import Kind, register_solver

__all__ = ["CHUNK", "REUSE", "eiv_vp_fit", "initial_terms", "projected_cost", "single_blas_thread",
           "solve_eiv_structured"]

REUSE = 0.1
"""The Gauss-Newton matrix is reused while each step is below ``REUSE`` times the last one."""
CHUNK = 2048
"""Samples per block of the Gauss-Newton whitening (:meth:`_Data.gauss_newton`)."""


@dataclass
class _Point:
    """Theta with the Cholesky factor of Q and the whitened residual ``L^-1 hat e``."""

    Theta: np.ndarray
    chol: np.ndarray
    w: np.ndarray
    f: float
    buf: int = 0


def _scales(noise_std: np.ndarray, exact_tol: float) -> tuple[np.ndarray, np.ndarray]:
    """``d`` (sigma_i, resp. gamma for an exact channel) and ``sigma`` as float arrays."""
    sigma = np.asarray(noise_std, float)
    if sigma.ndim != 1 or (sigma < 0).any() or not (sigma > 0).any():
        raise InvalidParameterError(
            f"noise_std: expected standard deviations >= 0, not all zero, got {sigma.tolist()}")
    gamma = exact_tol * sigma[sigma > 0].min()
    return np.where(sigma > 0, sigma, gamma), sigma


def _band(Ah: np.ndarray, s: np.ndarray, N: int, out: np.ndarray | None = None
          ) -> np.ndarray:
    """Lower band storage (LAPACK, Fortran order) of Q for N blocks: ``(2n) x (n N)``.

    ``out`` (shape ``(N, n, 2n)``, C order) is filled and returned as that view.
    """
    n = Ah.shape[0]
    diag = np.eye(n) + Ah @ Ah.T
    low = -Ah * s  # block (k + 1, k): -hat A S
    pat = np.zeros((n, 2 * n))  # pat[b, i] = Q[k n + b + i, k n + b]
    for b in range(n):
        pat[b, : n - b] = diag[b:, b]
        pat[b, n - b: 2 * n - b] = low[:, b]
    ab = np.empty((N, n, 2 * n)) if out is None else out
    ab[:] = pat
    ab[-1] *= np.arange(2 * n) < n - np.arange(n)[:, None]  # no block below the last one
    return ab.reshape(N * n, 2 * n).T  # Fortran order, no copy


def _cholesky(Ah: np.ndarray, s: np.ndarray, N: int, out: np.ndarray | None = None
              ) -> np.ndarray:
    """The banded Cholesky factor of Q (in ``out`` when given, see :func:`_band`)."""
    c, info = lapack.dpbtrf(_band(Ah, s, N, out), lower=1, overwrite_ab=1)
    if info != 0:  # Q is positive definite in exact arithmetic
        raise np.linalg.LinAlgError(f"eiv: Q is not numerically positive definite ({info})")
    return c


def _tri(chol: np.ndarray, b: np.ndarray, trans: str = "N") -> np.ndarray:
    """``L^-1 b`` (trans "N") or ``L^-T b`` (trans "T")."""
    x, info = lapack.dtbtrs(chol, b, uplo="L", trans=trans, overwrite_b=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"eiv: singular Cholesky factor of Q ({info})")
    return x


def _terms(N: int, offset: int, steps: Sequence[int] = ()) -> np.ndarray:
    """The rows ``[1; k / N]`` (k = 0 ... N-1) of the offset's terms, the first ``offset``,
    then a step ``[k >= kb]`` per sample of ``steps`` (:func:`ddpp_opt.terms.term_rows`)."""
    from ..terms import term_rows

    return term_rows(N, offset, steps)


def step_samples(steps: Sequence[int], N: int, offset: bool | int) -> tuple[int, tuple[int, ...]]:
    """``(level, steps)`` of the EIV fits: the offset level (at least 1 with steps: a step of
    the constant comes with the constant, as in
    :meth:`~ddpp_opt.identity.IdentityProblem.from_window`) and the samples as ints.

    Raises
    ------
    InvalidParameterError
        A sample that is not an integer, outside ``1 ... N - 1`` (a step there is no step
        within the window), or given twice.
    """
    given = list(steps)
    try:  # integers only: a float sample (5.7) is not silently truncated
        kbs = tuple(operator.index(kb) for kb in given if not isinstance(kb, bool))
    except TypeError:
        kbs = ()
    if len(kbs) < len(given) or any(not 0 < kb < N for kb in kbs) or len(set(kbs)) < len(kbs):
        raise InvalidParameterError(
            f"steps: expected distinct integer samples in 1 ... {N - 1} (N = {N}), got {given}")
    return max(int(offset), int(bool(kbs))), kbs


def initial_terms(X0: np.ndarray, U0: np.ndarray, A0: np.ndarray, B0: np.ndarray,
                  offset: int, c0: np.ndarray | None = None, steps: Sequence[int] = ()
                  ) -> np.ndarray:
    """The initial coefficients ``[c [, d] [, s_1 ...]]`` (n x (offset + len(steps))) of the
    EIV fits' terms (:func:`_terms`): ``c0`` (c, or c and d) when given, the others from 0,
    else the least-squares fit of the terms to the equation error of (A0, B0)."""
    n, q = X0.shape[0], offset + len(steps)
    if not offset:
        return np.zeros((n, 0))
    if c0 is not None:  # (n,): c alone, d starts at 0
        C0 = np.zeros((n, q))
        C0[:, : 1 if np.ndim(c0) == 1 else offset] = np.reshape(np.asarray(c0, float), (n, -1))
        return C0
    E = X0[:, 1:] - A0 @ X0[:, :-1] - B0 @ U0
    if q == 1:
        return np.mean(E, axis=1)[:, None]
    return np.linalg.lstsq(_terms(U0.shape[1], offset, steps).T, E.T, rcond=None)[0].T


class _Data:
    """The window (time x channel) and the scaling; f, the corrections, Gauss-Newton."""

    def __init__(self, X0: np.ndarray, U0: np.ndarray, noise_std: np.ndarray,
                 exact_tol: float, offset: int, steps: Sequence[int] = ()) -> None:
        self.n, self.m, self.N = X0.shape[0], U0.shape[0], U0.shape[1]
        self.offset = offset
        self.X = np.ascontiguousarray(np.asarray(X0, float).T)  # (N + 1) x n
        cols = [np.asarray(U0, float).T] + ([_terms(self.N, offset, steps).T] if offset else [])
        self.V = np.ascontiguousarray(np.hstack(cols))  # N x (m + terms): u(k) [, 1, k/N, ...]
        self.d, self.sigma = _scales(noise_std, exact_tol)
        self.s = (self.sigma > 0).astype(float)
        self.buffers: list[np.ndarray] = []  # two band buffers: accepted point and trial

    def hat(self, Theta: np.ndarray) -> np.ndarray:
        """``hat A = D^-1 A diag(sigma)``."""
        return Theta[:, : self.n] * (self.sigma / self.d[:, None])

    def point(self, Theta: np.ndarray, keep: _Point | None = None) -> _Point:
        """Factor Q(A) and whiten the equation error: f = ||L^-1 hat e||^2.

        The factor goes into the band buffer that ``keep`` does not use (fresh large arrays
        cost page faults on every call).
        """
        n, buf = self.n, 0 if keep is None else 1 - keep.buf
        if not self.buffers:
            self.buffers = [np.empty((self.N, n, 2 * n)) for _ in range(2)]
        chol = _cholesky(self.hat(Theta), self.s, self.N, self.buffers[buf])
        e = self.X[1:] - self.X[:-1] @ Theta[:, :n].T - self.V @ Theta[:, n:].T
        w = _tri(chol, (e / self.d).reshape(-1, 1))
        return _Point(Theta, chol, w, float(w[:, 0] @ w[:, 0]), buf)

    def project(self, pt: _Point) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``y = Q^-1 e`` (unscaled, N x n), the noise E and ``varphi`` (time x channel)."""
        n, N = self.n, self.N
        yh = _tri(pt.chol, pt.w.copy(), "T").reshape(N, n)  # scaled rows
        z = np.zeros((N + 1, n))
        z[1:] += yh * self.s
        z[:-1] -= yh @ self.hat(pt.Theta)
        E = z * self.sigma
        phi = np.hstack([self.X[:-1] - E[:-1], self.V])
        return yh / self.d, E, phi

    def gauss_newton(self, pt: _Point, phi: np.ndarray, chunk: int | None = None
                     ) -> np.ndarray:
        """``G^T Q^-1 G`` (module docstring), whitening ``chunk`` samples at a time.

        The forward substitution with L runs over consecutive blocks of rows, each coupled
        to the previous one through its last ``2n - 1`` rows, and ``W^T W`` is accumulated:
        the working set stays in cache and the time linear in N.
        """
        n, (K, q) = self.n, phi.shape
        chol, p = pt.chol, q * n
        kd = chol.shape[0] - 1
        step = max(chunk or CHUNK, 2)
        starts = list(range(0, K, step))
        if len(starts) > 1 and K - starts[-1] < 2:  # a last block with >= kd rows
            starts.pop()
        ia, ib = np.meshgrid(np.arange(kd), np.arange(kd), indexing="ij")
        H, prev = np.zeros((p, p)), np.zeros((0, p))
        for k0, k1 in zip(starts, starts[1:] + [K]):
            G = np.zeros((q, n, k1 - k0, n))  # G.T: rows (k, a), columns vec of Theta
            for a in range(n):
                G[:, a, :, a] = phi[k0:k1].T / self.d[a]
            rhs = G.reshape(p, (k1 - k0) * n).T
            if k0 > 0:  # rows k0 n + i, i < kd, of L reach back kd columns
                cols = k0 * n - kd + ib
                C = np.where(ia <= ib, chol[np.minimum(kd + ia - ib, kd), cols], 0.0)
                rhs[:kd] -= C @ prev
            W = _tri(chol[:, k0 * n: k1 * n], rhs)
            prev = W[-kd:].copy()
            H += W.T @ W
        return H


def projected_cost(X0: np.ndarray, U0: np.ndarray, noise_std: np.ndarray, A: np.ndarray,
                   B: np.ndarray, c: np.ndarray | None = None, *, exact_tol: float = 0.03
                   ) -> dict[str, Any]:
    """The variable-projection cost ``f(A, B, c)`` of the module docstring and its gradient.

    Returns
    -------
    dict
        ``f``; ``grad_A``, ``grad_B``, ``grad_c`` (the exact gradient); ``E`` (the optimal
        noise estimate for this model, n x (N + 1)).
    """
    offset = int(c is not None)
    data = _Data(X0, U0, noise_std, exact_tol, offset)
    Theta = np.hstack([A, B] + ([np.reshape(c, (-1, 1))] if c is not None else []))
    with single_blas_thread():
        pt = data.point(Theta)
        y, E, phi = data.project(pt)
    grad = -2.0 * y.T @ phi
    n, m = A.shape[0], B.shape[1]
    return {"f": pt.f, "grad_A": grad[:, :n], "grad_B": grad[:, n: n + m],
            "grad_c": grad[:, n + m] if offset else None, "E": E.T}


def eiv_vp_fit(X0: np.ndarray, U0: np.ndarray, noise_std: np.ndarray, A0: np.ndarray,
               B0: np.ndarray, c0: np.ndarray | None = None, *, offset: bool | int = False,
               exact_tol: float = 0.03, tol: float = 1e-8, max_iter: int = 200,
               reuse: float = REUSE, steps: Sequence[int] = ()) -> dict[str, Any]:
    """Fit (A, B[, c[, d]]) to a raw window by variable projection + Levenberg-Marquardt.

    Parameters
    ----------
    X0 : ndarray, shape (n, N + 1)
    U0 : ndarray, shape (m, N)
    noise_std : ndarray, shape (n,)
        Standard deviation per state channel, >= 0, not all zero (0: exact channel).
    A0, B0 : ndarray
        The initial model.
    c0 : ndarray, shape (n,) or (n, offset), optional
        Initial ``[c [, d]]`` (shape (n,): c, d from 0; with ``offset``; default:
        :func:`initial_terms`).
    offset : bool or int
        Fit the affine model ``x(k+1) = A x(k) + B u(k) + c`` (True or 1), or with the trend
        ``c + d k / N`` (2).
    exact_tol : float
        ``gamma / min sigma`` (see :class:`~ddpp_opt.regression.eiv.EIV`).
    tol : float
        Stop when the next Gauss-Newton step is below ``tol (||[A B c]||_F + tol)``.
    max_iter : int
        Iteration limit (``Status.MAX_ITER`` beyond).
    reuse : float
        Keep the Gauss-Newton matrix while each step is below ``reuse`` times the last one
        (0: recompute it at every iteration).
    steps : sequence of int
        Also steps of the constant ``s_i [k >= kb_i]`` at these samples (a load that changes
        mid-window; :func:`ddpp_opt.structure.steps_in`), with the constant.

    Returns
    -------
    dict
        ``A``, ``B``, ``c`` and ``d`` (zeros without them), ``s`` (n x len(steps), the steps'
        coefficients), ``E`` (n x (N + 1) estimated noise), ``f`` (the objective
        ``||Z||^2 + ||W||^2``), ``status``, ``message``, ``iterations``.

    Raises
    ------
    DimensionError
        Shapes that do not match.
    InvalidParameterError
        ``steps`` outside the window (:func:`step_samples`).

    Warns
    -----
    InaccurateSolutionWarning
        f stopped decreasing (at its rounding floor) before the step fell below ``tol`` but
        below ``sqrt(tol)`` (``Status.INACCURATE``); farther away that is
        ``Status.SOLVER_ERROR``.
    """
    n, m = B0.shape
    if X0.shape[0] != n or U0.shape[0] != m or X0.shape[1] != U0.shape[1] + 1:
        raise DimensionError(
            f"X0, U0: expected shapes ({n}, N + 1) and ({m}, N), got {X0.shape} and "
            f"{U0.shape}")
    if len(noise_std) != n:
        raise DimensionError(f"noise_std: expected {n} entries, got {len(noise_std)}")
    level, steps = step_samples(steps, U0.shape[1], offset)
    data = _Data(X0, U0, noise_std, exact_tol, level, steps)
    cols = [A0, B0]
    if level:
        cols.append(initial_terms(X0, U0, A0, B0, level, c0, steps))
    Theta = np.hstack(cols).astype(float)
    with single_blas_thread():
        try:
            pt, E, status, it = _levenberg_marquardt(data, Theta, tol, max_iter, reuse)
        except np.linalg.LinAlgError as exc:  # a singular Gauss-Newton matrix (poor start)
            return {"A": np.full((n, n), np.nan), "B": np.full((n, m), np.nan),
                    "c": np.full(n, np.nan), "d": np.full(n, np.nan),
                    "s": np.full((n, len(steps)), np.nan),
                    "E": np.full(X0.shape, np.nan), "f": np.nan,
                    "status": Status.SOLVER_ERROR, "message": (
                        f"structured: the Gauss-Newton system at the initial model is singular "
                        f"({exc}): the data do not determine the model from that start (try "
                        f"backend='casadi', a longer window or more excitation)"),
                    "iterations": 0}
    Theta = pt.Theta
    C = np.zeros((n, 2))
    C[:, :level] = Theta[:, n + m: n + m + level]
    messages = {Status.OPTIMAL: f"structured: converged in {it} iterations",
                Status.MAX_ITER: f"structured: iteration limit max_iter = {max_iter} reached",
                Status.INACCURATE: f"structured: f at its rounding floor after {it} "
                                   f"iterations, the step still above tol (no further "
                                   f"progress is possible in double precision: the model and "
                                   f"gain are returned, judged by the verdict as any other)",
                Status.SOLVER_ERROR: f"structured: no descent after {it} iterations far from "
                                     f"a stationary point (a poor initial model; try "
                                     f"backend='casadi')"}
    if status is Status.INACCURATE:
        warnings.warn(messages[status], InaccurateSolutionWarning, stacklevel=2)
    return {"A": Theta[:, :n], "B": Theta[:, n: n + m], "c": C[:, 0], "d": C[:, 1],
            "s": Theta[:, n + m + level:], "E": E.T, "f": pt.f,
            "status": status, "message": messages[status], "iterations": it}


def _levenberg_marquardt(data: _Data, Theta: np.ndarray, tol: float, max_iter: int,
                         reuse: float) -> tuple[_Point, np.ndarray, Status, int]:
    """Minimize f from Theta: Gauss-Newton steps, damped (Marquardt) when f does not drop.

    The damping ``mu diag(H)`` follows the gain ratio of actual to predicted decrease
    (Nielsen's update). Returns the last point, its noise estimate E (time x channel), the
    status and the number of iterations. Converged: the next Gauss-Newton step is below
    ``tol`` (relative), so it is not taken and (Theta, E, f) belong to the same point.
    """
    pt = data.point(Theta)
    mu, nu, it, last = 0.0, 2.0, 0, np.inf
    H: np.ndarray | None = None
    while it < max_iter:
        it += 1
        y, E, phi = data.project(pt)
        g = (y.T @ phi).ravel("F")  # -grad f / 2 = G^T y
        kept = False
        if H is not None:  # the last Gauss-Newton matrix while the steps shrink fast
            step = np.linalg.solve(H, g)
            kept = bool(np.linalg.norm(step) <= reuse * last)
        if H is None or not kept:
            H = data.gauss_newton(pt, phi)
            step = np.linalg.solve(H, g)
        last = gn = float(np.linalg.norm(step))
        scale = np.linalg.norm(pt.Theta) + tol
        if gn <= tol * scale:  # the next step is negligible
            return pt, E, Status.OPTIMAL, it
        damping = np.diag(np.diag(H) + 1e-15 * np.max(np.diag(H)))
        while True:
            if mu > 0:
                step = np.linalg.solve(H + mu * damping, g)
            try:
                trial = data.point(pt.Theta + step.reshape(Theta.shape, order="F"), pt)
            except np.linalg.LinAlgError:  # Q(A) numerically indefinite: A far too large
                trial = None
            predicted = float(step @ (2 * g - H @ step))
            if trial is not None and trial.f < pt.f:
                rho = (pt.f - trial.f) / predicted if predicted > 0 else 1.0
                pt, nu = trial, 2.0
                mu = mu * max(1 / 3, 1 - (2 * rho - 1) ** 3) if mu > 1e-12 else 0.0
                break
            last = np.nan  # a fresh Gauss-Newton matrix at the next iteration
            mu, nu = max(mu * nu, 1e-6), 2 * nu
            if mu > 1e12:  # no descent along the Gauss-Newton direction
                near = gn <= np.sqrt(tol) * scale  # at the rounding floor of f
                return pt, E, Status.INACCURATE if near else Status.SOLVER_ERROR, it
    return pt, data.project(pt)[1], Status.MAX_ITER, it


_CONTROLLER: Any = None


def single_blas_thread() -> Any:
    """A context with one thread in every loaded BLAS (threadpoolctl; a no-op without it).

    The solver's work is banded (level 2) or tiny, and numpy's and SciPy's OpenBLAS pools
    busy-wait for each other when both run several threads (docs/benchmarks.md).
    """
    global _CONTROLLER
    if _CONTROLLER is None:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:  # pragma: no cover - threadpoolctl is optional
            return contextlib.nullcontext()
        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER.limit(limits=1)


def fit_terms(posed: EIVFit, fit: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """The solution's ``info`` entries of the fitted terms: ``c`` (with steps the constant at
    the window's end, ``c + sum_i s_i``, as ``Placement.c``) and ``d`` (the trend), those the
    fit has."""
    out: dict[str, np.ndarray] = {}
    if posed.offset:
        out["c"] = fit["c"] + np.sum(fit["s"], axis=1) if posed.steps else fit["c"]
    if posed.offset == 2:
        out["d"] = fit["d"]
    return out


@register_solver(Kind.STRUCTURED_EIV, "structured")
def solve_eiv_structured(posed: EIVFit, options: Mapping[str, Any]) -> Solution:
    """The registered variable-projection solver of the EIV fit (:func:`eiv_vp_fit`), with
    one BLAS thread (:func:`single_blas_thread`)."""
    t0 = time.perf_counter()
    with single_blas_thread():
        fit = eiv_vp_fit(posed.X0, posed.U0, posed.noise_std, posed.A0, posed.B0,
                         offset=posed.offset, exact_tol=posed.exact_tol, tol=posed.tol,
                         max_iter=posed.max_iter, steps=posed.steps)
    info = {"iterations": fit["iterations"], "f": fit["f"], "E": fit["E"],
            **fit_terms(posed, fit)}
    return Solution(None, fit["status"], fit["message"], A=fit["A"], B=fit["B"],
                    solve=time.perf_counter() - t0, info=info)

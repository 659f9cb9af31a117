"""The front door: :func:`place` checks the input, runs a formulation, assembles a Placement."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from .data import Trajectory
from .errors import IllPosedError, InvalidParameterError, NonFiniteError
from .identity import IdentityProblem, recover
from .regression import Formulation, Solution, resolve
from .result import Placement, Status, Timings
from .target import Target, as_target
from .validate import as_float

__all__ = ["place"]


def place(
    traj: Trajectory,
    target: Target | Sequence[complex] | np.ndarray,
    *,
    method: str | Formulation = "ls",
    prefilter: int | None = None,
    start: int = 0,
    length: int | None = None,
    backend: str | None = None,
    raise_on_failure: bool = False,
    t_cond_max: float = 1e12,
    **options: Any,
) -> Placement:
    """Find the gain F placing the poles and identify (A, B) from one data window.

    Parameters
    ----------
    traj : Trajectory
        Measured states (n x (K+1)) and inputs (m x K) of the plant under feedback.
    target : Target or sequence of complex
        The reference model (A_d, B_d), or the n prescribed poles (a self-conjugate set;
        :meth:`Target.from_poles` builds the reference model).
    method : str or Formulation
        A registry name (``"ls"``, ``"tls"``, ``"two-step"``, ...) with ``**options``, or a
        formulation instance.
    prefilter : int, optional
        Order M of the FIR prefilter (3.11), applied as (3.12)-(3.13).
    start, length : int
        The window ``i`` and ``N`` of (1.9)-(1.10); ``length=None`` uses all samples from
        ``start``.
    backend : str, optional
        ``"numpy"``, ``"cvxpy"``, ``"casadi"``, ... (default: the formulation's first).
    raise_on_failure : bool
        Raise :class:`~ddpp_opt.errors.IllPosedError` instead of returning a Placement whose
        status is not ok.
    t_cond_max : float
        T with ``cond(T)`` above this is treated as singular (``Status.SINGULAR_T``).
    **options
        Hyperparameters of the formulation named by ``method``.

    Returns
    -------
    Placement

    Raises
    ------
    InvalidParameterError, DimensionError, NonFiniteError, RankDeficientError
        Bad input (the message names the argument), NaN samples in the window, or a window that
        fails the rank test (4.1).
    IllPosedError
        Only with ``raise_on_failure=True``.

    Examples
    --------
    >>> import numpy as np, ddpp_opt
    >>> A = np.array([[1.1, 0.1], [0.0, 0.9]]); B = np.array([[0.0], [1.0]])
    >>> v = np.random.default_rng(0).uniform(-1, 1, (1, 20))
    >>> x = np.zeros((2, 21)); u = v.copy()
    >>> for k in range(20):
    ...     x[:, k + 1] = A @ x[:, k] + B @ u[:, k]
    >>> p = ddpp_opt.place(ddpp_opt.Trajectory(x, u), [0.5, 0.6])
    >>> bool(np.allclose(np.sort(np.linalg.eigvals(A + B @ p.F)), [0.5, 0.6]))
    True
    """
    t0 = time.perf_counter()
    if not isinstance(traj, Trajectory):
        raise InvalidParameterError(
            f"traj: expected a ddpp_opt.Trajectory (build one with Trajectory(x, u)), got "
            f"{type(traj).__name__}")
    form = resolve(method, options)
    backend = form.check_backend(backend)
    t_cond_max = as_float("t_cond_max", t_cond_max, lo=1.0)
    X0, U0 = traj.window(start, length)
    if np.isnan(X0).any():
        k = int(start) + int(np.flatnonzero(np.isnan(X0).any(axis=0))[0])
        raise NonFiniteError(f"traj: the window holds a dropped (NaN) state sample at k = {k}")
    tgt = as_target(target, traj.m, traj.n)
    V0 = None if traj.v is None else traj.v[:, int(start): int(start) + U0.shape[1]]
    problem = IdentityProblem.from_window(X0, U0, tgt, prefilter, V0)
    setup = time.perf_counter() - t0
    with np.errstate(all="ignore"):
        try:
            sol = form.solve(problem, backend)
        except np.linalg.LinAlgError as exc:
            sol = Solution(None, Status.SOLVER_ERROR, f"linear algebra failure: {exc}")
        result = _assemble(problem, form, backend, sol, t_cond_max,
                           (int(start), U0.shape[1]), setup, t0)
    if raise_on_failure and not result.ok:
        raise IllPosedError(f"placement failed with status '{result.status.value}': "
                            f"{result.message}")
    return result


def _assemble(problem: IdentityProblem, form: Formulation, backend: str, sol: Solution,
              t_cond_max: float, window: tuple[int, int], setup: float, t0: float) -> Placement:
    n, m = problem.n, problem.m
    nan_nm, nan_nn = np.full((n, m), np.nan), np.full((n, n), np.nan)
    status, message = sol.status, sol.message
    T = eta = None
    F, A, B = np.full((m, n), np.nan), nan_nn, nan_nm
    cond_T, residual = np.nan, np.nan
    info = dict(sol.info)
    try:
        if sol.eta is not None and status.ok:
            eta = sol.eta
            T, F = eta[: n * n].reshape(n, n), eta[n * n: n * n + m * n].reshape(m, n)
            residual = problem.residual(eta)
            cond_T = float(np.linalg.cond(T)) if np.isfinite(eta).all() else np.inf
            if not cond_T <= t_cond_max:
                status = Status.SINGULAR_T
                message = (f"T is singular or ill-conditioned (cond {cond_T:.3g} > "
                           f"t_cond_max = {t_cond_max:.3g}); (1.19) cannot recover (A, B)")
            else:
                T, F, A, B, W = recover(eta, problem.target)
                if W.shape[0] > 1 and not np.allclose(W, np.eye(m), rtol=0, atol=0):
                    info["W"] = W
        elif sol.F is not None and sol.A is not None and sol.B is not None and status.ok:
            F, A, B = sol.F, sol.A, sol.B
        cond_X = problem.cond_X
    except np.linalg.LinAlgError as exc:
        status, message, cond_X = Status.SOLVER_ERROR, f"linear algebra failure: {exc}", np.nan
    if status.ok and not all(np.isfinite(a).all() for a in (F, A, B)):
        status, message = Status.SOLVER_ERROR, "the solver returned non-finite values"
    if not status.ok:
        A, B = nan_nn, nan_nm
        if sol.F is not None or eta is None:
            F = np.full((m, n), np.nan)
    poles = np.linalg.eigvals(A + B @ F) if status.ok else np.full(n, np.nan + 0j)
    timings = Timings(setup + sol.setup, sol.solve, time.perf_counter() - t0)
    return Placement(F, A, B, T, eta, poles, problem.target, status, message, residual,
                     problem.rank, n + m, cond_X, cond_T, problem.family_dim, form.name, backend,
                     form, problem.prefilter, window, timings, info)

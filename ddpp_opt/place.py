"""The front door: :func:`place` checks the input, runs a formulation, assembles a Placement."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from . import evidence
from .data import Trajectory
from .errors import IllPosedError, InvalidParameterError, NonFiniteError
from .identity import IdentityProblem, recover
from .metrics import char_poly_error
from .realization import REALIZATIONS, refined_target
from .regression import Formulation, Solution, resolve
from .result import Placement, Status, Timings
from .scaling import Scaling
from .target import Target, as_target
from .threads import blas_limit
from .validate import as_float, check_choice

__all__ = ["place"]


OFFSETS = (False, True, "auto")
SELF_CHECK_TOL = 1e-6
"""Relative error of the characteristic polynomial of the identified closed loop above which a
gain is not ``optimal`` even on its own model (issue 12, defect 1)."""


def place(
    traj: Trajectory,
    target: Target | Sequence[complex] | np.ndarray,
    *,
    method: str | Formulation = "ls",
    prefilter: int | None = None,
    start: int = 0,
    length: int | None = None,
    backend: str | None = None,
    offset: bool | str = "auto",
    normalize: bool = True,
    realization: str = "refined",
    verify: bool = True,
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
        The reference model (A_d, B_d), used exactly as given, or the n prescribed poles (a
        self-conjugate set), for which the library chooses the realization (``realization``).
    method : str or Formulation
        A registry name (``"ls"``, ``"tls"``, ``"two-step"``, ...) with ``**options``, a
        formulation instance, or ``"auto"`` (:func:`ddpp_opt.auto.choose`: the formulation and
        its options are picked by the evidence of :mod:`ddpp_opt.evidence`).
    prefilter : int, optional
        Order M of the FIR prefilter (3.11), applied as (3.12)-(3.13).
    start, length : int
        The window ``i`` and ``N`` of (1.9)-(1.10); ``length=None`` uses all samples from
        ``start``.
    backend : str, optional
        ``"numpy"``, ``"cvxpy"``, ``"casadi"``, ... (default: the formulation's first).
    offset : {"auto", True, False}
        Fit an affine plant ``x(k+1) = A x + B u + c`` (sensor bias, constant disturbance,
        operating point away from 0): the identity gains the unknowns ``T c``, eliminated by
        centering the window (:meth:`IdentityProblem.from_window`). ``"auto"`` (default) fits
        the constant when a Wald test on the least-squares model of the window finds it
        significant at the 1e-3 level (:func:`ddpp_opt.evidence.offset_test`);
        ``info["offset"]`` records the statistic.
    normalize : bool
        Solve in internal units where every channel has unit rms over the window, and map the
        answer back (:mod:`ddpp_opt.scaling`): the gain in the user's units then does not
        depend on the units of the channels. Formulations whose hyperparameters cannot be
        mapped (gain bounds, ridge penalties) are solved in the user's units.
    realization : {"refined", "canonical"}
        With poles as ``target``: ``"refined"`` (default) poses the identity in the coordinates
        of a first least-squares estimate, where T is well conditioned and, for m >= 2, the
        closed-loop eigenstructure is the robust one of ``place_poles``
        (:mod:`ddpp_opt.realization`); ``"canonical"`` uses :meth:`Target.from_poles` as the
        dissertation does.
    verify : bool
        Check the gain against independent models of the raw window
        (:func:`ddpp_opt.evidence.assess`); a gain the evidence says is likely wrong, or cannot
        vouch for, gets ``Status.SUSPECT`` with the reason.
    raise_on_failure : bool
        Raise :class:`~ddpp_opt.errors.IllPosedError` instead of returning a Placement whose
        status is not ok (``SUSPECT`` included).
    t_cond_max : float
        T with ``cond(T)`` above this is treated as singular (``Status.SINGULAR_T``).
    **options
        Hyperparameters of the formulation named by ``method``.

    Returns
    -------
    Placement

    Notes
    -----
    Problems with fewer than ``threads.MULTI_THREAD_MIN_P`` unknowns ``n (n + m)`` run with
    one thread in every loaded BLAS (:mod:`ddpp_opt.threads`; the user's setting is restored on
    return): with two thread pools (numpy's and SciPy's OpenBLAS) more threads made these calls
    slower. ``Placement.cond_X`` is an O(p^2) estimate (:attr:`IdentityProblem.cond_X`).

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
    with blas_limit(traj.n, traj.m):  # one BLAS thread for small and medium problems
        return _place(traj, target, method, prefilter, start, length, backend, offset,
                      normalize, realization, verify, raise_on_failure, t_cond_max, options, t0)


def _place(traj: Trajectory, target: Target | Sequence[complex] | np.ndarray,
           method: str | Formulation, prefilter: int | None, start: int, length: int | None,
           backend: str | None, offset: bool | str, normalize: bool, realization: str,
           verify: bool, raise_on_failure: bool, t_cond_max: float, options: dict[str, Any],
           t0: float) -> Placement:
    """The body of :func:`place` (inside its BLAS thread limit)."""
    common = dict(prefilter=prefilter, start=start, length=length, offset=offset,
                  normalize=normalize, realization=realization, verify=verify,
                  raise_on_failure=raise_on_failure, t_cond_max=t_cond_max)
    if isinstance(method, str) and method == "auto":
        from .auto import place_auto

        if backend is not None:
            raise InvalidParameterError("backend: not with method='auto' (it picks its own)")
        return place_auto(traj, target, options, **common)
    form = resolve(method, options)
    backend = form.check_backend(backend)
    t_cond_max = as_float("t_cond_max", t_cond_max, lo=1.0)
    check_choice("realization", realization, REALIZATIONS)
    for name, flag in (("normalize", normalize), ("verify", verify)):
        if not isinstance(flag, (bool, np.bool_)):
            raise InvalidParameterError(f"{name}: expected True or False, got {flag!r}")
    if not any(offset is o or (isinstance(offset, str) and offset == o) for o in OFFSETS):
        raise InvalidParameterError(f"offset: expected True, False or 'auto', got {offset!r}")
    X0, U0 = traj.window(start, length)
    if np.isnan(X0).any():
        k = int(start) + int(np.flatnonzero(np.isnan(X0).any(axis=0))[0])
        raise NonFiniteError(f"traj: the window holds a dropped (NaN) state sample at k = {k}")
    V0 = None if traj.v is None else traj.v[:, int(start): int(start) + U0.shape[1]]
    info: dict[str, Any] = {}
    if isinstance(offset, str):
        use_offset, stat = evidence.offset_test(X0, U0)
        info["offset"] = (f"auto: Wald statistic {stat:.3g} for c = 0 (chi2, n = {traj.n}, "
                          f"level 1e-3): {'fitted' if use_offset else 'not fitted'}")
    else:
        use_offset = bool(offset)
    given = isinstance(target, Target)
    canonical = as_target(target, traj.m, traj.n)
    scaling, form_i = None, form
    if normalize:
        sc = Scaling.from_window(X0, U0, centre=use_offset, common_input=given)
        mapped = form.in_units(sc)
        if mapped is not None:
            scaling, form_i = sc, mapped
    if scaling is not None:
        X0, U0 = scaling.data(X0, U0)
        V0 = None if V0 is None else V0 / scaling.u_scale[:, None]
    problem = IdentityProblem.from_window(X0, U0, canonical, prefilter, V0, offset=use_offset)
    how = "given" if given else "canonical"
    if (not given and realization == "refined" and form_i.uses_realization
            and not form_i.fixed_target()):
        from .backends.numpy_ import two_step_model

        with np.errstate(all="ignore"):
            tgt, how = refined_target(*two_step_model(problem), canonical.poles, canonical)
        problem = replace(problem, target=tgt)
    setup = time.perf_counter() - t0
    with np.errstate(all="ignore"):
        try:
            sol = form_i.solve(problem, backend)
        except np.linalg.LinAlgError as exc:
            sol = Solution(None, Status.SOLVER_ERROR, f"linear algebra failure: {exc}")
        result = _assemble(problem, form, backend, sol, t_cond_max,
                           (int(start), problem.raw[1].shape[1] if problem.raw else 0),
                           setup, t0, canonical.poles, scaling, how, info, verify)
    if raise_on_failure and not result.ok:
        raise IllPosedError(f"placement failed with status '{result.status.value}': "
                            f"{result.message}")
    return result


def _assemble(problem: IdentityProblem, form: Formulation, backend: str, sol: Solution,
              t_cond_max: float, window: tuple[int, int], setup: float, t0: float,
              poles: np.ndarray, scaling: Scaling | None, realization: str,
              info: dict[str, Any], verify: bool) -> Placement:
    n, m = problem.n, problem.m
    status, message = sol.status, sol.message
    T = eta = None
    F, A, B = np.full((m, n), np.nan), np.full((n, n), np.nan), np.full((n, m), np.nan)
    cond_T, residual = np.nan, np.nan
    info = {**info, **sol.info}
    try:
        if sol.eta is not None and status.ok:
            eta = sol.eta
            T = problem.target.layout.split(eta)[0]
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
    c, x_eq, u_eq = np.zeros(n), np.zeros(n), np.zeros(m)
    cond_V, verdict, lam = np.nan, None, None
    if status.ok:
        Acl = A + B @ F
        lam = np.linalg.eigvals(Acl)  # np.poly(Acl) would compute them again
        err = char_poly_error(lam, poles)
        if not err <= SELF_CHECK_TOL:
            status = Status.SUSPECT
            message = (f"the gain does not place the poles even on its own identified model "
                       f"(characteristic polynomial error {err:.3g} > {SELF_CHECK_TOL:g})")
        c, x_eq, u_eq = _equilibrium(problem, A, B, F, sol.info.get("c"))
        cond_V = float(np.linalg.cond(np.linalg.eig(Acl)[1]))
        if verify:
            X0, U0 = problem.raw  # type: ignore[misc]
            models = evidence.evidence_models(X0, U0, problem.V0, problem.offset)
            verdict = evidence.assess(F, poles, models, ls_is_own=form.uses_ls_model)
            if verdict.suspect and status.ok:
                status, message = Status.SUSPECT, verdict.reason
            elif status.ok:
                message = f"{message}; {verdict.reason}"
    if not (status.ok or status is Status.SUSPECT):
        F, A, B = np.full((m, n), np.nan), np.full((n, n), np.nan), np.full((n, m), np.nan)
        if problem.offset:
            c, x_eq, u_eq = np.full(n, np.nan), np.full(n, np.nan), np.full(m, np.nan)
    if lam is not None:  # status ok or suspect since: A, B, F unchanged
        identified = lam
    elif np.isfinite(A).all() and np.isfinite(F).all():
        identified = np.linalg.eigvals(A + B @ F)
    else:
        identified = np.full(n, np.nan + 0j)
    if scaling is not None:
        F = scaling.gain(F)
        A, B = scaling.model(A, B)
        c, x_eq, u_eq = scaling.states(c), scaling.states(x_eq), scaling.inputs(u_eq)
    timings = Timings(setup + sol.setup, sol.solve, time.perf_counter() - t0)
    return Placement(
        F=F, A=A, B=B, T=T, eta=eta, poles=identified, target=problem.target, status=status,
        message=message, residual=residual, rank=problem.rank, rank_needed=n + m,
        cond_X=cond_X, cond_T=cond_T, family_dim=problem.family_dim, method=form.name,
        backend=backend, formulation=form, prefilter=problem.prefilter, window=window,
        timings=timings, info=info, offset=problem.offset, c=c, x_eq=x_eq, u_eq=u_eq,
        scaling=scaling, realization=realization, cond_V=cond_V, verdict=verdict)


def _equilibrium(problem: IdentityProblem, A: np.ndarray, B: np.ndarray, F: np.ndarray,
                 c: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``c`` (the formulation's, else the mean one-step residual of the raw window) and the
    equilibrium ``x* = (A + B F) x* + c``, ``u* = F x*`` of the identified closed loop."""
    n = problem.n
    if not problem.offset:
        return np.zeros(n), np.zeros(n), np.zeros(problem.m)
    if c is None:
        X0, U0 = problem.raw  # type: ignore[misc]
        c = np.mean(X0[:, 1:] - A @ X0[:, :-1] - B @ U0, axis=1)
    c = np.asarray(c, float)
    try:
        x_eq = np.linalg.solve(np.eye(n) - A - B @ F, c)
    except np.linalg.LinAlgError:
        x_eq = np.full(n, np.nan)
    return c, x_eq, F @ x_eq

"""The front door: :func:`place` checks the input, runs a formulation, assembles a Placement."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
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
from .structure import auto_offset, curvature, drift, iv_confirmed, misfit, steps_in
from .target import Target, as_target
from .terms import step_names
from .threads import blas_limit
from .validate import OFFSET_LEVELS, as_float, as_offset, check_choice
from .window_qr import WindowQR

__all__ = ["place"]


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
    solver_options: Mapping[str, Any] | None = None,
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
    solver_options : dict, optional
        Options of the backend's solver for the formulation's problem kind, e.g.
        ``{"factorization": "normal"}`` for the numpy least-squares and TLS solvers
        (docs/solvers.md; the old backends ``"structured"`` and ``"normal"``).
    offset : {"auto", True, False, "trend"}
        Fit an affine plant ``x(k+1) = A x + B u + c`` (bias, constant disturbance) by
        centering the window (:meth:`IdentityProblem.from_window`); ``"trend"``: ``c + d k / N``
        (k = 0 ... N-1), a bias that drifts (a gyro warming up; ``Placement.d``). ``"auto"``:
        the trend when the window drifts, else c when a Wald test finds it, and confirmed steps
        of the constant (:func:`ddpp_opt.structure.auto_offset`, :func:`_auto_steps`).
    normalize : bool
        Solve in units where every channel has unit rms and map back (:mod:`ddpp_opt.scaling`):
        the gain does not depend on the channels' units (not for hyperparameters that cannot be
        mapped: gain bounds, ridge penalties).
    realization : {"refined", "canonical"}
        With poles as ``target``: ``"refined"`` poses the identity in the coordinates of a first
        least-squares estimate (T well conditioned; for m >= 2 the robust eigenstructure of
        ``place_poles``; :mod:`ddpp_opt.realization`); ``"canonical"``:
        :meth:`Target.from_poles`, as the dissertation does.
    verify : bool
        Check the gain on independent models of the raw window (:func:`ddpp_opt.evidence.assess`);
        a gain the evidence says is wrong, or cannot vouch for, gets ``Status.SUSPECT``.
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
        Small problems run with one BLAS thread (:mod:`ddpp_opt.threads`).

    Raises
    ------
    InvalidParameterError, DimensionError, NonFiniteError, RankDeficientError
        Bad input (the message names the argument), NaN samples, or the rank test (4.1) fails.
    IllPosedError
        Only with ``raise_on_failure=True``.

    Examples
    --------
    >>> import numpy as np, ddpp_opt
    >>> A = np.array([[1.1, 0.1], [0.0, 0.9]]); B = np.array([[0.0], [1.0]])
    >>> v = np.random.default_rng(0).uniform(-1, 1, (1, 20))
    >>> x = np.zeros((2, 21)); u = v.copy()
    >>> for k in range(20): x[:, k + 1] = A @ x[:, k] + B @ u[:, k]
    >>> p = ddpp_opt.place(ddpp_opt.Trajectory(x, u), [0.5, 0.6])
    >>> bool(np.allclose(np.sort(np.linalg.eigvals(A + B @ p.F)), [0.5, 0.6]))
    True
    """
    t0 = time.perf_counter()
    if not isinstance(traj, Trajectory):
        raise InvalidParameterError(
            f"traj: expected a ddpp_opt.Trajectory (build one with Trajectory(x, u)), got "
            f"{type(traj).__name__}")
    call = _Call(prefilter, start, length, offset, normalize, realization, verify,
                 raise_on_failure, t_cond_max)
    with blas_limit(traj.n, traj.m):  # one BLAS thread for small and medium problems
        return _place(traj, target, method, backend, solver_options, call, options, t0)


@dataclass(frozen=True)
class _Call:
    """The keyword arguments of one :func:`place` call that every method shares."""

    prefilter: int | None
    start: int
    length: int | None
    offset: bool | str
    normalize: bool
    realization: str
    verify: bool
    raise_on_failure: bool
    t_cond_max: float

    def check(self) -> _Call:
        """This call with ``t_cond_max`` validated; the flags checked.

        Raises
        ------
        InvalidParameterError
            A bad ``t_cond_max``, ``realization``, ``normalize``, ``verify`` or ``offset``.
        """
        t_cond_max = as_float("t_cond_max", self.t_cond_max, lo=1.0)
        check_choice("realization", self.realization, REALIZATIONS)
        for name, flag in (("normalize", self.normalize), ("verify", self.verify)):
            if not isinstance(flag, (bool, np.bool_)):
                raise InvalidParameterError(f"{name}: expected True or False, got {flag!r}")
        return replace(self, t_cond_max=t_cond_max, offset=as_offset("offset", self.offset))


def _window(traj: Trajectory, call: _Call) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(X0, U0, V0)`` of the window; NaN samples raise :class:`NonFiniteError`."""
    X0, U0 = traj.window(call.start, call.length)
    if np.isnan(X0).any():
        k = int(call.start) + int(np.flatnonzero(np.isnan(X0).any(axis=0))[0])
        raise NonFiniteError(f"traj: the window holds a dropped (NaN) state sample at k = {k}")
    V0 = None if traj.v is None else traj.v[:, int(call.start): int(call.start) + U0.shape[1]]
    return X0, U0, V0


def _place(traj: Trajectory, target: Target | Sequence[complex] | np.ndarray,
           method: str | Formulation, backend: str | None,
           solver_options: Mapping[str, Any] | None, call: _Call, options: dict[str, Any],
           t0: float) -> Placement:
    """The body of :func:`place` (inside its BLAS thread limit)."""
    if isinstance(method, str) and method == "auto":
        from .auto import place_auto

        for name, value in (("backend", backend), ("solver_options", solver_options)):
            if value is not None:
                raise InvalidParameterError(f"{name}: not with method='auto' (it picks its own)")
        return place_auto(traj, target, options, **{
            f.name: getattr(call, f.name) for f in fields(call)})
    form = resolve(method, options)
    backend, _, solver_opts = form.solver_for(backend, solver_options)
    call = call.check()
    X0, U0, V0 = _window(traj, call)
    info: dict[str, Any] = {}
    # one QR of the raw window for the offset test, the verdict's models and the compressed data
    wqr = WindowQR(X0, U0, V0) if call.verify or call.offset == "auto" else None
    tested: tuple[str | None] | None = None  # the drift test, when run here
    steps: tuple[int, ...] = ()
    if call.offset == "auto":  # the constant, and the trend of a drifting window
        use_offset, info["offset"], why = auto_offset(X0, U0, V0, wqr)
        tested = (why,)
        if wqr is not None and call.prefilter is None:
            wqr, steps, use_offset = _auto_steps(X0, U0, V0, wqr, use_offset, info)
    else:
        use_offset = OFFSET_LEVELS[call.offset]
    if solver_opts:
        info["solver_options"] = solver_opts
    given = isinstance(target, Target)
    canonical = as_target(target, traj.m, traj.n)
    scaling, form_i = None, form
    if call.normalize:
        sc = Scaling.from_window(X0, U0, centre=bool(use_offset), common_input=given)
        mapped = form.in_units(sc)
        if mapped is not None:
            scaling, form_i = sc, mapped
            X0, U0 = sc.data(X0, U0)
            V0 = None if V0 is None else V0 / sc.u_scale[:, None]
            wqr = None if wqr is None else wqr.scaled(sc.x_scale, sc.u_scale)
    problem = IdentityProblem.from_window(X0, U0, canonical, call.prefilter, V0,
                                          offset=use_offset, window_qr=wqr, steps=steps)
    how = "given" if given else "canonical"
    if (not given and call.realization == "refined" and form_i.uses_realization
            and not form_i.fixed_target()):
        with np.errstate(all="ignore"):
            A0, B0, fit = _first_estimate(problem)
            tgt, how = refined_target(A0, B0, canonical.poles, canonical, fit=fit)
        problem = replace(problem, target=tgt)
    setup = time.perf_counter() - t0
    with np.errstate(all="ignore"):
        try:
            sol = form_i.solve(problem, backend, solver_opts)
        except np.linalg.LinAlgError as exc:
            sol = Solution(None, Status.SOLVER_ERROR, f"linear algebra failure: {exc}")
        result = _assemble(problem, form, backend, sol, call, setup, t0, canonical.poles,
                           scaling, how, info, tested)
    if call.raise_on_failure and not result.ok:
        raise IllPosedError(f"placement failed with status '{result.status.value}': "
                            f"{result.message}")
    return result


def _auto_steps(X0: np.ndarray, U0: np.ndarray, V0: np.ndarray | None, wqr: WindowQR,
                level: int, info: dict[str, Any]) -> tuple[WindowQR, tuple[int, ...], int]:
    """``offset="auto"``'s steps of the constant: those :func:`~ddpp_opt.structure.steps_in`
    finds on top of the level :func:`auto_offset` chose (a load that changes, a sensor that
    jumps) and the instrumental-variable fit confirms
    (:func:`~ddpp_opt.structure.iv_confirmed`), fitted with the constant
    (``IdentityProblem.steps``, every formulation; not with a prefilter; ``Placement.c`` is
    then the constant at the window's end). Returns the
    window factor with their columns, the samples and the level; ``info["offset"]`` says what
    was found."""
    terms, stepped, notes = steps_in(X0, U0, V0, wqr, level)
    if not notes:
        return wqr, (), level
    kept = [stepped.step_at[i - 1]
            for i in iv_confirmed(X0, U0, V0, stepped, evidence.terms_of(terms))]
    if not kept:
        info["offset"] = (f"{info['offset']}; " + "; ".join(notes) + "; the instrumental-"
                          "variable fit confirms no step: none fitted")
        return wqr, (), level
    if len(kept) < len(stepped.step_at):
        stepped = wqr
        for kb in kept:
            stepped = stepped.with_step(X0, U0, V0, kb)
    with_c = "" if level else " and, with them, the constant c"
    info["offset"] = (f"{info['offset']}; {len(kept)} step(s) of the constant fitted{with_c} "
                      f"(at k = {', '.join(map(str, kept))}, confirmed by the instrumental-"
                      f"variable fit): " + "; ".join(notes))
    return stepped, tuple(kept), max(level, 1)


def _first_estimate(problem: IdentityProblem
                    ) -> tuple[np.ndarray, np.ndarray, evidence.ModelFit | None]:
    """``(A0, B0, fit)`` for the refined target: the raw window's LS model and its fit (the
    same regression as the two-step model when there is no prefilter; with the offset,
    centring = fitting c), else :func:`~ddpp_opt.backends.numpy_.two_step_model` of the
    (prefiltered) problem and None."""
    fit = evidence.window_ls(problem) if problem.prefilter is None else None
    if fit is not None and np.isfinite(fit.A).all() and np.isfinite(fit.B).all():
        return fit.A, fit.B, fit
    from .backends.numpy_ import two_step_model

    return (*two_step_model(problem), None)


@dataclass
class _Answer:
    """The parts of a Placement :func:`_assemble` works out step by step."""

    status: Status
    message: str
    F: np.ndarray
    A: np.ndarray
    B: np.ndarray
    T: np.ndarray | None = None
    eta: np.ndarray | None = None
    cond_T: float = np.nan
    residual: float = np.nan
    cond_X: float = np.nan


def _from_solution(problem: IdentityProblem, sol: Solution, t_cond_max: float,
                   info: dict[str, Any]) -> _Answer:
    """T, F, A, B from the solution (recovered by (1.19) from eta, or given), with the
    singular-T test and the check for non-finite values."""
    n, m = problem.n, problem.m
    ans = _Answer(sol.status, sol.message, np.full((m, n), np.nan), np.full((n, n), np.nan),
                  np.full((n, m), np.nan))
    try:
        if sol.eta is not None and ans.status.ok:
            ans.eta = eta = sol.eta
            ans.T = problem.target.layout.split(eta)[0]
            ans.residual = problem.residual(eta)
            ans.cond_T = float(np.linalg.cond(ans.T)) if np.isfinite(eta).all() else np.inf
            if not ans.cond_T <= t_cond_max:
                ans.status = Status.SINGULAR_T
                ans.message = (f"T is singular or ill-conditioned (cond {ans.cond_T:.3g} > "
                               f"t_cond_max = {t_cond_max:.3g}); (1.19) cannot recover (A, B)")
            else:
                ans.T, ans.F, ans.A, ans.B, W = recover(eta, problem.target)
                if W.shape[0] > 1 and not np.array_equal(W, np.eye(m)):
                    info["W"] = W
        elif sol.F is not None and sol.A is not None and sol.B is not None and ans.status.ok:
            ans.F, ans.A, ans.B = sol.F, sol.A, sol.B
        ans.cond_X = problem.cond_X
    except np.linalg.LinAlgError as exc:
        ans.status, ans.message = Status.SOLVER_ERROR, f"linear algebra failure: {exc}"
        ans.cond_X = np.nan
    if ans.status.ok and not all(np.isfinite(a).all() for a in (ans.F, ans.A, ans.B)):
        ans.status, ans.message = Status.SOLVER_ERROR, "the solver returned non-finite values"
    return ans


def _check_gain(problem: IdentityProblem, form: Formulation, ans: _Answer, poles: np.ndarray,
                verify: bool, test_offset: bool = False,
                tested: tuple[str | None] | None = None) -> tuple[np.ndarray, float, Any]:
    """The closed-loop eigenvalues of an ok answer, the condition number of its eigenvectors,
    the self-check of its gain on its own model and the independent verdict
    (:func:`ddpp_opt.evidence.assess`), which may make it ``SUSPECT``. With ``test_offset``
    (``offset=False`` given) and a constant in the window (``evidence.offset_test``), which no
    model without one can account for, the verdict comes from models with the constant.
    Returns ``(eigenvalues, cond_V, verdict or None)``."""
    lam, V = np.linalg.eig(ans.A + ans.B @ ans.F)  # np.poly(Acl) would compute them again
    err = char_poly_error(lam, poles)
    if not err <= SELF_CHECK_TOL:
        ans.status = Status.SUSPECT
        ans.message = (f"the gain does not place the poles even on its own identified model "
                       f"(characteristic polynomial error {err:.3g} > {SELF_CHECK_TOL:g})")
    verdict = None
    if verify:
        X0, U0 = problem.raw  # type: ignore[misc]
        level, wqr, drifts, notes = _judged_on(problem, tested)
        models = evidence.evidence_models(X0, U0, problem.V0, level, wqr=wqr, ls=(
            evidence.window_ls(problem) if level == evidence.problem_terms(problem) else None))
        verdict = evidence.assess(ans.F, poles, models, ls_is_own=form.uses_ls_model)
        why = misfit(X0, U0, problem.V0, None if models is None else models[1], level, wqr)
        if why is not None:  # a defect every model shares: outside the verdict's band
            found = "".join(f"; {w}" for w in notes)
            verdict = replace(verdict, suspect=True, reason=(
                f"the data do not fit x(k+1) = {_form(level)}, the structure of every model "
                f"here, so none can vouch for the gain: {why} ({verdict.reason}{found})"))
        elif drifts or notes:
            hint = ("offset='trend' fits the trend" if tested is None else "offset='auto' did "
                    "not fit it: the instrumental-variable test does not confirm it")
            said = "; ".join([f"the window drifts: {drifts} ({hint})"] * bool(drifts) + notes + [
                "offset=False was given, but these models have a constant: pass offset=True "
                "or 'auto'"] * (test_offset and "1" in evidence.terms_of(level)))
            verdict = replace(verdict, reason=(
                f"{said}; so the gain is judged on models with {_form(level)[12:]}: "
                f"{verdict.reason}"))
        elif test_offset:  # the constant the user left out would be missing in every model
            has_c, stat = evidence.offset_test(X0, U0, wqr=problem.window_qr())
            if has_c:  # so judge the gain on models that have it
                v = evidence.assess(ans.F, poles, evidence.evidence_models(
                    X0, U0, problem.V0, True, wqr=problem.window_qr()))
                verdict = replace(v, reason=(
                    f"offset=False, but the window holds a constant term (Wald statistic "
                    f"{stat:.3g} for c = 0, level 1e-3; pass offset=True or 'auto'), so the "
                    f"gain is judged on models with it: {v.reason}"))
        if verdict.suspect and ans.status.ok:
            ans.status, ans.message = Status.SUSPECT, verdict.reason
        elif ans.status.ok:
            ans.message = f"{ans.message}; {verdict.reason}"
    return lam, float(np.linalg.cond(V)), verdict


_TERMS = {"1": "c", "t": "d k / N", "t2": "e (k / N)^2"}
"""The deterministic terms of the models (:func:`ddpp_opt.evidence.terms_of`) in messages (the
steps ``"s<i>"``: ``c_<i> [k >= k_<i>]``)."""


def _form(level: evidence.Offset) -> str:
    """The model structure ``A x + B u + ...`` of an offset level or terms (messages)."""
    return " + ".join(["A x", "B u"] + [_TERMS.get(t, f"c_{t[1:]} [k >= k_{t[1:]}]")
                                        for t in evidence.terms_of(level)])


def _judged_on(problem: IdentityProblem, tested: tuple[str | None] | None
               ) -> tuple[evidence.Offset, Any, str | None, list[str]]:
    """``(level, wqr, drifts, notes)``: the offset level (or terms) of the verdict's models and
    their window factor. The problem's own, or 2 when the window drifts (:func:`drift`;
    ``tested``: its result when ``offset="auto"`` ran it), or 3 when a trend is in play (fitted
    or found) and the drift is not linear (:func:`~ddpp_opt.structure.curvature`, on the factor
    with the column ``(k / N)^2`` added, only then); and the steps of the constant that
    :func:`~ddpp_opt.structure.steps_in` finds, on the factor with their columns. ``notes`` say
    what these tests found."""
    X0, U0 = problem.raw  # type: ignore[misc]
    wqr = problem.window_qr()
    drifts = (None if problem.offset >= 2 else drift(X0, U0, problem.offset, wqr)
              if tested is None else tested[0])
    level: evidence.Offset = 2 if drifts else problem.offset
    notes: list[str] = []
    if wqr is None:
        return level, wqr, drifts, notes
    if level == 2:
        curved = wqr.with_curve(X0, U0, problem.V0)
        bend = curvature(X0, U0, curved)
        if bend is not None:
            level, wqr = 3, curved
            notes.append(bend)
    if problem.steps:  # the fitted steps (the factor has their columns), then any further
        level = (*evidence.terms_of(level), *step_names(len(problem.steps)))
    level, wqr, found = steps_in(X0, U0, problem.V0, wqr, level)
    return level, wqr, drifts, notes + found


def _assemble(problem: IdentityProblem, form: Formulation, backend: str, sol: Solution,
              call: _Call, setup: float, t0: float, poles: np.ndarray,
              scaling: Scaling | None, realization: str, info: dict[str, Any],
              tested: tuple[str | None] | None = None) -> Placement:
    """The Placement of a solution: recovery, checks, equilibrium, the user's units
    (``tested``: the drift test's result when ``offset="auto"`` ran it)."""
    n, m = problem.n, problem.m
    info = {**info, **sol.info}
    ans = _from_solution(problem, sol, call.t_cond_max, info)
    c, d, x_eq, u_eq = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(m)
    cond_V, verdict, lam = np.nan, None, None
    if ans.status.ok:
        lam, cond_V, verdict = _check_gain(problem, form, ans, poles, call.verify,
                                           call.offset is False, tested)
        c, d, x_eq, u_eq = _equilibrium(problem, ans.A, ans.B, ans.F, sol.info)
    if not (ans.status.ok or ans.status is Status.SUSPECT):
        ans.F, ans.A, ans.B = (np.full((m, n), np.nan), np.full((n, n), np.nan),
                               np.full((n, m), np.nan))
        if problem.offset:
            c, x_eq, u_eq = np.full(n, np.nan), np.full(n, np.nan), np.full(m, np.nan)
            d = np.full(n, np.nan) if problem.offset == 2 else d
    if lam is not None:  # status ok or suspect since: A, B, F unchanged
        identified = lam
    elif np.isfinite(ans.A).all() and np.isfinite(ans.F).all():
        identified = np.linalg.eigvals(ans.A + ans.B @ ans.F)
    else:
        identified = np.full(n, np.nan + 0j)
    F, A, B = ans.F, ans.A, ans.B
    if scaling is not None:
        F = scaling.gain(F)
        A, B = scaling.model(A, B)
        c, d, x_eq = scaling.states(c), scaling.states(d), scaling.states(x_eq)
        u_eq = scaling.inputs(u_eq)
    timings = Timings(setup=setup + sol.setup, solve=sol.solve,
                      total=time.perf_counter() - t0)
    window = (int(call.start), problem.raw[1].shape[1] if problem.raw else 0)
    return Placement(
        F=F, A=A, B=B, T=ans.T, eta=ans.eta, poles=identified, target=problem.target,
        status=ans.status, message=ans.message, residual=ans.residual, rank=problem.rank,
        rank_needed=n + m, cond_X=ans.cond_X, cond_T=ans.cond_T,
        family_dim=problem.family_dim, method=form.name, backend=backend, formulation=form,
        prefilter=problem.prefilter, window=window, timings=timings, info=info,
        offset=(False, True, "trend")[problem.offset], c=c, d=d, x_eq=x_eq, u_eq=u_eq,
        scaling=scaling, realization=realization, cond_V=cond_V, verdict=verdict)


def _equilibrium(problem: IdentityProblem, A: np.ndarray, B: np.ndarray, F: np.ndarray,
                 sol_info: dict[str, Any]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(c, d, x*, u*)``: c and d (the formulation's, ``sol_info["c"]`` / ``["d"]``, else the
    least-squares fit of ``c + d k / N`` (d = 0 without the trend; with steps of the constant,
    c at the end of the window: c plus every step) to the one-step residual of the raw window)
    and the equilibrium ``x* = (A + B F) x* + c + d``, ``u* = F x*`` of the
    identified closed loop (the constant at k = N, the end of the window; d = 0 without the
    trend)."""
    n = problem.n
    c, d = sol_info.get("c"), sol_info.get("d", np.zeros(n))
    if not problem.offset:
        return np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(problem.m)
    if c is None:  # the least-squares fit of the terms to the equation error (eiv's start)
        from .regression.eiv_structured import initial_terms
        from .terms import term_rows

        X0, U0 = problem.raw  # type: ignore[misc]
        if problem.steps:  # the constant at the end of the window: c + the steps' c_i
            rows = term_rows(U0.shape[1], problem.offset, problem.steps)
            E = X0[:, 1:] - A @ X0[:, :-1] - B @ U0
            C = np.linalg.lstsq(rows.T, E.T, rcond=None)[0].T
            C = np.column_stack([C[:, 0] + C[:, problem.offset:].sum(axis=1), C[:, 1:]])
        else:
            C = initial_terms(X0, U0, A, B, problem.offset)
        c, d = C[:, 0], (C[:, 1] if problem.offset == 2 else d)
    c, d = np.asarray(c, float), np.asarray(d, float)
    try:
        x_eq = np.linalg.solve(np.eye(n) - A - B @ F, c + d)
    except np.linalg.LinAlgError:
        x_eq = np.full(n, np.nan)
    return c, d, x_eq, F @ x_eq

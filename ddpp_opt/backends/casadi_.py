"""CasADi/IPOPT backend: quiet IPOPT, one status map, a solver cache and setup/solve timings.

A formulation describes its NLP with a *builder* (a function returning a ``casadi.nlpsol``
Function whose data enter as the parameter ``p``) and a cache *key* naming everything the
built solver depends on (formulation name and configuration, problem sizes, sparsity). The
first :func:`get_solver` call for a key builds the solver (symbolic setup, sparsity of the
exact Hessian and Jacobian, IPOPT application); later calls with the same key reuse it, so a
Monte Carlo study or a sliding-window update pays the build once per problem size.

It registers the casadi solver of TLS problems (:func:`solve_tls_subspace`); the EIV one is
:func:`ddpp_opt.regression.eiv.solve_eiv_casadi`. CasADi is imported only when a solver is
built or called: ``import ddpp_opt`` does not import
it.
"""

from __future__ import annotations

import threading
import time
import warnings
from collections import OrderedDict
from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np

from ..errors import InaccurateSolutionWarning, SolverError
from ..regression.base import Solution
from ..regression.kinds import TLSSubspace
from ..regression.registry import Kind, register_solver
from ..result import Status

__all__ = [
    "IPOPT_STATUS",
    "NLPResult",
    "cache_info",
    "casadi",
    "clear_cache",
    "get_solver",
    "ipopt_options",
    "map_status",
    "solve_nlp",
    "solve_tls_subspace",
]

IPOPT_STATUS: dict[str, Status] = {
    "Solve_Succeeded": Status.OPTIMAL,
    "Solved_To_Acceptable_Level": Status.INACCURATE,
    "Infeasible_Problem_Detected": Status.INFEASIBLE,
    "Maximum_Iterations_Exceeded": Status.MAX_ITER,
    "Maximum_CpuTime_Exceeded": Status.MAX_ITER,
    "Maximum_WallTime_Exceeded": Status.MAX_ITER,
}
"""IPOPT's ``return_status`` -> :class:`Status`; every other status is ``SOLVER_ERROR``."""

CACHE_SIZE = 32
_CACHE: OrderedDict[Hashable, Any] = OrderedDict()
_COUNTS = {"builds": 0, "hits": 0}
_LOCK = threading.RLock()  # one build or solve at a time (a solver's stats belong to its call)


def casadi() -> ModuleType:
    """Import and return CasADi (lazily).

    Raises
    ------
    SolverError
        CasADi is not installed.
    """
    try:
        import casadi as ca
    except ImportError as exc:  # pragma: no cover - casadi is a dependency
        raise SolverError("backend: 'casadi' needs the casadi package (pip install casadi)"
                          ) from exc
    return ca


def ipopt_options(tol: float = 1e-8, max_iter: int = 200, **extra: Any) -> dict[str, Any]:
    """Options of a quiet IPOPT with exact Hessians (nothing is printed on stdout).

    ``print_time: False``, ``ipopt.print_level: 0``, ``ipopt.sb: "yes"`` (no banner),
    ``show_eval_warnings: False`` (no CasADi warnings on NaN evaluations: IPOPT reports
    them as a status instead); ``extra`` adds or overrides ``ipopt.*`` options.
    """
    opts: dict[str, Any] = {
        "print_time": False,
        "show_eval_warnings": False,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.tol": float(tol),
        "ipopt.max_iter": int(max_iter),
    }
    opts.update({f"ipopt.{k}": v for k, v in extra.items()})
    return opts


def map_status(return_status: str) -> Status:
    """Map IPOPT's ``return_status`` onto :class:`Status` (see :data:`IPOPT_STATUS`)."""
    return IPOPT_STATUS.get(return_status, Status.SOLVER_ERROR)


def get_solver(key: Hashable, build: Callable[[], Any]) -> tuple[Any, float, bool]:
    """Return the solver cached under ``key``, building it with ``build()`` on a miss.

    Returns
    -------
    solver : casadi.Function
    seconds : float
        Wall time of the build or of the cache look-up.
    built : bool
        True when the solver was built by this call.
    """
    t0 = time.perf_counter()
    with _LOCK:
        if key in _CACHE:
            _CACHE.move_to_end(key)
            _COUNTS["hits"] += 1
            return _CACHE[key], time.perf_counter() - t0, False
        solver = build()
        _CACHE[key] = solver
        _COUNTS["builds"] += 1
        while len(_CACHE) > CACHE_SIZE:
            _CACHE.popitem(last=False)
    return solver, time.perf_counter() - t0, True


def cache_info() -> dict[str, int]:
    """``{"builds", "hits", "size"}`` of the solver cache (builds and hits since start)."""
    return {**_COUNTS, "size": len(_CACHE)}


def clear_cache() -> None:
    """Drop every cached solver (the counters are kept)."""
    _CACHE.clear()


@dataclass(frozen=True)
class NLPResult:
    """One IPOPT solve.

    Attributes
    ----------
    x : ndarray
        The primal solution (the last iterate when the solve failed).
    lam_g : ndarray
        Constraint multipliers (for a warm start of a later solve).
    f : float
        Objective value.
    status : Status
    message : str
        ``"ipopt: <return_status>"``.
    seconds : float
        Wall time of the solver call.
    info : dict
        ``return_status``, ``iterations``.
    """

    x: np.ndarray
    lam_g: np.ndarray
    f: float
    status: Status
    message: str
    seconds: float
    info: dict[str, Any] = field(default_factory=dict)


def solve_nlp(solver: Any, x0: np.ndarray, p: np.ndarray, lbg: Any = 0.0, ubg: Any = 0.0,
              lam_g0: np.ndarray | None = None) -> NLPResult:
    """Call a cached IPOPT solver and map its status.

    Non-finite ``x0`` or ``p`` give ``Status.SOLVER_ERROR`` without calling IPOPT.

    Warns
    -----
    InaccurateSolutionWarning
        IPOPT stopped at its acceptable (looser) tolerance.
    """
    x0, p = np.asarray(x0, float), np.asarray(p, float)
    if not (np.isfinite(x0).all() and np.isfinite(p).all()):
        return NLPResult(x0, np.zeros(0), np.nan, Status.SOLVER_ERROR,
                         "ipopt: not called, the initial point or the data are not finite", 0.0)
    args: dict[str, Any] = {"x0": x0, "p": p, "lbg": lbg, "ubg": ubg}
    if lam_g0 is not None:
        args["lam_g0"] = lam_g0
    t0 = time.perf_counter()
    with _LOCK:
        try:
            res = solver(**args)
        except RuntimeError as exc:  # a CasADi evaluation error
            raise SolverError(f"ipopt: the solver failed: {exc}") from exc
        seconds = time.perf_counter() - t0
        stats = solver.stats()
    native = str(stats.get("return_status", "unknown"))
    status = map_status(native)
    if status is Status.INACCURATE:
        warnings.warn(f"ipopt stopped at an acceptable, not the requested, tolerance ({native})",
                      InaccurateSolutionWarning, stacklevel=3)
    info = {"return_status": native, "iterations": int(stats.get("iter_count", -1))}
    return NLPResult(np.asarray(res["x"]).ravel(), np.asarray(res["lam_g"]).ravel(),
                     float(res["f"]), status, f"ipopt: {native}", seconds, info)


# ------------------------------------------------------------------ the registered solvers

TLS_IPOPT_TOL = 1e-10
"""IPOPT tolerance of the TLS solver, on the whitened quotient scaled to 1 at the start."""


def _sphere_solver(p: int, d: int) -> Any:
    """IPOPT for ``max_z c0 ||M z||^2 - c1 ||Q^T z||^2`` s.t. ``z^T z = 1``.

    The parameter is ``(vec M, vec Q, c0, c1)`` with M ``(p+1) x (p+1)`` and Q ``(p+1) x d``.
    """
    ca = casadi()
    z = ca.SX.sym("z", p + 1)
    M = ca.SX.sym("M", p + 1, p + 1)
    Q = ca.SX.sym("Q", p + 1, d)
    c = ca.SX.sym("c", 2)
    f = -c[0] * ca.sumsqr(ca.mtimes(M, z)) + c[1] * ca.sumsqr(ca.mtimes(Q.T, z))
    nlp = {"x": z, "p": ca.vertcat(ca.vec(M), ca.vec(Q), c), "f": f, "g": ca.sumsqr(z)}
    return ca.nlpsol("tls", "ipopt", nlp, ipopt_options(tol=TLS_IPOPT_TOL, max_iter=100))


@register_solver(Kind.TLS_SUBSPACE, "casadi")
def solve_tls_subspace(posed: TLSSubspace, options: Mapping[str, Any]) -> Solution:
    """Minimise the reduced TLS objective with IPOPT (exact Hessian), started from LS.

    The constrained problem ``min ||[dX dU]||_F^2`` s.t. ``(X + dX) eta = U + dU`` is
    minimised over ``dX, dU`` in closed form, which leaves the Rayleigh quotient
    ``||R w||^2 / ||w||^2`` of the compressed factor R over ``w = [eta; -1]``. IPOPT works
    on it in the whitened variable ``z = R w / ||R w||``: ``max ||R^-1 z||^2`` s.t.
    ``||z|| = 1``, where the LS solution is ``z = e_(p+1)`` (the start). Whitening keeps the
    stopping test relative to the singular-value gaps; on the plain quotient the gradient
    carries ``cond(R)^2`` rounding and IPOPT stalls (``Search_Direction_Becomes_Too_Small``).
    ``R^-1`` is formed from ``R + tau sign(diag R)`` with ``tau = 10 eps ||R||_F``, a
    perturbation at the rounding level of the SVD itself, so that exactly consistent
    (noiseless) data, where R is singular, need no special case.

    With a family (d > 0) the d + 1 smallest right singular vectors are needed: they are
    found one after another, each vector already found being deflated by a penalty
    ``c1 (q^T z)^2`` larger than any value of the objective; the member is then chosen as
    in the numpy solver (:func:`~ddpp_opt.backends.numpy_.tls_from_subspace`).
    """
    import scipy.linalg

    from .numpy_ import tls_from_subspace

    t0 = time.perf_counter()
    problem = posed.problem
    p, d, R = problem.p, problem.family_dim, problem.R
    tau = 10 * np.finfo(float).eps * max(float(np.linalg.norm(R)), np.finfo(float).tiny)
    sign = np.where(np.diag(R) < 0, -1.0, 1.0)
    M = scipy.linalg.solve_triangular(R + tau * np.diag(sign), np.eye(p + 1))
    solver, _, built = get_solver(("tls", p, d), lambda: _sphere_solver(p, d))
    setup = time.perf_counter() - t0
    shift = 2.0 * float(np.sum(M**2))  # > max ||M z||^2: deflated directions never win
    zs: list[np.ndarray] = []
    runs = []
    for j in range(d + 1):
        Q = np.column_stack(zs + [np.zeros(p + 1)] * (d - j)) if d else np.zeros((p + 1, 0))
        z0 = np.eye(p + 1)[-1] if j == 0 else np.ones(p + 1)  # LS, then a generic start
        z0 = z0 - Q @ (Q.T @ z0)
        z0 /= np.linalg.norm(z0)
        c0 = 1.0 / float(np.sum((M @ z0) ** 2))
        par = np.concatenate([M.ravel("F"), Q.ravel("F"), [c0, c0 * shift]])
        runs.append(solve_nlp(solver, z0, par, 1.0, 1.0))
        zs.append(runs[-1].x / np.linalg.norm(runs[-1].x))
    worst = max(runs, key=lambda r: list(Status).index(r.status))
    info = {"iterations": sum(r.info.get("iterations", 0) for r in runs),
            "return_status": worst.info.get("return_status", "unknown"), "cached": not built}
    sol = Solution(None, worst.status, worst.message)
    if worst.status.ok:
        W = M @ np.column_stack(zs[::-1])  # in the order of the SVD: smallest last
        sol = tls_from_subspace(W / np.linalg.norm(W, axis=0), problem)
        if sol.status.ok:
            sol = Solution(sol.eta, worst.status, worst.message)
    return Solution(sol.eta, sol.status, sol.message, setup=setup,
                    solve=time.perf_counter() - t0 - setup, info=info)

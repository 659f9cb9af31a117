"""CasADi/IPOPT backend: quiet IPOPT, one status map, a solver cache and setup/solve timings.

A formulation describes its NLP with a *builder* (a function returning a ``casadi.nlpsol``
Function whose data enter as the parameter ``p``) and a cache *key* naming everything the
built solver depends on (formulation name and configuration, problem sizes, sparsity). The
first :func:`get_solver` call for a key builds the solver (symbolic setup, sparsity of the
exact Hessian and Jacobian, IPOPT application); later calls with the same key reuse it, so a
Monte Carlo study or a sliding-window update pays the build once per problem size.

CasADi is imported only when a solver is built or called: ``import ddpp_opt`` does not import
it.
"""

from __future__ import annotations

import threading
import time
import warnings
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np

from ..errors import InaccurateSolutionWarning, SolverError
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

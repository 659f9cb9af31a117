"""CVXPY backend: least-squares problems compiled once (DPP) and re-solved for each window.

Every CVXPY formulation of ddpp_opt is the *compressed* problem

.. math::

    \\min_y \\|A y - b\\|^2 \\quad \\text{s.t.} \\quad |E_F y| \\le f_{max},\\;
    \\|F(y)\\| \\le f_{norm,max},\\; M + M^T \\succeq 2 \\epsilon I,\\;
    \\sigma_{max}(M) \\le t_{max}, \\quad M = \\mathrm{reshape}(G y + g)

(each constraint optional), where A has as few rows as the R factor of ``[X U]``
(:attr:`~ddpp_opt.identity.IdentityProblem.R`): the solver sees p = (n + m) n unknowns and
about p rows instead of the n N rows of (1.17). Every number that depends on the data
(A, b, the maps E_F and G, the bounds) is a ``cvxpy.Parameter`` multiplied by the variable
(parameter-affine times parameter-free), so the problem is DPP: it is built and compiled once
per :class:`Structure` and solver, cached, and a new window only assigns Parameter values.
(A Kronecker product ``cp.kron(Parameter, ...)`` would not be DPP; the Kronecker maps are
formed in numpy and enter as one Parameter matrix.)

``import ddpp_opt`` does not import CVXPY; it is imported on the first solve.
"""

from __future__ import annotations

import functools
import importlib.util
import threading
import time
import warnings
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InaccurateSolutionWarning, InvalidParameterError, SolverError
from ..result import Status

__all__ = [
    "SOLVERS", "STATUS_MAP", "Structure", "LsqResult", "installed_solvers", "check_solver",
    "pick_solver", "solve_lsq", "cache_info", "clear_cache",
]

SOLVERS: dict[str, tuple[str, frozenset[str]]] = {
    # name: (python module, problem classes it solves); the order is the default preference
    "CLARABEL": ("clarabel", frozenset({"qp", "socp", "sdp"})),
    "SCS": ("scs", frozenset({"qp", "socp", "sdp"})),
    "ECOS": ("ecos", frozenset({"qp", "socp"})),
    "OSQP": ("osqp", frozenset({"qp"})),
}
"""The solvers ddpp_opt selects from (``solver=``), with what each can solve."""

SOLVER_OPTIONS: dict[str, dict[str, Any]] = {
    "CLARABEL": {},  # interior point; defaults tol_gap_abs = tol_gap_rel = tol_feas = 1e-8
    "SCS": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 100_000},
    "ECOS": {},  # defaults (not installed where this was developed: untested)
    "OSQP": {"eps_abs": 1e-8, "eps_rel": 1e-8, "max_iter": 50_000},  # CVXPY turns polishing on
}

STATUS_MAP: dict[str, Status] = {
    "optimal": Status.OPTIMAL,
    "optimal_inaccurate": Status.INACCURATE,
    "infeasible": Status.INFEASIBLE,
    "infeasible_inaccurate": Status.INFEASIBLE,
    "infeasible_or_unbounded": Status.INFEASIBLE,  # the objectives here are bounded below
    "unbounded": Status.UNBOUNDED,
    "unbounded_inaccurate": Status.UNBOUNDED,
    "user_limit": Status.MAX_ITER,
    "solver_error": Status.SOLVER_ERROR,
}
"""CVXPY's status strings onto :class:`~ddpp_opt.result.Status`."""

_CVXPY_NOISE = ("Solution may be inaccurate", r"\s*The problem is either infeasible or unbounded")
"""CVXPY's own warnings for statuses that :func:`solve_lsq` reports itself (regexes)."""


@functools.lru_cache(maxsize=1)
def installed_solvers() -> tuple[str, ...]:
    """The solvers of :data:`SOLVERS` that are installed (found without importing CVXPY)."""
    if importlib.util.find_spec("cvxpy") is None:
        return ()
    return tuple(name for name, (module, _) in SOLVERS.items()
                 if importlib.util.find_spec(module) is not None)


def check_solver(solver: str | None) -> str | None:
    """Validate a ``solver=`` option: None (choose automatically) or an installed solver.

    The name is case-insensitive and returned upper-case.

    Raises
    ------
    InvalidParameterError
        Unknown or uninstalled solver; the message lists the installed ones.
    """
    if solver is None:
        return None
    installed = installed_solvers()
    name = solver.upper() if isinstance(solver, str) else solver
    if name not in installed:
        known = "" if name in SOLVERS else f"known: {', '.join(SOLVERS)}; "
        raise InvalidParameterError(
            f"solver: unknown or uninstalled solver {solver!r}; {known}installed: "
            f"{', '.join(installed) if installed else '(none: pip install cvxpy clarabel)'}")
    return name


@dataclass(frozen=True)
class Structure:
    """What fixes a compiled problem: sizes and which constraints are present.

    Attributes
    ----------
    rows, cols : int
        Shape of A (cols = number of unknowns y).
    n, m : int
        States and inputs (shapes of F and of the LMI).
    f_box : bool
        ``|E_F y| <= f_max`` elementwise.
    f_norm : str
        ``""`` (none), ``"fro"`` (``||vec F||_2``, a second-order cone) or ``"spectral"``
        (``sigma_max(F)``, an LMI; the same cone as ``"fro"`` when m = 1).
    lmi : bool
        ``M + M^T >= 2 eps I`` with ``M = reshape(G y + g, (n, n))``.
    t_max : bool
        ``sigma_max(M) <= t_max`` (only with ``lmi``).
    """

    rows: int
    cols: int
    n: int
    m: int
    f_box: bool = False
    f_norm: str = ""
    lmi: bool = False
    t_max: bool = False

    @property
    def kind(self) -> str:
        """The problem class: ``"qp"``, ``"socp"`` or ``"sdp"``."""
        if self.lmi or (self.f_norm == "spectral" and self.m > 1):
            return "sdp"
        return "socp" if self.f_norm else "qp"


@dataclass
class _Compiled:
    problem: Any
    y: Any
    params: dict[str, Any]
    lock: threading.Lock
    direct: _Direct | None = None  # the Clarabel fast path, once verified
    checked: bool = False  # whether the fast path was tried


class _Direct:
    """Clarabel called directly on the data CVXPY compiled: the re-solve fast path.

    ``Problem.solve`` on a cached DPP problem still spends about 1 ms of this project's
    machine per call in generic Python (``apply_parameters`` builds and slices SciPy sparse
    matrices; the solving chain converts the data and inverts the solution) for a solver call
    of about 0.2 ms. This class keeps CVXPY's compiled parameter-to-data map (the reduced
    tensors of its ``ParamConeProg``: data = tensor @ [parameter values; 1]) with its fixed
    sparsity pattern, and calls Clarabel with CVXPY's own cone list and settings
    (``dims_to_solver_cones``, ``CLARABEL.parse_solver_opts``) and status map. It is used
    only after :meth:`matches` has confirmed, for the first window, that the data equal what
    ``Problem.get_problem_data`` produces; anything unexpected (another CVXPY version, a
    reduction that renames parameters) leaves the standard path in place.
    """

    def __init__(self, problem: Any, y: Any, params: dict[str, Any], opts: dict[str, Any]):
        from cvxpy.reductions.solvers.conic_solvers import clarabel_conif as conif

        data = problem.get_problem_data("CLARABEL", solver_opts=opts)[0]
        prog = data["param_prob"]
        self.prog, self.data = prog, data
        self.ids = {name: par.id for name, par in params.items()}
        self.params = {par.id: par for par in params.values()}
        self.cones = conif.dims_to_solver_cones(data["dims"])
        self.settings = conif.CLARABEL.parse_solver_opts(False, dict(opts))
        self.status_map = conif.CLARABEL.STATUS_MAP
        start = prog.var_id_to_col[y.id]
        self.y = slice(start, start + y.size)
        self.nx = prog.x.size
        prog.reduced_A.cache()
        self.A = prog.reduced_A.reduced_mat, *prog.reduced_A.problem_data_index
        self.P = None
        if prog.P is not None:
            rP = prog.reduced_P
            rP.cache()
            mat, (indices, indptr, shape) = rP.reduced_mat, rP.problem_data_index
            cols = np.repeat(np.arange(shape[1]), np.diff(indptr))
            keep = indices <= cols  # the upper triangle, as the CVXPY interface passes it
            self.P = (mat[keep], indices[keep],
                      np.concatenate([[0], np.cumsum(np.bincount(cols[keep],
                                                                 minlength=shape[1]))]), shape)

    def _vector(self, values: dict[str, Any]) -> np.ndarray:
        from cvxpy.cvxcore.python import canonInterface

        by_id = {self.ids[k]: np.asarray(v, dtype=float) for k, v in values.items()}

        def value(pid: int) -> np.ndarray:  # not given: the Parameter's value, as Problem.solve
            return by_id[pid] if pid in by_id else np.asarray(self.params[pid].value, float)

        prog = self.prog
        return canonInterface.get_parameter_vector(
            prog.total_param_size, prog.param_id_to_col, prog.param_id_to_size, value)

    def problem_data(self, values: dict[str, Any]) -> tuple[Any, np.ndarray, Any, np.ndarray]:
        """``(P_upper, q, A, b)`` in Clarabel's form for the given Parameter values."""
        import scipy.sparse as sp

        vec = self._vector(values)
        q = np.asarray(self.prog.q @ vec).ravel()[: self.nx]
        mat, indices, indptr, shape = self.A
        vals = mat @ vec
        split = indptr[-2]  # the last column of the stuffed matrix is the offset b
        A = sp.csc_array((-vals[:split], indices[:split], indptr[:-1]),
                         shape=(shape[0], shape[1] - 1))
        b = np.zeros(shape[0])
        b[indices[split:]] = vals[split:]
        if self.P is None:
            P = sp.csc_array((self.nx, self.nx))
        else:
            mat, indices, indptr, shape = self.P
            P = sp.csc_array((mat @ vec, indices, indptr), shape=shape)
        return P, q, A, b

    def matches(self, values: dict[str, Any]) -> bool:
        """Whether :meth:`problem_data` reproduces CVXPY's own data for these values."""
        ref = self.data  # compiled for the same values (the first window)
        P, q, A, b = self.problem_data(values)
        import scipy.sparse as sp

        def same(a: Any, r: Any) -> bool:
            a = a.toarray() if sp.issparse(a) else np.asarray(a)
            r = r.toarray() if sp.issparse(r) else np.asarray(r)
            return a.shape == r.shape and np.allclose(a, r, rtol=1e-13, atol=0)

        return (same(q, ref["c"]) and same(A, ref["A"]) and same(b, ref["b"])
                and same(P, sp.triu(ref["P"]) if "P" in ref else sp.csc_array(P.shape)))

    def solve(self, values: dict[str, Any]) -> tuple[Any, float]:
        """Clarabel's result for the given values and the seconds spent before the call."""
        import clarabel

        t0 = time.perf_counter()
        data = self.problem_data(values)
        t1 = time.perf_counter()
        return clarabel.DefaultSolver(*data, self.cones, self.settings).solve(), t1 - t0


@dataclass(frozen=True)
class LsqResult:
    """Outcome of :func:`solve_lsq`.

    Attributes
    ----------
    y : ndarray or None
        The unknowns (None unless the status is ok).
    status : Status
    message : str
    setup, solve : float
        Seconds: building the problem (first time only), assigning Parameters and CVXPY's
        compilation (``problem.compilation_time``) / the solver call including its interface.
    info : dict
        ``solver``, ``iterations``, ``solver_time`` (as reported by the solver) and
        ``compiled`` (True when this call built and compiled the problem).
    """

    y: np.ndarray | None
    status: Status
    message: str
    setup: float
    solve: float
    info: dict[str, Any]


_CACHE: OrderedDict[tuple[Structure, str], _Compiled] = OrderedDict()
_CACHE_LOCK = threading.Lock()
_CACHE_SIZE = 64
_BUILDS = 0


def cache_info() -> dict[str, int]:
    """``{"size": cached problems, "builds": problems built since import}``."""
    return {"size": len(_CACHE), "builds": _BUILDS}


def clear_cache() -> None:
    """Forget all compiled problems (the next solve of each structure compiles again)."""
    with _CACHE_LOCK:
        _CACHE.clear()


def _build(s: Structure) -> _Compiled:
    import cvxpy as cp

    y = cp.Variable(s.cols, name="y")
    P: dict[str, Any] = {"A": cp.Parameter((s.rows, s.cols), name="A"),
                         "b": cp.Parameter(s.rows, name="b")}
    cons = []
    if s.f_box or s.f_norm:
        P["EF"] = cp.Parameter((s.m * s.n, s.cols), name="EF")
        f = P["EF"] @ y  # vec(F), row-major
    if s.f_box:
        P["f_max"] = cp.Parameter(nonneg=True, name="f_max")
        cons.append(cp.abs(f) <= P["f_max"])
    if s.f_norm:
        P["f_norm_max"] = cp.Parameter(nonneg=True, name="f_norm_max")
        if s.f_norm == "spectral" and s.m > 1:
            cons.append(cp.sigma_max(cp.reshape(f, (s.m, s.n), order="C")) <= P["f_norm_max"])
        else:
            cons.append(cp.norm(f, 2) <= P["f_norm_max"])
    if s.lmi:
        P["G"] = cp.Parameter((s.n * s.n, s.cols), name="G")
        P["g"] = cp.Parameter(s.n * s.n, name="g")
        P["eps"] = cp.Parameter(nonneg=True, name="eps")
        M = cp.reshape(P["G"] @ y + P["g"], (s.n, s.n), order="C")
        cons.append(M + M.T >> 2 * P["eps"] * np.eye(s.n))
        if s.t_max:
            P["t_max"] = cp.Parameter(nonneg=True, name="t_max")
            cons.append(cp.sigma_max(M) <= P["t_max"])
    problem = cp.Problem(cp.Minimize(cp.sum_squares(P["A"] @ y - P["b"])), cons)
    if not problem.is_dpp():  # an internal invariant, not an input check
        raise SolverError(f"internal: the CVXPY problem for {s} is not DPP")
    return _Compiled(problem, y, P, threading.Lock())


def _compiled(s: Structure, solver: str) -> tuple[_Compiled, bool]:
    global _BUILDS
    key = (s, solver)
    with _CACHE_LOCK:
        entry = _CACHE.get(key)
        if entry is not None:
            _CACHE.move_to_end(key)
            return entry, False
    entry = _build(s)
    with _CACHE_LOCK:
        _BUILDS += 1
        _CACHE[key] = entry
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return entry, True


def _try_direct(entry: _Compiled, values: dict[str, Any]) -> _Direct | None:
    """The verified fast path for ``entry`` (just solved with ``values``), or None."""
    try:
        direct = _Direct(entry.problem, entry.y, entry.params, SOLVER_OPTIONS["CLARABEL"])
        return direct if direct.matches(values) else None
    except Exception:  # noqa: BLE001 - CVXPY internals differ: keep the standard path
        return None


def pick_solver(solver: str | None, s: Structure) -> str:
    """The solver to use: ``solver`` if it can solve ``s``, else the first capable installed.

    Raises
    ------
    InvalidParameterError
        The requested solver cannot solve this class of problem, or none installed can.
    """
    capable = [name for name in installed_solvers() if s.kind in SOLVERS[name][1]]
    if solver is None:
        if not capable:
            raise InvalidParameterError(
                f"solver: no installed solver handles this {s.kind.upper()} (installed: "
                f"{', '.join(installed_solvers()) or 'none'}); pip install clarabel")
        return capable[0]
    if solver not in capable:
        raise InvalidParameterError(
            f"solver: {solver} cannot solve this problem (a {s.kind.upper()}); use one of "
            f"{', '.join(capable) if capable else '(none installed)'}")
    return solver


def solve_lsq(s: Structure, values: dict[str, Any], solver: str | None = None) -> LsqResult:
    """Solve the compressed problem of structure ``s`` for the given Parameter values.

    Parameters
    ----------
    s : Structure
    values : dict
        Parameter name -> value (``A``, ``b`` and those of the constraints present).
    solver : str, optional
        As validated by :func:`check_solver`; None picks the first capable installed solver
        (Clarabel).

    Returns
    -------
    LsqResult

    Raises
    ------
    InvalidParameterError
        The solver cannot solve this problem class.
    SolverError
        The solver crashed (``cvxpy.error.SolverError``).

    Warns
    -----
    InaccurateSolutionWarning
        The solver reports reduced accuracy (status ``INACCURATE``).
    """
    import cvxpy as cp

    t0 = time.perf_counter()
    solver = pick_solver(solver, s)
    entry, built = _compiled(s, solver)
    with entry.lock:
        direct, extra = entry.direct is not None, 0.0
        if entry.direct is not None:  # re-solve: Clarabel on the cached compiled data
            try:
                result, prep = entry.direct.solve(values)
            except Exception as exc:  # Clarabel raises plain Python errors on bad data
                raise SolverError(
                    f"solver: {solver} failed on this {s.kind.upper()} ({exc}); try "
                    f"another solver= ({', '.join(installed_solvers())})") from exc
            t1, t2 = t0 + prep, time.perf_counter()
            raw = entry.direct.status_map.get(str(result.status), "solver_error")
            status = STATUS_MAP.get(raw, Status.SOLVER_ERROR)
            y = np.array(result.x, dtype=float)[entry.direct.y] if status.ok else None
            iterations, solver_time, compile_time = result.iterations, result.solve_time, 0.0
        else:
            for name, value in values.items():
                entry.params[name].value = value
            prob = entry.problem
            t1 = time.perf_counter()
            with warnings.catch_warnings():
                for text in _CVXPY_NOISE:  # reported through the status (and our own warning)
                    warnings.filterwarnings("ignore", message=text)
                try:
                    prob.solve(solver=solver, **SOLVER_OPTIONS[solver])
                except cp.error.SolverError as exc:
                    raise SolverError(
                        f"solver: {solver} failed on this {s.kind.upper()} ({exc}); try "
                        f"another solver= ({', '.join(installed_solvers())})") from exc
            t2 = time.perf_counter()
            compile_time = float(prob.compilation_time or 0.0)
            raw = prob.status
            status = STATUS_MAP.get(raw, Status.SOLVER_ERROR)
            y = np.array(entry.y.value, dtype=float) if status.ok else None
            iterations, solver_time = prob.solver_stats.num_iters, prob.solver_stats.solve_time
            if solver == "CLARABEL" and status.ok and not entry.checked:
                entry.checked = True
                entry.direct = _try_direct(entry, values)
                extra = time.perf_counter() - t2  # part of the first solve's setup
        info = {"solver": solver, "iterations": iterations, "solver_time": solver_time,
                "compiled": built, "direct": direct}
    message = {
        Status.OPTIMAL: f"solved ({solver}, {iterations} iterations)",
        Status.INACCURATE: f"solved with reduced accuracy ({solver}: {raw})",
        Status.INFEASIBLE: f"the constraints cannot be met ({solver}: {raw})",
        Status.UNBOUNDED: f"the problem is unbounded ({solver}: {raw})",
        Status.MAX_ITER: f"{solver} stopped at its iteration or time limit ({raw})",
    }.get(status, f"{solver} failed ({raw})")
    if status is Status.INACCURATE:
        warnings.warn(f"{solver} reports an inaccurate solution ({raw}); check the result or "
                      f"try another solver=", InaccurateSolutionWarning, stacklevel=2)
    return LsqResult(y, status, message, (t1 - t0) + compile_time + extra,
                     (t2 - t1) - compile_time, info)

"""CVXPY backend: the compressed least-squares problems, on Clarabel directly or through CVXPY.

Every CVXPY formulation of ddpp_opt is the *compressed* problem

.. math::

    \\min_y \\|A y - b\\|^2 \\quad \\text{s.t.} \\quad |E_F y| \\le f_{max},\\;
    \\|F(y)\\| \\le f_{norm,max},\\; M + M^T \\succeq 2 \\epsilon I,\\;
    \\sigma_{max}(M) \\le t_{max}, \\quad M = \\mathrm{reshape}(G y + g)

(each constraint optional), where A has as few rows as the R factor of ``[X U]``
(:attr:`~ddpp_opt.identity.IdentityProblem.R`): the solver sees p = (n + m) n unknowns and
about p rows instead of the n N rows of (1.17). The numbers that depend on the data (A, b,
the maps E_F and G, the bounds) are the problem's *Parameters* (:func:`parameter_shapes`).

Two paths solve it (``path=`` of :func:`solve_lsq`):

- **direct** (Clarabel, the default): :mod:`.clarabel_` writes Clarabel's conic data
  ``(P, q, A, b, cones)`` for these few constraint kinds itself and calls
  ``clarabel.DefaultSolver``; only the cones and index maps are built once per
  :class:`Structure`. No CVXPY import, no CVXPY internals.
- **cvxpy** (the reference, and every other solver): a ``cvxpy.Problem`` in which every
  Parameter multiplies the variable (parameter-affine times parameter-free), so it is DPP:
  built and compiled once per :class:`Structure` and solver, cached, and a new window only
  assigns Parameter values. (A Kronecker product ``cp.kron(Parameter, ...)`` would not be DPP;
  the Kronecker maps are formed in numpy and enter as one Parameter matrix.)

``tests/test_cvxpy.py`` checks that both paths give the same solution for every structure.
``import ddpp_opt`` imports neither CVXPY nor Clarabel; they are imported on the first solve.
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

from ..errors import (
    DimensionError,
    InaccurateSolutionWarning,
    InvalidParameterError,
    NonFiniteError,
    SolverError,
)
from ..result import Status

__all__ = [
    "SOLVERS", "STATUS_MAP", "Structure", "LsqResult", "installed_solvers", "check_solver",
    "pick_solver", "solve_lsq", "cache_info", "clear_cache", "PATHS", "DEFAULT_PATH",
    "parameter_shapes", "check_values",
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

    Raises
    ------
    InvalidParameterError
        A size < 1, an unknown ``f_norm``, or ``t_max`` without ``lmi``.
    """

    rows: int
    cols: int
    n: int
    m: int
    f_box: bool = False
    f_norm: str = ""
    lmi: bool = False
    t_max: bool = False

    def __post_init__(self) -> None:
        for name in ("rows", "cols", "n", "m"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise InvalidParameterError(f"{name}: expected an integer >= 1, got {value!r}")
        if self.f_norm not in ("", "fro", "spectral"):
            raise InvalidParameterError(
                f"f_norm: expected '', 'fro' or 'spectral', got {self.f_norm!r}")
        if self.t_max and not self.lmi:
            raise InvalidParameterError("t_max: the bound on sigma_max(M) needs lmi=True")

    @property
    def kind(self) -> str:
        """The problem class: ``"qp"``, ``"socp"`` or ``"sdp"``."""
        if self.lmi or (self.f_norm == "spectral" and self.m > 1):
            return "sdp"
        return "socp" if self.f_norm else "qp"


@dataclass
class _Compiled:
    """A CVXPY problem built for one :class:`Structure`: the reference path."""

    problem: Any
    y: Any
    params: dict[str, Any]
    lock: threading.Lock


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
        Seconds: checking the values, building the problem (first time only) and filling the
        solver's data (direct path) or assigning Parameters and CVXPY's compilation
        (``problem.compilation_time``, CVXPY path) / the solver call including its interface.
    info : dict
        ``solver``, ``iterations``, ``solver_time`` (as reported by the solver), ``compiled``
        (True when this call built the problem) and ``direct`` (True on the direct path).
    """

    y: np.ndarray | None
    status: Status
    message: str
    setup: float
    solve: float
    info: dict[str, Any]


PATHS = ("auto", "direct", "cvxpy")
"""The ``path=`` choices of :func:`solve_lsq`: ``"direct"`` Clarabel on the library's own data
(:mod:`.clarabel_`), ``"cvxpy"`` the reference ``Problem.solve``, ``"auto"`` direct for
Clarabel and CVXPY for every other solver."""

DEFAULT_PATH = "auto"
"""The path :func:`solve_lsq` takes when called without ``path`` (as the formulations call it);
``"cvxpy"`` runs every formulation on the reference path (tests, ``benchmarks/``)."""

_CACHE: OrderedDict[tuple[Structure, str, str], Any] = OrderedDict()
_CACHE_LOCK = threading.Lock()
_CACHE_SIZE = 64
_BUILDS = 0


def cache_info() -> dict[str, int]:
    """``{"size": cached problems, "builds": problems built since import}``."""
    return {"size": len(_CACHE), "builds": _BUILDS}


def clear_cache() -> None:
    """Forget all built problems (the next solve of each structure builds again)."""
    with _CACHE_LOCK:
        _CACHE.clear()


_BOUNDS = ("f_max", "f_norm_max", "eps", "t_max")
"""The scalar Parameters, all >= 0."""


def parameter_shapes(s: Structure) -> dict[str, tuple[int, ...]]:
    """The Parameters of structure ``s`` (the keys of ``values`` in :func:`solve_lsq`) and
    their shapes; ``()`` for the scalar bounds."""
    shapes: dict[str, tuple[int, ...]] = {"A": (s.rows, s.cols), "b": (s.rows,)}
    if s.f_box or s.f_norm:
        shapes["EF"] = (s.m * s.n, s.cols)
    if s.f_box:
        shapes["f_max"] = ()
    if s.f_norm:
        shapes["f_norm_max"] = ()
    if s.lmi:
        shapes.update(G=(s.n * s.n, s.cols), g=(s.n * s.n,), eps=())
        if s.t_max:
            shapes["t_max"] = ()
    return shapes


def check_values(s: Structure, values: dict[str, Any]) -> dict[str, np.ndarray]:
    """``values`` as float arrays, checked against :func:`parameter_shapes`.

    Raises
    ------
    InvalidParameterError
        A Parameter missing or unknown, or a bound < 0.
    DimensionError
        A value of the wrong shape.
    NonFiniteError
        A value with NaN or infinite entries.
    """
    shapes = parameter_shapes(s)
    if set(values) != set(shapes):
        raise InvalidParameterError(
            f"values: expected the Parameters {sorted(shapes)} of {s}, got {sorted(values)}")
    out = {}
    for name, shape in shapes.items():
        value = np.asarray(values[name], dtype=float)
        if value.shape != shape:
            raise DimensionError(f"values[{name!r}]: expected shape {shape}, got {value.shape}")
        if not np.isfinite(value).all():
            raise NonFiniteError(f"values[{name!r}]: expected finite numbers, got NaN or inf")
        if name in _BOUNDS and value < 0:
            raise InvalidParameterError(f"values[{name!r}]: expected a bound >= 0, got {value}")
        out[name] = value
    return out


def _build(s: Structure) -> _Compiled:
    import cvxpy as cp

    y = cp.Variable(s.cols, name="y")
    P: dict[str, Any] = {name: cp.Parameter(shape, name=name, nonneg=name in _BOUNDS)
                         for name, shape in parameter_shapes(s).items()}
    cons = []
    if s.f_box or s.f_norm:
        f = P["EF"] @ y  # vec(F), row-major
    if s.f_box:
        cons.append(cp.abs(f) <= P["f_max"])
    if s.f_norm == "spectral" and s.m > 1:
        cons.append(cp.sigma_max(cp.reshape(f, (s.m, s.n), order="C")) <= P["f_norm_max"])
    elif s.f_norm:
        cons.append(cp.norm(f, 2) <= P["f_norm_max"])
    if s.lmi:
        M = cp.reshape(P["G"] @ y + P["g"], (s.n, s.n), order="C")
        cons.append(M + M.T >> 2 * P["eps"] * np.eye(s.n))
        if s.t_max:
            cons.append(cp.sigma_max(M) <= P["t_max"])
    problem = cp.Problem(cp.Minimize(cp.sum_squares(P["A"] @ y - P["b"])), cons)
    if not problem.is_dpp():  # an internal invariant, not an input check
        raise SolverError(f"internal: the CVXPY problem for {s} is not DPP")
    return _Compiled(problem, y, P, threading.Lock())


def _cached(s: Structure, solver: str, path: str) -> tuple[Any, bool]:
    """The built problem for ``(s, solver, path)`` and whether this call built it."""
    global _BUILDS
    key = (s, solver, path)
    with _CACHE_LOCK:
        entry = _CACHE.get(key)
        if entry is not None:
            _CACHE.move_to_end(key)
            return entry, False
    if path == "direct":
        from .clarabel_ import ConicData

        entry = ConicData(s, SOLVER_OPTIONS["CLARABEL"])
    else:
        entry = _build(s)
    with _CACHE_LOCK:
        _BUILDS += 1
        _CACHE[key] = entry
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return entry, True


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


@dataclass(frozen=True)
class _Run:
    """What one solver call returned (seconds: data preparation, solver call, compilation)."""

    raw: str
    y: np.ndarray | None
    iterations: int
    solver_time: float
    prepare: float
    call: float
    compile: float = 0.0


def _crash(solver: str, s: Structure, why: object) -> SolverError:
    return SolverError(f"solver: {solver} failed on this {s.kind.upper()} ({why}); try "
                       f"another solver= ({', '.join(installed_solvers())})")


def _solve_direct(data: Any, values: dict[str, np.ndarray], s: Structure) -> _Run:
    """Clarabel on :class:`.clarabel_.ConicData`; its failure statuses raise as CVXPY's do."""
    from .clarabel_ import CVXPY_STATUS

    t0 = time.perf_counter()
    result, prepare = data.solve(values)
    call = time.perf_counter() - t0 - prepare
    raw = CVXPY_STATUS.get(str(result.status), "solver_error")
    if raw == "solver_error":  # what Problem.solve raises for the same status
        raise _crash("CLARABEL", s, result.status)
    y = np.array(result.x, dtype=float)[: s.cols] if STATUS_MAP[raw].ok else None
    return _Run(raw, y, int(result.iterations), float(result.solve_time), prepare, call)


def _solve_cvxpy(entry: _Compiled, values: dict[str, np.ndarray], s: Structure,
                 solver: str) -> _Run:
    """``Problem.solve`` on the cached DPP problem (the reference path)."""
    import cvxpy as cp

    with entry.lock:
        t0 = time.perf_counter()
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
                raise _crash(solver, s, exc) from exc
        t2 = time.perf_counter()
        y = np.array(entry.y.value, dtype=float) if STATUS_MAP.get(
            prob.status, Status.SOLVER_ERROR).ok else None
        return _Run(prob.status, y, prob.solver_stats.num_iters,
                    prob.solver_stats.solve_time, t1 - t0, t2 - t1,
                    float(prob.compilation_time or 0.0))


def solve_lsq(s: Structure, values: dict[str, Any], solver: str | None = None, *,
              path: str | None = None) -> LsqResult:
    """Solve the compressed problem of structure ``s`` for the given Parameter values.

    Parameters
    ----------
    s : Structure
    values : dict
        Parameter name -> value (``A``, ``b`` and those of the constraints present:
        :func:`parameter_shapes`).
    solver : str, optional
        As validated by :func:`check_solver`; None picks the first capable installed solver
        (Clarabel).
    path : {"auto", "direct", "cvxpy"}, optional
        ``"direct"``: Clarabel on the library's own conic data (:mod:`.clarabel_`, Clarabel
        only); ``"cvxpy"``: CVXPY's ``Problem.solve`` on a cached DPP problem (the reference);
        ``"auto"``: direct for Clarabel, CVXPY otherwise. None: :data:`DEFAULT_PATH`.

    Returns
    -------
    LsqResult

    Raises
    ------
    InvalidParameterError
        The solver cannot solve this problem class; an unknown ``path``; bad ``values``
        (:func:`check_values`).
    SolverError
        The solver crashed or reports a numerical failure.

    Warns
    -----
    InaccurateSolutionWarning
        The solver reports reduced accuracy (status ``INACCURATE``).
    """
    t0 = time.perf_counter()
    path = DEFAULT_PATH if path is None else path
    if path not in PATHS:
        raise InvalidParameterError(f"path: expected one of {', '.join(PATHS)}, got {path!r}")
    solver = pick_solver(solver, s)
    if path == "direct" and solver != "CLARABEL":
        raise InvalidParameterError(f"path: 'direct' needs solver CLARABEL, got {solver}")
    path = "direct" if path == "auto" and solver == "CLARABEL" else \
        "cvxpy" if path == "auto" else path
    checked = check_values(s, values)
    entry, built = _cached(s, solver, path)
    t1 = time.perf_counter()
    run = (_solve_direct(entry, checked, s) if path == "direct"
           else _solve_cvxpy(entry, checked, s, solver))
    status = STATUS_MAP.get(run.raw, Status.SOLVER_ERROR)
    raw = run.raw
    info = {"solver": solver, "iterations": run.iterations, "solver_time": run.solver_time,
            "compiled": built, "direct": path == "direct"}
    message = {
        Status.OPTIMAL: f"solved ({solver}, {run.iterations} iterations)",
        Status.INACCURATE: f"solved with reduced accuracy ({solver}: {raw})",
        Status.INFEASIBLE: f"the constraints cannot be met ({solver}: {raw})",
        Status.UNBOUNDED: f"the problem is unbounded ({solver}: {raw})",
        Status.MAX_ITER: f"{solver} stopped at its iteration or time limit ({raw})",
    }.get(status, f"{solver} failed ({raw})")
    if status is Status.INACCURATE:
        warnings.warn(f"{solver} reports an inaccurate solution ({raw}); check the result or "
                      f"try another solver=", InaccurateSolutionWarning, stacklevel=2)
    return LsqResult(run.y, status, message, (t1 - t0) + run.prepare + run.compile,
                     run.call - run.compile, info)

"""Solver benchmarks: the structured paths against the dense Kronecker system (issue 7).

Everything is measured side by side in one run (this machine is small and noisy: ratios, not
absolute times, are the result). ``ddpp bench`` and ``benchmarks/bench_structured.py`` call
:func:`run`; ``benchmarks/bench_front.py`` calls :func:`front_door` (``place()`` against its
kernel and the dense lstsq, issue 13) and :func:`eiv_sweep` (eiv against N, both backends),
once per BLAS thread setting.
"""

from __future__ import annotations

import functools
import os
import time
import tracemalloc
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Case", "GridCase", "run", "grid", "grid_markdown", "grid_plot", "grid_slopes",
           "acceptance", "markdown", "random_data", "blas_threads", "closed_loop_data",
           "front_door", "front_door_markdown", "eiv_sweep", "eiv_markdown"]


WARMUP = 0.3
"""Seconds of untimed calls before each path is timed (at least one call, which also measures
the peak memory). On this 2-core machine with ``OPENBLAS_NUM_THREADS=2`` the first few solves
after an idle spell or after the other BLAS library ran (numpy's and SciPy's OpenBLAS have
separate thread pools) are 2-4x slower (measured: 54, 32, 31, then 15 ms per structured solve
at n = 20, m = 4, N = 2000); the timings are of the steady state."""


def random_data(n: int, m: int, N: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Well-conditioned closed-loop-like data: a random stable plant driven by U(-1, 1)."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= 0.9 / max(abs(np.linalg.eigvals(A)))
    B = rng.standard_normal((n, m))
    x = np.zeros((n, N + 1))
    u = rng.uniform(-1, 1, (m, N))
    for k in range(N):
        x[:, k + 1] = A @ x[:, k] + B @ u[:, k]
    return x, u


def blas_threads() -> str:
    """The BLAS thread setting in force (OPENBLAS_NUM_THREADS / threadpoolctl if present)."""
    env = os.environ.get("OPENBLAS_NUM_THREADS", "unset")
    try:
        from threadpoolctl import threadpool_info

        n = {i.get("internal_api"): i.get("num_threads") for i in threadpool_info()}
        return f"OPENBLAS_NUM_THREADS={env}, threadpoolctl={n}"
    except ImportError:
        return f"OPENBLAS_NUM_THREADS={env}"


@dataclass(frozen=True)
class Case:
    """One measured (method, path, size)."""

    method: str
    path: str
    n: int
    m: int
    N: int
    setup: tuple[float, float, float]  # q25, median, q75 seconds
    solve: tuple[float, float, float]
    peak_mb: float
    eta_rel: float  # ||eta - eta_dense|| / ||eta_dense|| (nan without the dense reference)


def _measure(fn: Callable[[], Any], repeats: int) -> tuple[list[float], list[float], Any]:
    setups, solves, out = [], [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        prepared = fn()
        t1 = time.perf_counter()
        out = prepared()
        setups.append(t1 - t0)
        solves.append(time.perf_counter() - t1)
    return setups, solves, out


def _peak(fn: Callable[[], Any]) -> float:
    tracemalloc.start()
    try:
        fn()()
        return tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()


def _warm(fn: Callable[[], Any], seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        fn()()


def _q(v: list[float]) -> tuple[float, float, float]:
    a, b, c = np.percentile(v, [25, 50, 75])
    return float(a), float(b), float(c)


def _paths(x: np.ndarray, u: np.ndarray, method: str) -> dict[str, Callable[[], Any]]:
    """name -> callable returning a zero-argument solve (setup happens in the outer call)."""
    from .identity import IdentityProblem, kron_system
    from .regression import LS, TLS
    from .target import Target

    n, m = x.shape[0], u.shape[0]
    target = Target.from_poles(np.linspace(-0.8, 0.8, n), m)
    form = LS() if method == "ls" else TLS()

    def dense() -> Callable[[], Any]:
        X, U = kron_system(x[:, 1:], x[:, :-1], u, target.Ad, target.Bd)
        if method == "ls":
            return lambda: np.linalg.lstsq(X, U, rcond=None)[0]

        def tls() -> np.ndarray:
            v = np.linalg.svd(np.column_stack([X, U]), full_matrices=False)[2][-1]
            return -v[:-1] / v[-1]  # (3.7)
        return tls

    def structured(factorization: str) -> Callable[[], Callable[[], Any]]:
        def setup() -> Callable[[], Any]:
            problem = IdentityProblem(x[:, 1:], x[:, :-1], u, target)
            opts = {"factorization": factorization}
            return lambda: form.solve(problem, "numpy", opts).eta
        return setup

    return {"dense": dense, "structured": structured("compressed"),
            "normal": structured("normal")}


def run(sizes: list[tuple[int, int, int]], methods: tuple[str, ...] = ("ls", "tls"),
        repeats: int = 3, dense_max_entries: float = 2.5e7,
        progress: Callable[[str], None] | None = None, warmup: float = WARMUP) -> list[Case]:
    """Time every method x path x size; the dense path only where ``[X U]`` fits
    ``dense_max_entries`` doubles; ``warmup`` seconds of untimed calls before each (see
    :data:`WARMUP`). Returns one :class:`Case` per measurement.

    Raises
    ------
    InvalidParameterError
        ``repeats < 1``.
    """
    from .validate import as_int

    repeats = as_int("repeats", repeats, lo=1)
    cases = []
    for n, m, N in sizes:
        x, u = random_data(n, m, N)
        p = n * (n + m)
        for method in methods:
            paths = _paths(x, u, method)
            ref = None
            for name, fn in paths.items():
                if name == "dense" and n * N * (p + 1) > dense_max_entries:
                    continue
                if progress:
                    progress(f"{method} {name} n={n} m={m} N={N}")
                peak = _peak(fn)  # also the first untimed warm-up call (see WARMUP)
                _warm(fn, warmup)
                setups, solves, eta = _measure(fn, repeats)
                if name == "dense":
                    ref = eta
                rel = (float(np.linalg.norm(eta - ref) / np.linalg.norm(ref)) if ref is not None
                       else float("nan"))
                cases.append(Case(method, name, n, m, N, _q(setups), _q(solves), peak, rel))
    return cases


def markdown(cases: list[Case]) -> str:
    """The results as a Markdown table with the ratio to the dense path of the same size."""
    dense = {(c.method, c.n, c.m, c.N): c for c in cases if c.path == "dense"}
    lines = ["| method | path | n | m | N | setup ms (median [q25, q75]) | solve ms | "
             "total ratio vs dense | peak MB | memory ratio | eta rel. diff |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in cases:
        d = dense.get((c.method, c.n, c.m, c.N))
        tot = c.setup[1] + c.solve[1]
        ratio = f"{(d.setup[1] + d.solve[1]) / tot:.1f}x" if d else "-"
        mem = f"{d.peak_mb / c.peak_mb:.0f}x" if d and c.peak_mb > 0 else "-"
        lines.append(
            f"| {c.method} | {c.path} | {c.n} | {c.m} | {c.N} | "
            f"{1e3 * c.setup[1]:.3g} [{1e3 * c.setup[0]:.3g}, {1e3 * c.setup[2]:.3g}] | "
            f"{1e3 * c.solve[1]:.3g} [{1e3 * c.solve[0]:.3g}, {1e3 * c.solve[2]:.3g}] | "
            f"{ratio} | {c.peak_mb:.3g} | {mem} | {c.eta_rel:.1e} |")
    return "\n".join(lines) + "\n"


def slopes(cases: list[Case], last: int = 3) -> dict[str, float]:
    """Fitted log-log slope of total time against N per (method, path, n, m), over the
    ``last`` largest N of each group (the asymptotic regime: at small N the O(p^3) solve, not
    the O(N) data pass, dominates the structured paths)."""
    groups: dict[str, list[Case]] = {}
    for c in cases:
        groups.setdefault(f"{c.method}/{c.path}/n={c.n}/m={c.m}", []).append(c)
    out = {}
    for key, cs in groups.items():
        cs = sorted(cs, key=lambda c: c.N)[-last:]
        if len({c.N for c in cs}) >= 2:
            N = np.log([c.N for c in cs])
            t = np.log([c.setup[1] + c.solve[1] for c in cs])
            out[key] = float(np.polyfit(N, t, 1)[0])
    return out


def acceptance(cases: list[Case]) -> dict[str, Any]:
    """Speed-up and memory ratios at the issue's reference size (n=20, m=4, N=2000)."""
    out: dict[str, Any] = {}
    for method in ("ls", "tls"):
        sel = {c.path: c for c in cases if (c.method, c.n, c.m, c.N) == (method, 20, 4, 2000)}
        if "dense" not in sel:
            continue
        d = sel["dense"]
        for path in ("structured", "normal"):
            c = sel[path]
            out[f"{method}/{path}"] = {
                "speedup": (d.setup[1] + d.solve[1]) / (c.setup[1] + c.solve[1]),
                "memory_ratio": d.peak_mb / c.peak_mb, "eta_rel_diff": c.eta_rel}
    return out


def plot(cases: list[Case], path: Any) -> Any:
    """Log-log plot of total time against N per path (one panel per n), fitted slopes in the
    legend."""
    from .plots import _plt, _save

    plt = _plt()
    ns = sorted({c.n for c in cases})
    fig, axes = plt.subplots(1, len(ns), figsize=(4.5 * len(ns), 3.8), squeeze=False)
    fitted = slopes(cases)
    for ax, n in zip(axes[0], ns):
        for key in sorted({(c.method, c.path, c.m) for c in cases if c.n == n}):
            cs = sorted((c for c in cases if (c.method, c.path, c.m, c.n) == (*key, n)),
                        key=lambda c: c.N)
            s = fitted.get(f"{key[0]}/{key[1]}/n={n}/m={key[2]}")
            label = f"{key[0]} {key[1]} m={key[2]}" + (f" (slope {s:.2f})" if s else "")
            ax.loglog([c.N for c in cs], [c.setup[1] + c.solve[1] for c in cs], "o-", ms=3,
                      label=label)
        ax.set_title(f"n = {n}")
        ax.set_xlabel("N")
        ax.legend(fontsize=5)
    axes[0][0].set_ylabel("time [s]")
    return _save(fig, path)


GRID_BUDGET = 1.0
"""Seconds per call: :func:`grid` skips a (formulation, backend) at a size where a call is
predicted to take longer, from its nearest measured smaller size: the median call as
``t0 (p / p0)^3 (N / N0)`` (p unknowns, N samples: a dense O(p^3) solve after an O(N) data
pass) and the first call (building, compiling) as ``f0 (p / p0)^2``."""


@dataclass(frozen=True)
class GridCase:
    """One measured (formulation, backend, size) of :func:`grid` (seconds, MB)."""

    method: str
    backend: str
    n: int
    m: int
    N: int
    setup: tuple[float, float, float]  # q25, median, q75 of Placement.timings.setup
    solve: tuple[float, float, float]  # ... of Placement.timings.solve (the solver call)
    first: float  # the first call (builds / compiles)
    peak_mb: float
    status: str
    eta_rel: float  # against the first backend of the formulation measured at this size
    dense_ratio: float  # dense numpy lstsq time of the same size / this median total


def _grid_data(n: int, m: int, N: int) -> tuple[Any, Any]:
    from .data import Trajectory
    from .target import Target

    x, u = random_data(n, m, N)
    x = x + 1e-3 * np.random.default_rng(1).standard_normal(x.shape)  # measurement noise
    return Trajectory(x, u, v=u), Target.from_poles(np.linspace(-0.8, 0.8, n), m)


def grid(sizes: list[tuple[int, int, int]], repeats: int = 3, budget: float = GRID_BUDGET,
         dense_max_entries: float = 2.5e7, progress: Callable[[str], None] | None = None,
         ) -> tuple[list[GridCase], list[str]]:
    """Every formulation of the registry x each of its backends x size, through :func:`place`.

    Data: :func:`random_data` (open loop, so the excitation ``v = u`` serves ``iv``) with
    1e-3 measurement noise; ``eiv`` gets ``noise_std = 1e-3``. Sizes run in order of the
    unknowns ``p`` and N. A size is skipped for a (formulation, backend) when its call is
    predicted to take more than ``budget`` seconds (:data:`GRID_BUDGET`) from the nearest
    smaller measured size (listed in the second return value). The dense numpy ``lstsq`` on the
    explicit Kronecker system is timed for every size where it fits ``dense_max_entries``
    doubles. ``repeats < 1`` raises :class:`~ddpp_opt.errors.InvalidParameterError`.
    """
    from .errors import DDPPError
    from .place import place
    from .regression import REGISTRY
    from .validate import as_int

    repeats = as_int("repeats", repeats, lo=1)

    cases: list[GridCase] = []
    skipped: list[str] = []
    seen: dict[tuple[str, str], list[tuple[int, int, float, float]]] = {}
    dropped: dict[tuple[str, str], list[tuple[int, int]]] = {}
    tiny, tiny_target = _grid_data(2, 1, 30)
    for name, cls in REGISTRY.items():  # imports (CVXPY, CasADi) outside the timings
        for backend in cls.backends:
            extra: dict[str, Any] = {"noise_std": [1e-3] * 2} if name == "eiv" else {}
            place(tiny, tiny_target, method=name, backend=backend, **extra)
    for n, m, N in sorted(sizes, key=lambda s: (s[0] * (s[0] + s[1]), s[2])):
        traj, target = _grid_data(n, m, N)
        p = n * (n + m)
        dense = float("nan")
        if n * N * (p + 1) <= dense_max_entries:
            lstsq = functools.partial(_dense_lstsq, traj, target)
            lstsq()
            dense = float(np.median([_seconds(lstsq) for _ in range(repeats)]))
        for name, cls in REGISTRY.items():
            opts: dict[str, Any] = {"noise_std": [1e-3] * n} if name == "eiv" else {}
            ref = None
            for backend in cls.backends:
                if any(ps <= p and Ns <= N for ps, Ns in dropped.get((name, backend), [])):
                    skipped.append(f"{name}/{backend} n={n} m={m} N={N} (a smaller size skipped)")
                    continue
                below = [c for c in seen.get((name, backend), []) if c[0] <= p and c[1] <= N]
                p0, N0, t0, f0 = max(below, default=(p, N, 0.0, 0.0))
                guess = max(t0 * (p / p0) ** 3 * (N / N0), f0 * (p / p0) ** 2)
                if guess > budget:
                    skipped.append(f"{name}/{backend} n={n} m={m} N={N} (~{guess:.3g} s)")
                    dropped.setdefault((name, backend), []).append((p, N))
                    continue
                if progress:
                    progress(f"{name} {backend} n={n} m={m} N={N}")

                call = functools.partial(place, traj, target, method=name, backend=backend,
                                         **opts)
                try:
                    first = _seconds(call)
                    runs = [call() for _ in range(repeats)]
                except DDPPError as exc:  # e.g. a solver that cannot handle the size
                    skipped.append(f"{name}/{backend} n={n} m={m} N={N}: {exc}")
                    continue
                setup = [r.timings.setup for r in runs]
                solve = [r.timings.solve for r in runs]
                total = float(np.median([r.timings.total for r in runs]))
                eta = runs[-1].eta
                if ref is None and runs[-1].ok:
                    ref = eta
                rel = (float(np.linalg.norm(eta - ref) / np.linalg.norm(ref))
                       if ref is not None and runs[-1].ok else float("nan"))
                tracemalloc.start()
                try:
                    call()
                    peak = tracemalloc.get_traced_memory()[1] / 1e6
                finally:
                    tracemalloc.stop()
                cases.append(GridCase(name, backend, n, m, N, _q(setup), _q(solve), first, peak,
                                      runs[-1].status.value, rel, dense / total))
                seen.setdefault((name, backend), []).append((p, N, total, first))
                if max(total, first) > budget:  # the prediction was low: stop growing here
                    dropped.setdefault((name, backend), []).append((p, N))
    return cases, skipped


def _dense_lstsq(traj: Any, target: Any) -> np.ndarray:
    from .identity import kron_system

    X, U = kron_system(traj.x[:, 1:], traj.x[:, :-1], traj.u, target.Ad, target.Bd)
    return np.linalg.lstsq(X, U, rcond=None)[0]


def _seconds(fn: Callable[[], Any]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def grid_markdown(cases: list[GridCase], skipped: list[str]) -> str:
    """The grid as a Markdown table, then the skipped cells."""
    lines = ["| method | backend | n | m | N | setup ms (median [q25, q75]) | "
             "solve ms (median [q25, q75]) | first call ms | peak MB | status | "
             "eta rel. diff | dense lstsq / this |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in cases:
        ratio = f"{c.dense_ratio:.3g}x" if np.isfinite(c.dense_ratio) else "-"
        lines.append(
            f"| {c.method} | {c.backend} | {c.n} | {c.m} | {c.N} | "
            f"{1e3 * c.setup[1]:.3g} [{1e3 * c.setup[0]:.3g}, {1e3 * c.setup[2]:.3g}] | "
            f"{1e3 * c.solve[1]:.3g} [{1e3 * c.solve[0]:.3g}, {1e3 * c.solve[2]:.3g}] | "
            f"{1e3 * c.first:.3g} | {c.peak_mb:.3g} | {c.status} | {c.eta_rel:.1e} | {ratio} |")
    if skipped:
        lines += ["", f"Skipped ({len(skipped)}: predicted over the time budget, with the "
                  "predicted seconds per call, or refused): " + "; ".join(skipped)]
    return "\n".join(lines) + "\n"


def grid_slopes(cases: Sequence[GridCase]) -> dict[str, float]:
    """Fitted log-log slope of the median total time against the unknowns ``p = n (n + m)``
    per (formulation, backend, N), over the sizes measured (at least 3)."""
    groups: dict[str, list[GridCase]] = {}
    for c in cases:
        groups.setdefault(f"{c.method}/{c.backend}/N={c.N}", []).append(c)
    out = {}
    for key, cs in groups.items():
        p = np.log([c.n * (c.n + c.m) for c in cs])
        if len(set(p)) >= 3:
            t = np.log([c.setup[1] + c.solve[1] for c in cs])
            out[key] = float(np.polyfit(p, t, 1)[0])
    return out


def grid_plot(cases: Sequence[GridCase], path: Any) -> Any:
    """Log-log time against the unknowns p, one panel per formulation, one line per
    (backend, N), fitted slopes (:func:`grid_slopes`) in the legend."""
    from .plots import _plt, _save

    plt = _plt()
    methods = list(dict.fromkeys(c.method for c in cases))
    fig, axes = plt.subplots(1, len(methods), figsize=(3.6 * len(methods), 3.6), squeeze=False)
    fitted = grid_slopes(cases)
    for ax, method in zip(axes[0], methods):
        for backend, N in dict.fromkeys((c.backend, c.N) for c in cases if c.method == method):
            cs = sorted((c for c in cases if (c.method, c.backend, c.N) == (method, backend, N)),
                        key=lambda c: c.n * (c.n + c.m))
            s = fitted.get(f"{method}/{backend}/N={N}")
            ax.loglog([c.n * (c.n + c.m) for c in cs], [c.setup[1] + c.solve[1] for c in cs],
                      "o-", ms=2, label=f"{backend} N={N}" + (f" ({s:.1f})" if s else ""))
        ax.set_title(method)
        ax.set_xlabel("unknowns p = n (n + m)")
        ax.legend(fontsize=5)
    axes[0][0].set_ylabel("time per place() [s]")
    return _save(fig, path)


OVERHEAD_CASES: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("ls", "cvxpy", {}), ("ridge", "cvxpy", {}), ("stable_t", "cvxpy", {}),
    ("tls", "casadi", {}), ("eiv", "casadi", {"noise_std": [1e-3, 0, 0, 1e-4]}))


def overhead(windows: int = 10) -> list[dict[str, Any]]:
    """First solve (problem build / compilation) against re-solves for new windows, for every
    CVXPY and CasADi formulation, on Table 3.1's linear setup (n = 4, m = 1, N = 400).

    Uses :attr:`Placement.timings` (setup = everything but the solver call); the caches are
    cleared first, so the first call pays the build.
    """
    from .backends import casadi_, cvxpy_
    from .place import place
    from .signals import uniform
    from .simulate import LinearPlant, simulate

    A = np.array([[1, 0.1719, 0.0226, 0.0830], [0, 1.1722, 0.0113, 0.0944],
                  [0, 3.5363, 0.1388, 1.0332], [0, 3.5399, 0.1386, 1.0336]])  # (3.31)
    B = np.array([[0.0641], [-0.0094], [0.7131], [-0.1148]])
    F = [[1.5216, 124.181, 2.3915, 18.3089]]  # (3.35)
    traj = simulate(LinearPlant(A, B, 0.1), F, uniform(1, 400 + 10 * windows, -0.5, 0.5, rng=0),
                    np.zeros(4), noise_std=[1e-3, 0, 0, 1e-4], rng=1)
    poles = [6.0355e-5, 0.5253, 0.5745, 0.7630]  # (3.33)
    rows = []
    for method, backend, opts in OVERHEAD_CASES:
        cvxpy_.clear_cache()
        casadi_.clear_cache()
        placed = [place(traj, poles, method=method, backend=backend, start=10 * i, length=400,
                        **opts) for i in range(windows + 1)]
        runs = [p.timings for p in placed]
        rows.append({"method": method, "backend": backend,
                     "resolve_direct": bool(placed[-1].info.get("direct", False)),
                     "first_setup_ms": 1e3 * runs[0].setup, "first_solve_ms": 1e3 * runs[0].solve,
                     "resolve_setup_ms": float(np.median([1e3 * t.setup for t in runs[1:]])),
                     "resolve_solve_ms": float(np.median([1e3 * t.solve for t in runs[1:]]))})
    return rows


def overhead_markdown(rows: list[dict[str, Any]]) -> str:
    """The overhead breakdown as a Markdown table."""
    lines = ["| method | backend | first: setup ms | first: solve ms | re-solve: setup ms | "
             "re-solve: solve ms | re-solve path |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        path = ("cached data, Clarabel direct" if r["resolve_direct"]
                else "Problem.solve (DPP)" if r["backend"] == "cvxpy" else "cached Function")
        lines.append(f"| {r['method']} | {r['backend']} | {r['first_setup_ms']:.3g} | "
                     f"{r['first_solve_ms']:.3g} | {r['resolve_setup_ms']:.3g} | "
                     f"{r['resolve_solve_ms']:.3g} | {path} |")
    return "\n".join(lines) + "\n"


def closed_loop_data(n: int, m: int, N: int, seed: int = 0, noise: float = 1e-3) -> Any:
    """A random plant (spectral radius in [0.5, 1.3]) under a stabilizing gain, excitation
    ``v ~ U(-1, 1)``, measurement noise of standard deviation ``noise`` on the states (as
    ``tests/problems.py:random_closed_loop``). Returns a :class:`~ddpp_opt.data.Trajectory`."""
    from scipy.signal import place_poles

    from .data import Trajectory

    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= rng.uniform(0.5, 1.3) / max(abs(np.linalg.eigvals(A)))
    B = rng.standard_normal((n, m))
    F0 = -place_poles(A, B, 0.7 * np.linspace(-0.8, 0.8, n)).gain_matrix
    x = np.zeros((n, N + 1))
    x[:, 0] = rng.standard_normal(n)
    v = rng.uniform(-1, 1, (m, N))
    u = np.zeros((m, N))
    for k in range(N):
        u[:, k] = F0 @ x[:, k] + v[:, k]
        x[:, k + 1] = A @ x[:, k] + B @ u[:, k]
    return Trajectory(x + noise * rng.standard_normal(x.shape), u, v)


def front_door(n: int = 20, m: int = 4, N: int = 2000, repeats: int = 5,
               dense: bool = True) -> list[dict[str, Any]]:
    """``place(method="ls", backend="structured")`` against its kernel and the dense lstsq.

    On :func:`random_data` (noiseless, open loop), two targets: the poles (the library's
    refined realization, :mod:`ddpp_opt.realization`) and a given :class:`~ddpp_opt.target.Target`
    (``Target.from_poles``). Per row, medians over ``repeats`` calls after one untimed call:
    ``total`` the wall time of ``place()`` (every diagnostic, the offset test, normalization,
    realization and the independent verdict), ``setup`` / ``solve`` its
    :class:`~ddpp_opt.result.Timings`, ``kernel`` the LS solve alone on a ready problem with the
    same target (the thread settings in force, i.e. outside :mod:`ddpp_opt.threads`),
    ``dense`` numpy's ``lstsq`` on the explicit Kronecker system of the same (normalized)
    problem and ``dF`` the relative difference of its gain to ``place()``'s.
    """
    from .data import Trajectory
    from .identity import IdentityProblem, kron_system, recover
    from .place import place
    from .regression import LS
    from .target import Target

    x, u = random_data(n, m, N)
    traj = Trajectory(x, u)
    poles = np.linspace(-0.8, 0.8, n)
    rows = []
    for kind, target in (("poles", poles), ("Target", Target.from_poles(poles, m))):
        call = functools.partial(place, traj, target, method="ls",
                                 solver_options={"factorization": "compressed"})
        call()
        runs, walls = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            runs.append(call())
            walls.append(time.perf_counter() - t0)
        p = runs[-1]
        X0, U0 = p.scaling.data(x, u) if p.scaling is not None else (x, u)
        Y1, Y0 = X0[:, 1:], X0[:, :-1]

        def kernel(Y1: np.ndarray = Y1, Y0: np.ndarray = Y0, U0: np.ndarray = U0,
                   tgt: Any = p.target) -> Any:
            return LS().solve(IdentityProblem(Y1, Y0, U0, tgt), "numpy",
                              {"factorization": "compressed"})

        kernel()
        ker = float(np.median([_seconds(kernel) for _ in range(repeats)]))
        row = {"target": kind, "n": n, "m": m, "N": N, "status": p.status.value,
               "total_ms": 1e3 * float(np.median(walls)),
               "setup_ms": 1e3 * float(np.median([r.timings.setup for r in runs])),
               "solve_ms": 1e3 * float(np.median([r.timings.solve for r in runs])),
               "kernel_ms": 1e3 * ker, "dense_ms": float("nan"), "dF": float("nan")}
        if dense:
            X, U = kron_system(Y1, Y0, U0, p.target.Ad, p.target.Bd)
            t0 = time.perf_counter()
            eta = np.linalg.lstsq(X, U, rcond=None)[0]
            row["dense_ms"] = 1e3 * (time.perf_counter() - t0)
            del X
            F = recover(eta, p.target)[1]
            F = p.scaling.gain(F) if p.scaling is not None else F
            row["dF"] = float(np.linalg.norm(F - p.F) / np.linalg.norm(p.F))
        rows.append(row)
    return rows


def front_door_markdown(rows: list[dict[str, Any]]) -> str:
    """:func:`front_door` as a Markdown table."""
    lines = ["| target | n | m | N | place() total ms | setup ms | solve ms | total / solve | "
             "kernel ms | dense lstsq ms | dense / total | dF | status |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['target']} | {r['n']} | {r['m']} | {r['N']} | {r['total_ms']:.3g} | "
            f"{r['setup_ms']:.3g} | {r['solve_ms']:.3g} | {r['total_ms'] / r['solve_ms']:.2f} | "
            f"{r['kernel_ms']:.3g} | {r['dense_ms']:.4g} | {r['dense_ms'] / r['total_ms']:.1f}x | "
            f"{r['dF']:.1e} | {r['status']} |")
    return "\n".join(lines) + "\n"


def eiv_sweep(sizes: Sequence[int] = (400, 2000, 10_000), repeats: int = 3,
              casadi_max: int = 2000) -> list[dict[str, Any]]:
    """``place(method="eiv")`` against the window length N for both backends (n = 4, m = 1,
    closed loop, 1e-3 noise on every state: :func:`closed_loop_data`), in this process.

    Per (backend, N): ``first`` the first call at this N (for ``casadi`` the symbolic build
    for this N; the lazy imports are done before, on a tiny problem), ``next`` the median of
    ``repeats`` calls on new data of the same N (wall time of ``place()``, and the
    formulation's own time ``Timings.setup + solve``), ``dF`` the structured gain against
    IPOPT's on the same data. ``casadi`` only up to ``casadi_max`` samples.
    ``benchmarks/bench_eiv.py`` measures the same in a fresh process per cell.
    """
    from .place import place

    poles = np.linspace(0.2, 0.6, 4)
    opts: dict[str, Any] = {"method": "eiv", "noise_std": [1e-3] * 4}
    for backend in ("structured", "casadi"):
        place(closed_loop_data(4, 1, 40, seed=99), poles, backend=backend, **opts)
    rows = []
    for N in sizes:
        data = [closed_loop_data(4, 1, N, seed=s) for s in range(repeats + 1)]
        F: dict[str, np.ndarray] = {}
        for backend in ("structured", "casadi"):
            if backend == "casadi" and N > casadi_max:
                continue
            walls, solver, status = [], [], []
            for traj in data:
                t0 = time.perf_counter()
                p = place(traj, poles, backend=backend, **opts)
                walls.append(time.perf_counter() - t0)
                solver.append(p.timings.setup + p.timings.solve)
                status.append(p.status.value)
                F.setdefault(backend, p.F)
            dF = (float(np.linalg.norm(F["structured"] - F["casadi"])
                        / np.linalg.norm(F["casadi"])) if len(F) == 2 else float("nan"))
            rows.append({"backend": backend, "N": N, "first_ms": 1e3 * walls[0],
                         "first_solver_ms": 1e3 * solver[0],
                         "next_ms": 1e3 * float(np.median(walls[1:])),
                         "next_solver_ms": 1e3 * float(np.median(solver[1:])),
                         "status": status[0], "dF": dF})
    return rows


def eiv_markdown(rows: list[dict[str, Any]]) -> str:
    """:func:`eiv_sweep` as a Markdown table."""
    lines = ["| backend | N | first: place ms | first: solver ms | next: place ms | "
             "next: solver ms | status | dF |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        dF = f"{r['dF']:.1e}" if np.isfinite(r["dF"]) else ""
        lines.append(f"| {r['backend']} | {r['N']} | {r['first_ms']:.3g} | "
                     f"{r['first_solver_ms']:.3g} | {r['next_ms']:.3g} | "
                     f"{r['next_solver_ms']:.3g} | {r['status']} | {dF} |")
    return "\n".join(lines) + "\n"

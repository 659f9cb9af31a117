"""The structured LS / TLS paths against the dense Kronecker system, against N (issue 7).

:func:`run` times every method x path x size, :func:`markdown`, :func:`slopes`,
:func:`acceptance` and :func:`plot` report it. Also the data generators and timing helpers
that the other benchmark modules share (:func:`random_data`, :func:`closed_loop_data`).
"""

from __future__ import annotations

import os
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["WARMUP", "Case", "run", "markdown", "slopes", "acceptance", "plot", "random_data",
           "closed_loop_data", "blas_threads"]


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


def _peak_mb(call: Callable[[], Any]) -> float:
    """Peak memory (MB, tracemalloc) of one ``call()``."""
    tracemalloc.start()
    try:
        call()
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
    from ..identity import IdentityProblem, kron_system
    from ..regression import LS, TLS
    from ..target import Target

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
    from ..validate import as_int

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
                # the first untimed warm-up call (see WARMUP), traced; called at once, so the
                # loop variable is the current one
                peak = _peak_mb(lambda: fn()())  # noqa: B023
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
    from ..plots import _plt, _save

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


def _seconds(fn: Callable[[], Any]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def closed_loop_data(n: int, m: int, N: int, seed: int = 0, noise: float = 1e-3) -> Any:
    """A random plant (spectral radius in [0.5, 1.3]) under a stabilizing gain, excitation
    ``v ~ U(-1, 1)``, measurement noise of standard deviation ``noise`` on the states (as
    ``tests/problems.py:random_closed_loop``). Returns a :class:`~ddpp_opt.data.Trajectory`."""
    from scipy.signal import place_poles

    from ..data import Trajectory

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



"""Per-call costs: first solve against re-solves (:func:`overhead`), ``place()`` against its
kernel (:func:`front_door`, issue 13), the verdict against the solve (:func:`verdict_cost`,
issue 11) and eiv against N (:func:`eiv_sweep`)."""

from __future__ import annotations

import functools
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from .scaling import _seconds, closed_loop_data, random_data

__all__ = ["OVERHEAD_CASES", "overhead", "overhead_markdown", "front_door",
           "front_door_markdown", "verdict_cost", "verdict_markdown", "eiv_sweep",
           "eiv_markdown"]


OVERHEAD_CASES: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("ls", "cvxpy", {}), ("ridge", "cvxpy", {}), ("stable_t", "cvxpy", {}),
    ("tls", "casadi", {}), ("eiv", "casadi", {"noise_std": [1e-3, 0, 0, 1e-4]}))


def overhead(windows: int = 10) -> list[dict[str, Any]]:
    """First solve (problem build / compilation) against re-solves for new windows, for every
    CVXPY and CasADi formulation, on Table 3.1's linear setup (n = 4, m = 1, N = 400).

    Uses :attr:`Placement.timings` (setup = everything but the solver call); the caches are
    cleared first, so the first call pays the build.
    """
    from ..backends import casadi_, cvxpy_
    from ..mechanics.robot import printed
    from ..place import place
    from ..signals import uniform
    from ..simulate import LinearPlant, simulate

    M = printed("3.31")  # (3.31), the initial gain (3.35)
    v = uniform(1, 400 + 10 * windows, -0.5, 0.5, rng=0)
    traj = simulate(LinearPlant(M["A1"], M["B1"], 0.1), M["F1"], v, np.zeros(4),
                    noise_std=[1e-3, 0, 0, 1e-4], rng=1)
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
        path = ("Clarabel on the library's data" if r["resolve_direct"]
                else "Problem.solve (DPP)" if r["backend"] == "cvxpy" else "cached Function")
        lines.append(f"| {r['method']} | {r['backend']} | {r['first_setup_ms']:.3g} | "
                     f"{r['first_solve_ms']:.3g} | {r['resolve_setup_ms']:.3g} | "
                     f"{r['resolve_solve_ms']:.3g} | {path} |")
    return "\n".join(lines) + "\n"


def _windows(n: int, m: int, N: int, count: int, noise: float
             ) -> list[tuple[np.ndarray, np.ndarray]]:
    """``count`` new windows of :func:`random_data` (seeds 0, 1, ...), with white measurement
    noise of ``noise`` times each state's rms on the recorded states (seed 100 + window)."""
    out = []
    for s in range(count):
        x, u = random_data(n, m, N, seed=s)
        rng = np.random.default_rng(100 + s)
        out.append((x + noise * x.std(axis=1, keepdims=True) * rng.standard_normal(x.shape), u))
    return out


def front_door(n: int = 20, m: int = 4, N: int = 2000, repeats: int = 5,
               dense: bool = True, dense_repeats: int = 3, noise: float = 0.0
               ) -> list[dict[str, Any]]:
    """``place(method="ls")`` with the compressed factorization against its kernel and the
    dense lstsq.

    On :func:`random_data` (open loop; ``noise``: measurement noise of that fraction of each
    state's rms, so that the verdict's noise paths run), two targets: the poles (the library's
    refined realization, :mod:`ddpp_opt.realization`) and a given :class:`~ddpp_opt.target.Target`
    (``Target.from_poles``). Per row, medians over ``repeats`` calls after one untimed call,
    each on a new window (new data: the refined target is new, so no cache keyed on it hits):
    ``total`` the wall time of ``place()`` (every diagnostic, the offset test, normalization,
    realization and the independent verdict), ``setup`` / ``solve`` its
    :class:`~ddpp_opt.result.Timings`, ``kernel`` the LS solve alone on a new problem of the
    same window and target (the thread settings in force, i.e. outside
    :mod:`ddpp_opt.threads`), ``dense`` the fastest of ``dense_repeats`` runs of numpy's
    ``lstsq`` on the explicit Kronecker system of the last window's (normalized) problem and
    ``dF`` the relative difference of its gain to ``place()``'s. ``mean`` is the mean of the
    totals (the verdict's sampled check runs in some windows only: a median hides it).
    ``refined`` counts the calls
    whose solve took the refined normal equations (:mod:`ddpp_opt.backends.refined`).
    """
    from ..data import Trajectory
    from ..identity import IdentityProblem, kron_system, recover
    from ..place import place
    from ..regression import LS
    from ..target import Target

    data = _windows(n, m, N, repeats + 1, noise)  # a new window each call
    poles = np.linspace(-0.8, 0.8, n)
    rows = []
    for kind, target in (("poles", poles), ("Target", Target.from_poles(poles, m))):
        call = functools.partial(place, target=target, method="ls",
                                 solver_options={"factorization": "compressed"})
        call(Trajectory(*data[0]))
        runs, walls, kernels = [], [], []
        for xs, us in data[1:]:
            traj = Trajectory(xs, us)
            t0 = time.perf_counter()
            runs.append(call(traj))
            walls.append(time.perf_counter() - t0)
            p = runs[-1]
            X0, U0 = p.scaling.data(xs, us) if p.scaling is not None else (xs, us)
            kernels.append(_seconds(functools.partial(
                lambda a, b, c, t: LS().solve(IdentityProblem(a, b, c, t), "numpy",
                                              {"factorization": "compressed"}),
                X0[:, 1:], X0[:, :-1], U0, p.target)))
        p = runs[-1]
        row = {"target": kind, "n": n, "m": m, "N": N, "noise": noise,
               "status": p.status.value, "total_ms": 1e3 * float(np.median(walls)),
               "mean_ms": 1e3 * float(np.mean(walls)),
               "setup_ms": 1e3 * float(np.median([r.timings.setup for r in runs])),
               "solve_ms": 1e3 * float(np.median([r.timings.solve for r in runs])),
               "kernel_ms": 1e3 * float(np.median(kernels)),
               "refined": sum("refinement" in r.message for r in runs), "calls": len(runs),
               "dense_ms": float("nan"), "dF": float("nan")}
        if dense:
            xs, us = data[-1]
            X0, U0 = p.scaling.data(xs, us) if p.scaling is not None else (xs, us)
            X, U = kron_system(X0[:, 1:], X0[:, :-1], U0, p.target.Ad, p.target.Bd)
            times = []
            for _ in range(dense_repeats):
                t0 = time.perf_counter()
                eta = np.linalg.lstsq(X, U, rcond=None)[0]
                times.append(time.perf_counter() - t0)
            row["dense_ms"] = 1e3 * min(times)
            del X
            F = recover(eta, p.target)[1]
            F = p.scaling.gain(F) if p.scaling is not None else F
            row["dF"] = float(np.linalg.norm(F - p.F) / np.linalg.norm(p.F))
        rows.append(row)
    return rows


def front_door_markdown(rows: list[dict[str, Any]]) -> str:
    """:func:`front_door` as a Markdown table."""
    lines = ["| target | n | m | N | noise | place() total ms (mean) | setup ms | solve ms | "
             "total / solve | kernel ms | total / kernel | refined | dense lstsq ms | "
             "dense / total | dF | status |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['target']} | {r['n']} | {r['m']} | {r['N']} | {r['noise']:g} | "
            f"{r['total_ms']:.3g} ({r['mean_ms']:.3g}) | "
            f"{r['setup_ms']:.3g} | {r['solve_ms']:.3g} | {r['total_ms'] / r['solve_ms']:.2f} | "
            f"{r['kernel_ms']:.3g} | {r['total_ms'] / r['kernel_ms']:.2f} | "
            f"{r['refined']}/{r['calls']} | {r['dense_ms']:.4g} | "
            f"{r['dense_ms'] / r['total_ms']:.1f}x | {r['dF']:.1e} | {r['status']} |")
    return "\n".join(lines) + "\n"


def verdict_cost(sizes: Sequence[tuple[int, int, int]] = ((20, 4, 2000), (4, 1, 400)),
                 windows: int = 8, repeats: int = 5, noise: float = 0.0
                 ) -> list[dict[str, Any]]:
    """What the independent verdict (``verify=True``, :mod:`ddpp_opt.evidence`) costs against
    the solve, for ``place(method="ls")`` with a given Target (defaults otherwise).

    Per (n, m, N), on ``windows`` new windows (:func:`random_data`, measurement noise of
    ``noise`` times each state's rms), each timed ``repeats`` times alternately with and
    without the verdict: ``with`` / ``without`` the median wall times of ``place()``,
    ``difference`` their paired median difference, ``own`` the median time of the verdict's
    own work on the same windows (from the shared window factor: the drift and step tests,
    ``evidence.evidence_models``, ``evidence.assess`` and the structure tests, as ``place()``
    runs them) and ``own_mean`` its mean (the sampled check of
    :func:`~ddpp_opt.evidence.sampled_miss` runs only near the threshold), ``solve`` the
    median :attr:`~ddpp_opt.result.Timings.solve`, ``sampled`` the windows whose verdict ran
    the sampled check.
    """
    from .. import evidence
    from ..data import Trajectory
    from ..evidence import assess, evidence_models
    from ..place import place
    from ..structure import drift, misfit, offset_step
    from ..target import Target
    from ..threads import single_blas_thread
    from ..window_qr import WindowQR

    rows = []
    for n, m, N in sizes:
        tgt = Target.from_poles(np.linspace(-0.8, 0.8, n), m)
        data = _windows(n, m, N, windows, noise)
        place(Trajectory(*data[0]), tgt, method="ls")  # imports, caches of the target
        on, off, diff, own, solve, sampled = [], [], [], [], [], 0
        for xs, us in data:
            traj = Trajectory(xs, us)
            for _ in range(repeats):
                t0 = time.perf_counter()
                p = place(traj, tgt, method="ls")
                t1 = time.perf_counter()
                place(traj, tgt, method="ls", verify=False)
                t2 = time.perf_counter()
                on.append(t1 - t0)
                off.append(t2 - t1)
                diff.append((t1 - t0) - (t2 - t1))
                solve.append(p.timings.solve)
            X0, U0 = p.scaling.data(xs, us) if p.scaling is not None else (xs, us)
            wqr = WindowQR(X0, U0)
            F = p.scaling.gain_internal(p.F) if p.scaling is not None else p.F
            with single_blas_thread():
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    level = 2 if drift(X0, U0, False, wqr) else False
                    offset_step(X0, U0, None, wqr, ("1", "t"))
                    models = evidence_models(X0, U0, None, level, wqr=wqr)
                    v = assess(F, tgt.poles, models)
                    misfit(X0, U0, None, None if models is None else models[1], level, wqr)
                    own.append(time.perf_counter() - t0)
            sampled += int(evidence.near_threshold(v)
                           and (not v.suspect or "drawn from" in v.reason))
        rows.append({"n": n, "m": m, "N": N, "noise": noise, "windows": windows,
                     "sampled": sampled, "own_mean_ms": 1e3 * float(np.mean(own)),
                     **{k: 1e3 * float(np.median(v)) for k, v in (
                         ("with_ms", on), ("without_ms", off), ("difference_ms", diff),
                         ("own_ms", own), ("solve_ms", solve))}})
    return rows


def verdict_markdown(rows: list[dict[str, Any]]) -> str:
    """:func:`verdict_cost` as a Markdown table."""
    lines = ["| n | m | N | noise | place() ms | verify=False ms | paired difference ms | "
             "verdict's own work ms (mean) | solve ms | own / solve (mean) | sampled check |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['n']} | {r['m']} | {r['N']} | {r['noise']:g} | {r['with_ms']:.3g} | "
                     f"{r['without_ms']:.3g} | {r['difference_ms']:.3g} | {r['own_ms']:.3g} "
                     f"({r['own_mean_ms']:.3g}) | {r['solve_ms']:.3g} | "
                     f"{r['own_ms'] / r['solve_ms']:.2f} ({r['own_mean_ms'] / r['solve_ms']:.2f})"
                     f" | {r['sampled']} of {r['windows']} |")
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
    from ..place import place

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

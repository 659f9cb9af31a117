"""Every formulation of the registry x each of its backends x size, through ``place()``.

:func:`grid` measures, :func:`grid_markdown`, :func:`grid_slopes` and :func:`grid_plot`
report it (``docs/bench-grid.md``).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .scaling import _peak_mb, _q, _seconds, random_data

__all__ = ["GRID_BUDGET", "GridCase", "grid", "grid_markdown", "grid_slopes", "grid_plot"]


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
    from ..data import Trajectory
    from ..target import Target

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
    from ..errors import DDPPError
    from ..place import place
    from ..regression import REGISTRY
    from ..validate import as_int

    repeats = as_int("repeats", repeats, lo=1)
    cases: list[GridCase] = []
    skipped: list[str] = []
    seen: dict[tuple[str, str], list[tuple[int, int, float, float]]] = {}
    dropped: dict[tuple[str, str], list[tuple[int, int]]] = {}
    _warm_imports()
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
                key, where = (name, backend), f"{name}/{backend} n={n} m={m} N={N}"
                reason = _over_budget(seen.get(key, []), dropped.setdefault(key, []), p, N,
                                      budget)
                if reason:
                    skipped.append(f"{where} {reason}")
                    continue
                if progress:
                    progress(f"{name} {backend} n={n} m={m} N={N}")
                call = functools.partial(place, traj, target, method=name, backend=backend,
                                         **opts)
                try:
                    first = _seconds(call)
                    runs = [call() for _ in range(repeats)]
                except DDPPError as exc:  # e.g. a solver that cannot handle the size
                    skipped.append(f"{where}: {exc}")
                    continue
                total = float(np.median([r.timings.total for r in runs]))
                last = runs[-1]
                ref = last.eta if ref is None and last.ok else ref
                rel = (float(np.linalg.norm(last.eta - ref) / np.linalg.norm(ref))
                       if ref is not None and last.ok else float("nan"))
                cases.append(GridCase(name, backend, n, m, N,
                                      _q([r.timings.setup for r in runs]),
                                      _q([r.timings.solve for r in runs]), first,
                                      _peak_mb(call), last.status.value, rel, dense / total))
                seen.setdefault(key, []).append((p, N, total, first))
                if max(total, first) > budget:  # the prediction was low: stop growing here
                    dropped[key].append((p, N))
    return cases, skipped


def _warm_imports() -> None:
    """One tiny call per (formulation, backend): the lazy imports (CVXPY, CasADi) happen here,
    outside the timings."""
    from ..place import place
    from ..regression import REGISTRY

    tiny, tiny_target = _grid_data(2, 1, 30)
    for name, cls in REGISTRY.items():
        for backend in cls.backends:
            extra: dict[str, Any] = {"noise_std": [1e-3] * 2} if name == "eiv" else {}
            place(tiny, tiny_target, method=name, backend=backend, **extra)


def _over_budget(seen: list[tuple[int, int, float, float]], dropped: list[tuple[int, int]],
                 p: int, N: int, budget: float) -> str:
    """Why a (formulation, backend) skips size (p, N), or "" to measure it (see
    :data:`GRID_BUDGET`); a predicted skip is recorded in ``dropped``."""
    if any(ps <= p and Ns <= N for ps, Ns in dropped):
        return "(a smaller size skipped)"
    below = [c for c in seen if c[0] <= p and c[1] <= N]
    p0, N0, t0, f0 = max(below, default=(p, N, 0.0, 0.0))
    guess = max(t0 * (p / p0) ** 3 * (N / N0), f0 * (p / p0) ** 2)
    if guess > budget:
        dropped.append((p, N))
        return f"(~{guess:.3g} s)"
    return ""


def _dense_lstsq(traj: Any, target: Any) -> np.ndarray:
    from ..identity import kron_system

    X, U = kron_system(traj.x[:, 1:], traj.x[:, :-1], traj.u, target.Ad, target.Bd)
    return np.linalg.lstsq(X, U, rcond=None)[0]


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
    from ..plots import _plt, _save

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



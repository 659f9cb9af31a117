"""The C step against the Python estimator on the chapter-4 runs (tests, example, benchmark).

:func:`chapter4_runs` runs the Python closed loop of ``ddpp online`` for the chosen runs of a
spec (the same plant, excitation and noise as :func:`ddpp_opt.online.run_spec`);
:func:`compare` feeds the compiled step the same measurements and inputs, sample by sample, and
reports the largest relative gain difference, the holds that differ, and how close each
condition statistic came to a hold threshold.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..online import OnlineEstimator
from .template import STATUS_NAMES

__all__ = ["chapter4_runs", "compare"]

_EPS = float(np.finfo(float).eps)


def chapter4_runs(spec: Any, labels: tuple[str, ...] | None = None) -> list[dict[str, Any]]:
    """The Python closed loops of the spec's runs ``labels`` (default: the ``algorithm1`` runs).

    Returns
    -------
    list of dict
        Per run: ``label``, ``estimator`` (after the run), ``run`` (the
        :class:`~ddpp_opt.simulate.OnlineRun`), and the inputs ``plant``, ``v``, ``x0``,
        ``noise`` to repeat it.
    """
    from ..online.spec import OnlineSpec, _noise, load_spec
    from ..simulate import run_online

    s = spec if isinstance(spec, OnlineSpec) else load_spec(Path(spec))
    plant, _, B, h, states = s.plant.build()
    ex = s.experiment
    K = int(round(ex.duration / h))
    out = []
    for r in s.runs:
        if (r.label not in labels) if labels is not None else r.variant != "algorithm1":
            continue
        g_v, g_noise = np.random.default_rng(r.seed).spawn(2)
        v = g_v.uniform(ex.low, ex.high, (B.shape[1], K))
        eps = _noise(r, ex, states, K, h, g_noise)
        est = r.estimator(list(ex.poles))
        run = run_online(plant, est, v, list(ex.x0), noise=eps, x_max=1e6)
        out.append({"label": r.label, "estimator": est, "run": run, "plant": plant, "v": v,
                    "x0": list(ex.x0), "noise": eps})
    return out


def _distance(cond: float, thresholds: tuple[float, ...]) -> float:
    """Smallest relative distance ``|cond / t - 1|`` of a statistic from the thresholds."""
    if not math.isfinite(cond):
        return math.inf
    return min(abs(cond / t - 1.0) for t in thresholds)


def compare(step: Any, estimator: OnlineEstimator, data: dict[str, Any]) -> dict[str, Any]:
    """Feed ``step`` (a :class:`~ddpp_opt.codegen.harness.CStep`) the measurements and inputs
    of the Python run ``data`` (from :func:`chapter4_runs`).

    Returns
    -------
    dict
        ``steps``; ``max_rel_F``: the largest ``max|F_C - F_py| / max|F_py|`` over the steps,
        and ``max_rel_F_cond`` that difference over ``cond_py eps`` (both solves are backward
        stable, so it is bounded by a constant however ill-conditioned the window);
        ``hold_mismatches``: ``(k, C reason, Python reason)`` where they differ; ``holds``:
        the Python holds after the warm-up; ``min_rel_distance_python`` / ``_c``: the smallest
        relative distance of the condition statistic (Python: ``1 / dgecon``; C: the exact
        1-norm condition) from ``cond_max`` and ``1 / (p eps)``; ``max_rel_cond``: the
        largest ``|cond_C / cond_py - 1|``; ``cond_differs``: ``(k, cond_C / cond_py - 1,
        distance of cond_py, distance of cond_C)`` where that exceeds 1e-6 (the structured
        solve's estimate uses LAPACK's alternating test vector in other coordinates).
    """
    run = data["run"]
    p = estimator.n * (estimator.n + estimator.m)
    thr = (estimator.cond_max, 1.0 / (p * _EPS))
    step.reset()
    worst, worst_cond, worst_scaled = 0.0, 0.0, 0.0
    d_py, d_c = math.inf, math.inf
    mismatches: list[tuple[int, str, str]] = []
    differs: list[tuple[int, float, float, float]] = []
    for k in range(run.steps):
        status, F = step.step(run.x_meas[:, k], run.u[:, k - 1] if k else None)
        reason = STATUS_NAMES[status]
        if reason != run.reasons[k]:
            mismatches.append((k, reason, run.reasons[k]))
        Fp = run.F[:, :, k]
        rel = float(np.max(np.abs(F - Fp)) / max(np.max(np.abs(Fp)), 1e-300))
        worst = max(worst, rel)
        c_py, c_c = float(run.cond[k]), step.cond
        if math.isfinite(c_py) and c_py > 0:
            worst_scaled = max(worst_scaled, rel / (c_py * _EPS))
        d_py, d_c = min(d_py, _distance(c_py, thr)), min(d_c, _distance(c_c, thr))
        if math.isfinite(c_py) and math.isfinite(c_c):
            worst_cond = max(worst_cond, abs(c_c / c_py - 1.0))
            if abs(c_c / c_py - 1.0) > 1e-6:
                differs.append((k, c_c / c_py - 1.0, _distance(c_py, thr), _distance(c_c, thr)))
    holds = sum(r not in ("updated", "warmup") for r in run.reasons)
    return {"label": data["label"], "steps": run.steps, "max_rel_F": worst,
            "max_rel_F_cond": worst_scaled,
            "hold_mismatches": mismatches, "holds": holds, "min_rel_distance_python": d_py,
            "min_rel_distance_c": d_c, "max_rel_cond": worst_cond, "cond_differs": differs}

"""Run the generated sliding-window step from Python: :class:`CWindowStep` (ctypes) and
:class:`CWindowEstimator`, an :class:`~ddpp_opt.online.OnlineEstimator` whose update is the
compiled step (for :func:`ddpp_opt.simulate.run_online`); :func:`compare` replays a Python run
through the C and reports the agreement and how close each test statistic came to its threshold.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..online import OnlineEstimator
from ..online.safeguards import spectral_radius2
from .harness import CEstimator, CStep
from .window_template import WINDOW_STATUS_NAMES

__all__ = ["CWindowEstimator", "CWindowStep", "compare", "record_margins"]

_EPS = float(np.finfo(float).eps)


def _options(est: OnlineEstimator) -> dict[str, Any]:
    """The options of a window estimator, to build its twin."""
    opt = est.options
    given = opt.model_given
    return {"window": opt.window, "cond_max": opt.cond_max, "t_cond_max": opt.t_cond_max,
            "check": opt.check, "history": opt.history, "rho_max": opt.rho_max,
            "gate": opt.gate, "F_init": opt.F_init, "A_init": opt.A_init if given else None,
            "B_init": opt.B_init if given else None}


class CWindowStep(CStep):
    """One instance of the compiled window step (its own state buffer): :class:`CStep` with
    the state layout of the window variants (F, A, B, x_fb and cond first).

    Parameters
    ----------
    code : GeneratedCode
        What :func:`~ddpp_opt.codegen.generate` returned for a window variant.
    library : str or Path
        The shared library of :func:`~ddpp_opt.codegen.harness.compile_shared`.

    Raises
    ------
    InvalidParameterError
        A library whose state size differs from ``code.state_bytes``.
    """

    def _fields(self) -> list[tuple[int, int]]:
        n, m = self.n, self.m
        o = np.cumsum([0, m * n, n * n, n * m, n, 1])  # F, A, B, x_fb, cond (fields())
        return [(int(o[i]), int(o[i + 1] - o[i])) for i in range(5)]

    def _start(self) -> None:
        self.reset()


class CWindowEstimator(CEstimator):
    """:class:`~ddpp_opt.codegen.harness.CEstimator` for the window variants: an
    :class:`OnlineEstimator` whose :meth:`update` is the compiled window step
    (:class:`CWindowStep`); everything else (options, counts) as the Python estimator it was
    generated from."""

    status_names = WINDOW_STATUS_NAMES

    @staticmethod
    def options_of(estimator: OnlineEstimator) -> dict[str, Any]:
        """All the options of the window estimator (:func:`_options`)."""
        return _options(estimator)


def record_margins(est: OnlineEstimator) -> dict[str, float]:
    """Instrument the Python estimator's gate and stability check (in place): every test
    lowers the returned smallest relative distance of its statistic from the threshold, by
    kind: ``gate`` (``e^2 / (g^2 s^2 + floor)`` per channel), ``rho_max`` (``rho^2 /
    rho_max^2``) and ``rho_now`` (``rho_new^2 / rho_now^2``)."""
    margins = {"gate": math.inf, "rho_max": math.inf, "rho_now": math.inf}

    def note(kind: str, value: float) -> None:
        margins[kind] = min(margins[kind], value)

    P = est.pipeline
    if P.gate is not None:
        gate = P.gate
        outlier = gate.outlier

        def gated(xk: np.ndarray, x_hat: np.ndarray) -> bool:
            from ..online.safeguards import _GATE_MIN

            if gate._count >= _GATE_MIN and gate._run < 100:
                for a, s, x in zip(((xk - x_hat) ** 2).tolist(), gate._s2, xk.tolist()):
                    t = gate._g2 * s + 1e-16 * x * x
                    if t > 0 and math.isfinite(a / t):
                        note("gate", abs(a / t - 1.0))
            return outlier(xk, x_hat)

        gate.outlier = gated  # type: ignore[method-assign]
    if P.check is not None:
        check = P.check
        stable = check.stable

        def checked(F: np.ndarray, F_now: np.ndarray, A: np.ndarray, B: np.ndarray,
                    has_model: bool) -> bool:
            h = check.history
            theta = h.theta if h is not None else (np.vstack([A.T, B.T]) if has_model else None)
            if theta is not None:
                n = check.n
                r_new = spectral_radius2(theta[:n] + F.T @ theta[n:])
                r_now = spectral_radius2(theta[:n] + F_now.T @ theta[n:])
                note("rho_max", abs(r_new / check._rho2_max - 1.0))
                if r_now > 0:
                    note("rho_now", abs(r_new / r_now - 1.0))
            return stable(F, F_now, A, B, has_model)

        check.stable = checked  # type: ignore[method-assign]
    return margins


def _distance(cond: float, thresholds: tuple[float, ...]) -> float:
    if not math.isfinite(cond):
        return math.inf
    return min(abs(cond / t - 1.0) for t in thresholds)


def compare(step: CWindowStep, estimator: OnlineEstimator, data: dict[str, Any]
            ) -> dict[str, Any]:
    """Feed ``step`` the measurements and inputs of the Python run ``data`` (from
    :func:`~ddpp_opt.codegen.replay.chapter4_runs`), and replay a fresh copy of the Python
    estimator beside it, instrumented by :func:`record_margins`.

    Returns
    -------
    dict
        ``steps``; ``max_rel_F``: the largest ``max|F_C - F_py| / max|F_py|``;
        ``hold_mismatches``: ``(k, C reason, Python reason)``; ``holds`` (Python, after the
        warm-up) by reason; ``max_rel_cond``: the largest ``|cond_C / cond_py - 1|``;
        ``min_rel_distance_cond``: the smallest relative distance of the Python condition
        statistic from ``cond_max`` and ``1 / (p eps)``; ``min_rel_distance_tests``: those of
        the gate and the stability check (:func:`record_margins`).
    """
    run = data["run"]
    p = estimator.n * (estimator.n + estimator.m)
    thr = (estimator.cond_max, 1.0 / (p * _EPS))
    est = OnlineEstimator(estimator.target, estimator.variant, **_options(estimator))
    margins = record_margins(est)
    step.reset()
    worst, worst_cond, d_cond = 0.0, 0.0, math.inf
    mismatches: list[tuple[int, str, str]] = []
    holds: dict[str, int] = {}
    for k in range(run.steps):
        x, u = run.x_meas[:, k], run.u[:, k - 1] if k else None
        s = est.update(x, u)
        status, F = step.step(x, u)
        reason = WINDOW_STATUS_NAMES[status]
        if reason != s.reason:
            mismatches.append((k, reason, s.reason))
        if s.reason not in ("updated", "warmup"):
            holds[s.reason] = holds.get(s.reason, 0) + 1
        worst = max(worst, float(np.max(np.abs(F - s.F)) / max(np.max(np.abs(s.F)), 1e-300)))
        c_py, c_c = float(s.cond), step.cond
        d_cond = min(d_cond, _distance(c_py, thr))
        if math.isfinite(c_py) and math.isfinite(c_c):
            worst_cond = max(worst_cond, abs(c_c / c_py - 1.0))
    return {"label": data["label"], "steps": run.steps, "max_rel_F": worst,
            "hold_mismatches": mismatches, "holds": holds, "max_rel_cond": worst_cond,
            "min_rel_distance_cond": d_cond,
            "min_rel_distance_tests": margins}

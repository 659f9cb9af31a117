"""Run the generated sliding-window step from Python: :class:`CWindowStep` (ctypes) and
:class:`CWindowEstimator`, an :class:`~ddpp_opt.online.OnlineEstimator` whose update is the
compiled step (for :func:`ddpp_opt.simulate.run_online`); :func:`compare` replays a Python run
through the C and reports the agreement and how close each test statistic came to its threshold.
"""
from __future__ import annotations

import ctypes
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidParameterError
from ..online import OnlineEstimator, OnlineStep
from ..online.safeguards import spectral_radius2
from ..result import Status
from . import GeneratedCode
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


class CWindowStep:
    """One instance of the compiled window step (its own state buffer).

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

    def __init__(self, code: GeneratedCode, library: str | Path) -> None:
        self.code, self.n, self.m = code, code.n, code.m
        lib = ctypes.CDLL(str(Path(library).resolve()))
        name = code.name
        self._step = getattr(lib, f"{name}_step")
        self._step.restype = ctypes.c_int
        dp = ctypes.POINTER(ctypes.c_double)
        self._step.argtypes = [ctypes.c_void_p, dp, dp, dp]
        self._reset = getattr(lib, f"{name}_reset")
        self._reset.argtypes = [ctypes.c_void_p]
        self.state_size = int(getattr(lib, f"{name}_state_size")())
        if self.state_size != code.state_bytes:
            raise InvalidParameterError(
                f"library: state of {self.state_size} bytes, generate reported "
                f"{code.state_bytes}")
        self._lib = lib
        self._buf = np.zeros(self.state_size // 8)
        n, m = self.n, self.m
        o = np.cumsum([0, m * n, n * n, n * m, n, 1])  # F, A, B, x_fb, cond (fields())
        self.F, self.A, self.B = (self._buf[o[i]: o[i + 1]] for i in range(3))
        self.x_fb, self._cond = self._buf[o[3]: o[4]], self._buf[o[4]: o[5]]
        self._x, self._u, self._F = np.zeros(n), np.zeros(m), np.zeros(m * n)
        self.reset()

    def _ptr(self) -> int:
        return int(self._buf.ctypes.data)

    def reset(self) -> None:
        """``NAME_reset``: forget all data."""
        self._reset(self._ptr())

    def step(self, x: Any, u_prev: Any = None) -> tuple[int, np.ndarray]:
        """``NAME_step``: ``(status, F)`` (F a new m x n array)."""
        self._x[:] = np.asarray(x, dtype=float).reshape(self.n)
        dp = ctypes.POINTER(ctypes.c_double)
        if u_prev is not None:
            self._u[:] = np.asarray(u_prev, dtype=float).reshape(self.m)
        status = self._step(self._ptr(), self._x.ctypes.data_as(dp),
                            self._u.ctypes.data_as(dp), self._F.ctypes.data_as(dp))
        return int(status), self._F.reshape(self.m, self.n).copy()

    @property
    def cond(self) -> float:
        """Condition statistic of the last solve (NaN: none)."""
        return float(self._cond[0])


class CWindowEstimator(OnlineEstimator):
    """An :class:`OnlineEstimator` whose :meth:`update` is the compiled window step;
    everything else (options, counts) as the Python estimator it was generated from.

    Raises
    ------
    InvalidParameterError
        A step built for other sizes.
    """

    def __init__(self, estimator: OnlineEstimator, step: CWindowStep) -> None:
        super().__init__(estimator.target, estimator.variant, **_options(estimator))
        if (step.n, step.m) != (self.n, self.m):
            raise InvalidParameterError(
                f"step: built for n = {step.n}, m = {step.m}, the estimator has n = {self.n},"
                f" m = {self.m}")
        self.c_step = step

    def reset(self) -> None:
        """Reset the Python bookkeeping and the C state."""
        super().reset()
        if hasattr(self, "c_step"):
            self.c_step.reset()

    def update(self, x: Any, u_prev: Any = None) -> OnlineStep:
        """One call of the C step; the same :class:`OnlineStep` as the Python estimator."""
        k = self.k
        self.k = k + 1
        status, F = self.c_step.step(x, None if k == 0 else u_prev)
        reason = WINDOW_STATUS_NAMES[status]
        s = self.c_step
        n, m = self.n, self.m
        self.F = F
        self.A, self.B = s.A.reshape(n, n).copy(), s.B.reshape(n, m).copy()
        if status == 0:
            self.updates += 1
            if self.first_update_k is None:
                self.first_update_k = k
        else:
            self.hold_counts[reason] += 1
        return OnlineStep(F, self.A, self.B, Status.UPDATED if status == 0 else Status.HELD,
                          reason, s.cond, k, s.x_fb.copy())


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

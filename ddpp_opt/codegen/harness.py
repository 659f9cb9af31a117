"""Compile the generated C and run it from Python: :func:`compile_shared`, :class:`CStep`
(ctypes) and :class:`CEstimator`, an :class:`~ddpp_opt.online.OnlineEstimator` whose update is
the compiled step (so that :func:`ddpp_opt.simulate.run_online` closes the loop through the C).
"""
from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DDPPError, InvalidParameterError
from ..online import OnlineEstimator, OnlineStep
from ..result import Status
from . import GeneratedCode
from .template import STATUS_NAMES

__all__ = ["CEstimator", "CStep", "CompileError", "compile_shared", "find_compiler",
           "CFLAGS"]

CFLAGS = ("-O2", "-std=c99", "-shared", "-fPIC")
"""Flags of :func:`compile_shared` (the system compiler, ``$CC`` or ``gcc`` / ``cc``)."""


class CompileError(DDPPError, RuntimeError):
    """The C compiler failed on generated code."""


def find_compiler() -> str | None:
    """The C compiler: ``$CC``, else ``gcc`` or ``cc`` on the PATH; None when there is none."""
    for cc in (os.environ.get("CC"), "gcc", "cc"):
        if cc and shutil.which(cc):
            return shutil.which(cc)
    return None


def compile_shared(code: GeneratedCode, out: str | Path | None = None, *,
                   cc: str | None = None, flags: tuple[str, ...] = CFLAGS) -> Path:
    """Compile the generated source into a shared library (``NAME.so`` beside it by default).

    Raises
    ------
    CompileError
        No compiler found, or the compiler failed (its first error lines in the message).
    """
    cc = cc or find_compiler()
    if cc is None:
        raise CompileError("cc: no C compiler found (set $CC or install gcc)")
    lib = Path(out) if out is not None else code.source.with_suffix(".so")
    res = subprocess.run([cc, *flags, "-o", str(lib), str(code.source), "-lm"],
                         capture_output=True, text=True)
    if res.returncode != 0:
        raise CompileError(f"cc: {cc} failed on {code.source}: {res.stderr.strip()[:2000]}")
    return lib


class CStep:
    """One instance of the compiled step (its own state buffer).

    Parameters
    ----------
    code : GeneratedCode
        What :func:`~ddpp_opt.codegen.generate` returned.
    library : str or Path
        The shared library of :func:`compile_shared`.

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
        self._buf = np.zeros(self.state_size // 8)  # 8-byte aligned state
        self.F, self.A, self.B, self.x_fb, self._cond = (
            self._buf[o: o + size] for o, size in self._fields())
        self._x, self._u, self._F = np.zeros(self.n), np.zeros(self.m), np.zeros(self.m * self.n)
        self._start()

    def _fields(self) -> list[tuple[int, int]]:
        """(offset, size) in doubles of F, A, B, x_fb and cond in the state struct (after the
        ring of N transitions; two copies of F, A, B, the accepted and the initial)."""
        n, m, N = self.n, self.m, self.code.window
        o = N * (2 * n + m)
        x = o + 2 * (m * n + n * n + n * m)
        return [(o, m * n), (o + m * n, n * n), (o + m * n + n * n, n * m), (x, n), (x + n, 1)]

    def _start(self) -> None:
        """``NAME_init``: the initial gain and model."""
        init = getattr(self._lib, f"{self.code.name}_init")
        init.argtypes = [ctypes.c_void_p]
        init(self._ptr())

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


class CEstimator(OnlineEstimator):
    """An :class:`OnlineEstimator` whose :meth:`update` is the compiled C step (for
    :func:`ddpp_opt.simulate.run_online`); everything else (attributes, counts) as the Python
    estimator it was generated from.

    Parameters
    ----------
    estimator : OnlineEstimator
        The estimator the code was generated from (its options are copied).
    step : CStep
        The compiled step (the window variants: a
        :class:`~ddpp_opt.codegen.window_harness.CWindowStep`, through
        :class:`~ddpp_opt.codegen.window_harness.CWindowEstimator`).

    Raises
    ------
    InvalidParameterError
        A step built for other sizes.
    """

    status_names: tuple[str, ...] = STATUS_NAMES
    """The reason of each status code of the step."""

    def __init__(self, estimator: OnlineEstimator, step: Any) -> None:
        super().__init__(estimator.target, estimator.variant, **self.options_of(estimator))
        if (step.n, step.m) != (self.n, self.m):
            raise InvalidParameterError(
                f"step: built for n = {step.n}, m = {step.m}, the estimator has n = {self.n},"
                f" m = {self.m}")
        self.c_step = step

    @staticmethod
    def options_of(estimator: OnlineEstimator) -> dict[str, Any]:
        """The keyword options of ``estimator`` that the generated step was built with."""
        opt = estimator.options
        given = opt.model_given
        return {"cond_max": estimator.cond_max, "t_cond_max": estimator.t_cond_max,
                "F_init": opt.F_init, "A_init": opt.A_init if given else None,
                "B_init": opt.B_init if given else None}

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
        reason = self.status_names[status]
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

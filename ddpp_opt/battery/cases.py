"""The battery's data conditions and cases: the closed-loop data handed to ``place`` and the
truth to score a gain against (see :mod:`ddpp_opt.battery`)."""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..data import Trajectory
from ..errors import SpecError
from ..metrics import eig_distance
from ..validate import spec_get, spec_unknown
from .plants import Plant

__all__ = ["CONDITIONS", "Case", "Condition", "evaluate_gain", "make_case"]


@dataclass(frozen=True)
class Condition:
    """A data condition; levels are fractions of each state's noiseless closed-loop rms.

    Attributes
    ----------
    name : str
    meas : float
        White measurement noise std on the recorded states.
    proc : float
        White process noise std added to x(k+1).
    bias : float
        Constant sensor bias per state (random sign).
    units : tuple of float, optional
        Recorded units ``x_rec = S x`` with ``S = diag(units)`` (padded with ones).
    """

    name: str
    meas: float = 0.0
    proc: float = 0.0
    bias: float = 0.0
    units: tuple[float, ...] | None = None

    @classmethod
    def from_toml(cls, d: Any, path: str) -> Condition:
        """A ``conditions`` entry: a name of :data:`CONDITIONS` or a table
        ``{name, meas, proc, bias, units}``.

        Raises
        ------
        SpecError
            Unknown name or key, wrong type, a negative level or a non-positive unit (names
            the key).
        """
        if isinstance(d, str):
            if d not in CONDITIONS:
                raise SpecError(f"{path}: unknown condition {d!r}; valid: "
                                f"{', '.join(CONDITIONS)} (or a table with name, meas, proc, "
                                f"bias, units)")
            return CONDITIONS[d]
        if not isinstance(d, dict):
            raise SpecError(f"{path}: expected a condition name or a table, got {d!r}")
        spec_unknown(d, ("name", "meas", "proc", "bias", "units"), path)
        levels = {k: spec_get(d, k, path, float, 0.0) for k in ("meas", "proc", "bias")}
        for k, val in levels.items():
            if val < 0:
                raise SpecError(f"{path}.{k}: expected a level >= 0, got {val}")
        units = spec_get(d, "units", path, list, None)
        if units is not None:
            if not units or not all(isinstance(q, (int, float)) and not isinstance(q, bool)
                                    and q > 0 for q in units):
                raise SpecError(f"{path}.units: expected a list of positive numbers, got "
                                f"{units}")
            units = tuple(float(q) for q in units)
        return cls(spec_get(d, "name", path, str), units=units, **levels)


CONDITIONS: dict[str, Condition] = {c.name: c for c in (
    Condition("none"),
    Condition("meas-1e-3", meas=1e-3),
    Condition("meas-1e-2", meas=1e-2),
    Condition("proc-1e-3", proc=1e-3),
    Condition("bias-1e-2", meas=1e-4, bias=1e-2),
    Condition("units", units=(1e-6, 1.0, 1.0, 1e3)),
)}
"""Built-in conditions by name."""


@dataclass(frozen=True, eq=False)
class Case:
    """One data set: the trajectory handed to ``place`` and the truth to score it against.

    Attributes
    ----------
    plant, condition : str
    seed : int
    traj : Trajectory
        Recorded states (noisy, in recorded units), inputs, excitation, ``x_true``.
    A, B : ndarray
        The true plant in the recorded units.
    F0 : ndarray
        The initial gain in the recorded units.
    poles : ndarray
        Target poles.
    meas_std, proc_std : ndarray, shape (n,)
        True noise standard deviations per recorded channel.
    """

    plant: str
    condition: str
    seed: int
    traj: Trajectory
    A: np.ndarray
    B: np.ndarray
    F0: np.ndarray
    poles: np.ndarray
    meas_std: np.ndarray
    proc_std: np.ndarray

    @property
    def true_noise_std(self) -> tuple[float, ...] | None:
        """The noise level handed to ``eiv`` for ``noise_std = "true"`` (module docstring)."""
        for s in (self.meas_std, self.proc_std):
            if np.any(s > 0):
                return tuple(float(v) for v in s)
        return None


def _crc(text: str) -> int:
    return zlib.crc32(text.encode())


def make_case(plant: Plant, condition: Condition, seed: int, *, burn_in: int = 100) -> Case:
    """Simulate the closed loop ``u = F0 y + v`` (y the measured state) and record a window.

    Parameters
    ----------
    plant : Plant
    condition : Condition
    seed : int
        Excitation from ``(seed, plant)``, noise from ``(seed, plant, condition)``.
    burn_in : int
        Samples simulated and dropped before the window.

    Returns
    -------
    Case
    """
    A, B, F0, n, m = plant.A, plant.B, plant.F0, plant.n, plant.m
    K = burn_in + plant.window
    rng_v = np.random.default_rng([seed, _crc(plant.name)])
    rng_e = np.random.default_rng([seed, _crc(plant.name), _crc(condition.name)])
    v = rng_v.uniform(-plant.amplitude, plant.amplitude, (m, K))
    Acl = A + B @ F0
    xt = np.zeros((n, K + 1))
    for k in range(K):
        xt[:, k + 1] = Acl @ xt[:, k] + B @ v[:, k]
    rms = np.sqrt(np.mean(xt[:, burn_in:] ** 2, axis=1))
    e = rng_e.standard_normal((n, K + 1)) * (condition.meas * rms)[:, None]
    w = rng_e.standard_normal((n, K)) * (condition.proc * rms)[:, None]
    b = condition.bias * rms * rng_e.choice([-1.0, 1.0], n)
    x = np.zeros((n, K + 1))
    y = np.zeros((n, K + 1))
    u = np.zeros((m, K))
    for k in range(K):
        y[:, k] = x[:, k] + b + e[:, k]
        u[:, k] = F0 @ y[:, k] + v[:, k]
        x[:, k + 1] = A @ x[:, k] + B @ u[:, k] + w[:, k]
    y[:, K] = x[:, K] + b + e[:, K]
    s = np.ones(n)
    if condition.units is not None:
        given = np.asarray(condition.units, dtype=float)[:n]
        s[: given.size] = given
    sl = slice(burn_in, K + 1)
    traj = Trajectory(s[:, None] * y[:, sl], u[:, burn_in:], v[:, burn_in:], h=plant.h,
                      x_true=s[:, None] * x[:, sl],
                      meta={"plant": plant.name, "condition": condition.name, "seed": seed})
    return Case(plant.name, condition.name, int(seed), traj, s[:, None] * A / s[None, :],
                s[:, None] * B, F0 / s[None, :], plant.poles, s * condition.meas * rms,
                s * condition.proc * rms)


def evaluate_gain(A: np.ndarray, B: np.ndarray, F: np.ndarray,
                  poles: np.ndarray) -> tuple[float, float]:
    """(pole error, spectral radius) of the TRUE closed loop ``A + B F``.

    The pole error is the bottleneck distance to ``poles`` under the optimal pairing. A
    non-finite F gives ``(inf, inf)``.
    """
    F = np.asarray(F, dtype=float)
    if F.shape != (B.shape[1], A.shape[0]) or not np.isfinite(F).all():
        return math.inf, math.inf
    lam = np.linalg.eigvals(A + B @ F)
    return eig_distance(lam, poles, pairing="optimal"), float(np.max(np.abs(lam)))


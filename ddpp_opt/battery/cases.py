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
from ..evidence import bottleneck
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
    delay : float
        Unmodelled computation delay: the input u(k) is applied ``delay * h`` after the sample
        (``x(k+1) = A x + B1 u(k) + B2 u(k-1)``, from the continuous model ``logm(A) / h``;
        formulations/real-plants-hunt.toml). The truth is the augmented closed loop.
    sat : float
        Actuator saturation at ``sat`` x the rms of the noiseless closed-loop input; the log
        records the COMMANDED (unclipped) input. 0: none.
    drift : float
        Sensor bias drifting linearly from 0 at the first simulated sample to ``drift`` x rms
        at the last (random sign per state): a gyro or a thermocouple warming up.
    quant : float
        Sensor quantization step, as a fraction of rms (``y = q round(y / q)``, applied last):
        an encoder or an ADC. Counts as measurement noise of std ``q / sqrt(12)`` for
        ``noise_std = "true"``.
    color : float
        Pole of the measurement noise, in [0, 1): ``e(k) = color e(k-1) + sqrt(1 - color^2)
        w(k)`` with the std ``meas`` x rms kept (a sensor's own low-pass filter). 0: white.
    step : float
        A load that changes mid-window: a constant disturbance of ``step`` x rms (random sign
        per state) added to x(k+1) from a sample drawn uniformly in the middle 30-70 % of the
        window on.
    jump : float
        A sensor that jumps mid-window: a bias of ``jump`` x rms (random sign per state) on the
        recorded states from that sample on (the same sample as ``step``).
    """

    name: str
    meas: float = 0.0
    proc: float = 0.0
    bias: float = 0.0
    units: tuple[float, ...] | None = None
    delay: float = 0.0
    sat: float = 0.0
    drift: float = 0.0
    quant: float = 0.0
    color: float = 0.0
    step: float = 0.0
    jump: float = 0.0

    @classmethod
    def from_toml(cls, d: Any, path: str) -> Condition:
        """A ``conditions`` entry: a name of :data:`CONDITIONS` or a table
        ``{name, meas, proc, bias, units, delay, sat, drift, quant, color, step, jump}``.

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
        keys = ("meas", "proc", "bias", "delay", "sat", "drift", "quant", "color", "step", "jump")
        spec_unknown(d, ("name", "units") + keys, path)
        levels = {k: spec_get(d, k, path, float, 0.0) for k in keys}
        for k, val in levels.items():
            if val < 0:
                raise SpecError(f"{path}.{k}: expected a level >= 0, got {val}")
        if not levels["delay"] < 1:
            raise SpecError(f"{path}.delay: expected a fraction of the sampling period in "
                            f"[0, 1), got {levels['delay']}")
        if not levels["color"] < 1:
            raise SpecError(f"{path}.color: expected a noise pole in [0, 1), got "
                            f"{levels['color']}")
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
    B2 : ndarray, optional
        With an unmodelled computation delay: ``x(k+1) = A x + B u(k) + B2 u(k-1)`` (B is B1).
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
    B2: np.ndarray | None = None

    def score(self, F: np.ndarray) -> tuple[float, float]:
        """:func:`evaluate_gain` on the true plant, with the computation delay when there is
        one (the target poles matched to n of the n + m eigenvalues of
        ``[[A + B F, B2], [F, 0]]``)."""
        if self.B2 is None:
            return evaluate_gain(self.A, self.B, F, self.poles)
        F = np.asarray(F, dtype=float)
        m = self.B.shape[1]
        if F.shape != (m, self.A.shape[0]) or not np.isfinite(F).all():
            return math.inf, math.inf
        lam = np.linalg.eigvals(np.block([[self.A + self.B @ F, self.B2],
                                          [F, np.zeros((m, m))]]))
        return bottleneck(self.poles, lam), float(np.max(np.abs(lam)))

    @property
    def true_noise_std(self) -> tuple[float, ...] | None:
        """The noise level handed to ``eiv`` for ``noise_std = "true"`` (module docstring)."""
        for s in (self.meas_std, self.proc_std):
            if np.any(s > 0):
                return tuple(float(v) for v in s)
        return None


def split_delay(A: np.ndarray, B: np.ndarray, h: float,
                frac: float) -> tuple[np.ndarray, np.ndarray]:
    """``(B1, B2)`` of a ZOH plant whose input is applied ``frac * h`` after the sample:
    ``x(k+1) = A x + B1 u(k) + B2 u(k-1)``; the continuous model from ``logm(A) / h``."""
    from scipy.linalg import expm, logm

    n = A.shape[0]
    Ac = logm(A) / h
    if np.max(np.abs(np.imag(Ac))) > 1e-9 * max(1.0, float(np.max(np.abs(Ac)))):
        raise SpecError("condition.delay: the plant has no real continuous model (logm(A))")
    Ac = np.real(Ac)

    def gamma(t: float) -> np.ndarray:  # int_0^t expm(Ac s) ds
        M = np.zeros((2 * n, 2 * n))
        M[:n, :n] = Ac
        M[:n, n:] = np.eye(n)
        return expm(M * t)[:n, n:]

    Bc = np.linalg.solve(gamma(h), B)
    tau = frac * h
    return gamma(h - tau) @ Bc, expm(Ac * (h - tau)) @ gamma(tau) @ Bc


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
    B1, B2 = (B, None) if not condition.delay else split_delay(A, B, plant.h, condition.delay)
    lim = math.inf
    if condition.sat:
        ut = F0 @ xt[:, :K] + v
        lim = condition.sat * np.sqrt(np.mean(ut[:, burn_in:] ** 2, axis=1))
    e = rng_e.standard_normal((n, K + 1)) * (condition.meas * rms)[:, None]
    w = rng_e.standard_normal((n, K)) * (condition.proc * rms)[:, None]
    b = condition.bias * rms * rng_e.choice([-1.0, 1.0], n)
    b = b[:, None] + _drift(condition, rms, K, rng_e)
    if condition.color:  # AR(1) with the same std, started stationary
        a = condition.color
        for k in range(1, K + 1):
            e[:, k] = a * e[:, k - 1] + math.sqrt(1 - a * a) * e[:, k]
    w, b = _steps(condition, rms, burn_in, plant.window, w, b, rng_e)
    x = np.zeros((n, K + 1))
    y = np.zeros((n, K + 1))
    u = np.zeros((m, K))
    for k in range(K):
        y[:, k] = _sensor(x[:, k] + b[:, k] + e[:, k], condition.quant * rms)
        u[:, k] = F0 @ y[:, k] + v[:, k]
        ua = np.clip(u[:, k], -lim, lim) if condition.sat else u[:, k]
        if B2 is None:
            x[:, k + 1] = A @ x[:, k] + B @ ua + w[:, k]
        else:
            up = np.clip(u[:, k - 1], -lim, lim) if k else np.zeros(m)
            x[:, k + 1] = A @ x[:, k] + B1 @ ua + B2 @ up + w[:, k]
    y[:, K] = _sensor(x[:, K] + b[:, K] + e[:, K], condition.quant * rms)
    s = np.ones(n)
    if condition.units is not None:
        given = np.asarray(condition.units, dtype=float)[:n]
        s[: given.size] = given
    sl = slice(burn_in, K + 1)
    traj = Trajectory(s[:, None] * y[:, sl], u[:, burn_in:], v[:, burn_in:], h=plant.h,
                      x_true=s[:, None] * x[:, sl],
                      meta={"plant": plant.name, "condition": condition.name, "seed": seed})
    meas = math.hypot(condition.meas, condition.quant / math.sqrt(12.0))
    return Case(plant.name, condition.name, int(seed), traj, s[:, None] * A / s[None, :],
                s[:, None] * B1, F0 / s[None, :], plant.poles, s * meas * rms,
                s * condition.proc * rms, None if B2 is None else s[:, None] * B2)


def _drift(condition: Condition, rms: np.ndarray, K: int,
           rng: np.random.Generator) -> np.ndarray:
    """The drifting part of the sensor bias, shape (n, K + 1) (zeros without drift)."""
    if not condition.drift:
        return np.zeros((rms.size, K + 1))
    sign = rng.choice([-1.0, 1.0], rms.size)
    return (condition.drift * rms * sign)[:, None] * (np.arange(K + 1) / K)[None, :]


def _steps(condition: Condition, rms: np.ndarray, burn_in: int, window: int, w: np.ndarray,
           b: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The process noise w and the sensor bias b with the condition's load step and sensor
    jump added from one sample in the middle 30-70 % of the window on (no draw without
    them: the other conditions' data are unchanged)."""
    if not (condition.step or condition.jump):
        return w, b
    ks = burn_in + int(rng.uniform(0.3, 0.7) * window)
    w, b = w.copy(), b.copy()
    w[:, ks:] += (condition.step * rms * rng.choice([-1.0, 1.0], rms.size))[:, None]
    b[:, ks:] += (condition.jump * rms * rng.choice([-1.0, 1.0], rms.size))[:, None]
    return w, b


def _sensor(y: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Quantize a reading to the steps ``q`` (no step where ``q`` is 0)."""
    if not np.any(q):
        return y
    return np.where(q > 0, q * np.round(y / np.where(q > 0, q, 1.0)), y)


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


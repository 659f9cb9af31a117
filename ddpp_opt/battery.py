"""A battery of real-plant tests: plants x conditions x seeds x methods, scored on the TRUE plant.

Issue 11, deliverable 7. Every placement is judged against the true (A, B): the pole error is
the bottleneck distance (optimal pairing, :func:`ddpp_opt.metrics.eig_distance`) between
``eig(A + B F)`` and the target poles; a row is *bad* if the true closed loop is unstable
(spectral radius >= 1), its pole error exceeds ``bad_tol`` (0.1) or F is not finite, and *good*
if the pole error is at most ``good_tol`` (0.02). :func:`summarize` reports, per (plant,
condition, method), the median pole error and, over the labels the spec names, how often the
status is not ``"optimal"`` on bad rows (the verdict's hit rate) and on good rows (false alarms).

Plants (all discrete time; continuous models are discretized by ZOH with
:func:`scipy.signal.cont2discrete`):

``batch-reactor``
    The 4x2 batch reactor of Kautsky, Nichols and Van Dooren (1985), example 1,
    ``B = [[0, 0], [5.679, 0], [1.136, -3.146], [1.136, 0]]``, h = 0.1; open-loop unstable
    (1.99, 0.064).
``batch-reactor-15``
    The same with a window of only 15 samples.
``two-mass-spring``
    Two unit masses, spring k = 1, light damper c = 0.02 (zeta = c / sqrt(2) = 0.014 on the
    flexible mode), force on mass 1; states (x1, x2, v1, v2); rigid-body double integrator; h = 0.1.
``light-modes``
    Two lightly damped modes (w = 1 and 3 rad/s, zeta = 0.01), one input acting on both
    velocities; states (q1, dq1, q2, dq2); h = 0.1.
``cartpole-fast``
    Cart-pole linearized upright (cart 1 kg, point mass 0.1 kg at 0.5 m, g = 9.81), states
    (x, dx, theta, dtheta), force input, h = 0.02 (unstable pole at exp(4.6 h)).
``random-6x2``
    A seeded random 6x2 discrete plant, A scaled to spectral radius 1.05, h = 1.
``scipy-real``, ``scipy-car``, ``scipy-car-5``, ``scipy-tricky-b1``, ``scipy-mc-6x5``,
``scipy-big-11x10``
    The continuous systems of scipy's ``TestPlacePoles``: ``test_real`` (the batch reactor's A
    with B read row by row from the same eight numbers, which is not the KNV B; h = 0.1),
    ``test_complex`` (the 4x2 car model, h = 0.1; its 5x2 variant, h = 0.05; the 6x5 Monte
    Carlo case, eigenvalues up to 7e3, h = 2e-4; the 11x10 ``big_A``, h = 2e-4) and
    ``test_tricky_B`` (the batch reactor with the single input column ``[0, 0, 1, 5]``,
    h = 0.1).

Initial gain: discrete LQR with Q = I, R = I in the plant's own units,
``F0 = -K`` (:func:`scipy.linalg.solve_discrete_are` gives K for ``A - B K``).
Target poles: the LQR closed-loop poles with their magnitudes multiplied by ``shrink``
(default 0.9, angles kept), a stable self-conjugate set; real poles closer than 1e-3 (only
``scipy-big-11x10``: a triple pole) are spread 0.01 apart; they are passed to ``place`` in
MATLAB ``sort`` order (by magnitude; for m >= 2 the order changes the library's block-companion
realization and with it the noisy answers). A plant entry may give ``poles`` (used as given).

Conditions (levels relative to each state's rms over the window of the noiseless closed-loop
run with the same excitation): ``none``; ``meas-1e-3``, ``meas-1e-2`` (white measurement noise);
``proc-1e-3`` (white process noise added to x(k+1)); ``bias-1e-2`` (a constant sensor bias of
1e-2 rms per state, random sign, plus measurement noise 1e-4); ``units`` (noiseless, states
recorded in units S = diag(1e-6, 1, 1, 1e3, 1, ...); the true plant is then
(S A S^-1, S B), which has the same closed-loop poles for the same physical gain).

Simulation: x(0) = 0, ``u(k) = F0 y(k) + v(k)`` with y the MEASURED state (noise and bias
included), excitation ``v ~ U(-a, a)`` per input (a = 1 for every plant: the plants are linear
and all noise levels are relative, so a only sets the scale; state rms 0.007-1.8, input rms
0.5-1), ``burn_in`` = 100 samples dropped
before the window of N samples (default 240). The excitation is drawn from
``(seed, plant)`` and the noise from ``(seed, plant, condition)``, so every condition of one
seed sees the same excitation, and every row is reproducible from its seed.

The true noise level given to ``eiv`` (``noise_std = "true"`` in the spec) is the measurement
noise std per recorded channel; where the condition has no measurement noise it is the
process-noise std (the closest errors-in-variables reading); noiseless conditions get the
default (equal weights).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
import warnings
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg
import scipy.signal

from .data import Trajectory
from .errors import DDPPError, SpecError
from .metrics import eig_distance, matlab_sort
from .validate import read_toml, spec_get, spec_unknown

__all__ = [
    "CONDITIONS",
    "PLANTS",
    "BatterySpec",
    "Case",
    "Condition",
    "Plant",
    "c2d",
    "evaluate_gain",
    "load_spec",
    "lqr_gain",
    "main",
    "make_case",
    "make_plant",
    "markdown",
    "run_battery",
    "summarize",
]


# ---------------------------------------------------------------------------------- plants
def c2d(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization of ``dx/dt = A x + B u`` with period ``h``."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n = A.shape[0]
    Ad, Bd, *_ = scipy.signal.cont2discrete((A, B, np.eye(n), np.zeros((n, B.shape[1]))), h,
                                            method="zoh")
    return np.asarray(Ad), np.asarray(Bd)


def lqr_gain(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Discrete LQR gain with Q = I, R = I, as ``F = -K`` (closed loop ``A + B F``)."""
    n, m = B.shape
    P = scipy.linalg.solve_discrete_are(A, B, np.eye(n), np.eye(m))
    K = np.linalg.solve(np.eye(m) + B.T @ P @ B, B.T @ P @ A)
    return -K


@dataclass(frozen=True, eq=False)
class Plant:
    """A discrete-time test plant with its initial gain and target poles.

    Attributes
    ----------
    name : str
    A, B : ndarray
        The true discrete-time model ``x(k+1) = A x(k) + B u(k)``.
    h : float
        Sampling period [s] (1 for plants defined in discrete time).
    F0 : ndarray, shape (m, n)
        Stabilizing initial gain (discrete LQR, Q = I, R = I), ``u = F0 x + v``.
    poles : ndarray
        Target poles (self-conjugate, inside the unit circle).
    window : int
        Window length N of the data handed to ``place``.
    amplitude : float
        Excitation amplitude a of ``v ~ U(-a, a)``.
    """

    name: str
    A: np.ndarray
    B: np.ndarray
    h: float
    F0: np.ndarray
    poles: np.ndarray
    window: int = 240
    amplitude: float = 1.0

    @property
    def n(self) -> int:
        """Number of states."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """Number of inputs."""
        return self.B.shape[1]


_KNV_A = np.array([1.380, -0.2077, 6.715, -5.676, -0.5814, -4.290, 0, 0.6750, 1.067, 4.273,
                   -6.654, 5.893, 0.0480, 4.273, 1.343, -2.104]).reshape(4, 4)
_KNV_B = np.array([[0, 0], [5.679, 0], [1.136, -3.146], [1.136, 0]])
# scipy's test_real reads the same eight numbers row by row: a different (still controllable) B
_SCIPY_REAL_B = np.array([0, 5.679, 1.136, 1.136, 0, 0, -3.146, 0], dtype=float).reshape(4, 2)
_CAR_A = np.array([[0, 7, 0, 0], [0, 0, 0, 7 / 3.0], [0, 0, 0, 0], [0, 0, 0, 0]])
_CAR_B = np.array([[0, 0], [0, 0], [1, 0], [0, 1]], dtype=float)
_CAR5_A = np.array([0, 7, 0, 0, 0, 0, 0, 7 / 3.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 5, 0, 0, 0,
                    0, 9]).reshape(5, 5)
_CAR5_B = np.array([0, 0, 0, 0, 1, 0, 0, 1, 2, 3], dtype=float).reshape(5, 2)
_MC_A = np.array([-2148, -2902, -2267, -598, -1722, -1829, -165, -283, -2546, -167, -754, -2285,
                  -543, -1700, -584, -2978, -925, -1300, -1583, -984, -386, -2650, -764, -897,
                  -517, -1598, 2, -1709, -291, -338, -153, -1804, -1106, -1168, -867, -2297],
                 dtype=float).reshape(6, 6)
_MC_B = np.array([-108, -374, -524, -1285, -1232, -161, -1204, -672, -637, -15, -483, -23, -931,
                  -780, -1245, -1129, -1290, -1502, -952, -1374, -62, -964, -930, -939, -792,
                  -756, -1437, -491, -1543, -686], dtype=float).reshape(6, 5)


def _two_mass(c: float = 0.02, k: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [-k, k, -c, c], [k, -k, c, -c]], dtype=float)
    B = np.array([[0], [0], [1], [0]], dtype=float)
    return A, B


def _light_modes(w: Sequence[float] = (1.0, 3.0), zeta: float = 0.01) -> tuple[np.ndarray,
                                                                                 np.ndarray]:
    A = scipy.linalg.block_diag(*[np.array([[0, 1], [-wi**2, -2 * zeta * wi]]) for wi in w])
    B = np.array([[0], [1], [0], [1]], dtype=float)
    return A, B


def _cartpole(M: float = 1.0, mp: float = 0.1, ell: float = 0.5,
              g: float = 9.81) -> tuple[np.ndarray, np.ndarray]:
    A = np.array([[0, 1, 0, 0], [0, 0, -mp * g / M, 0], [0, 0, 0, 1],
                  [0, 0, (M + mp) * g / (M * ell), 0]])
    B = np.array([[0], [1 / M], [0], [-1 / (M * ell)]])
    return A, B


def _big() -> tuple[np.ndarray, np.ndarray]:
    A = np.ones((11, 11)) - np.eye(11)
    B = np.ones((11, 10)) - np.diag([1.0] * 10, 1)[:, 1:]
    A[:6, :6] = _MC_A
    B[:6, :5] = _MC_B
    return A, B


def _random(n: int = 6, m: int = 2, rho: float = 1.05, seed: int = 0) -> tuple[np.ndarray,
                                                                               np.ndarray]:
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= rho / np.max(np.abs(np.linalg.eigvals(A)))
    return A, rng.standard_normal((n, m))


# name -> (continuous (A, B) builder or None for discrete, default h, default window)
_CATALOGUE: dict[str, tuple[Callable[[], tuple[np.ndarray, np.ndarray]], bool, float, int]] = {
    "batch-reactor": (lambda: (_KNV_A, _KNV_B), True, 0.1, 240),
    "batch-reactor-15": (lambda: (_KNV_A, _KNV_B), True, 0.1, 15),
    "two-mass-spring": (_two_mass, True, 0.1, 240),
    "light-modes": (_light_modes, True, 0.1, 240),
    "cartpole-fast": (_cartpole, True, 0.02, 240),
    "random-6x2": (_random, False, 1.0, 240),
    "scipy-real": (lambda: (_KNV_A, _SCIPY_REAL_B), True, 0.1, 240),
    "scipy-car": (lambda: (_CAR_A, _CAR_B), True, 0.1, 240),
    "scipy-car-5": (lambda: (_CAR5_A, _CAR5_B), True, 0.05, 240),
    "scipy-tricky-b1": (lambda: (_KNV_A, np.array([[0.0], [0.0], [1.0], [5.0]])), True, 0.1, 240),
    "scipy-mc-6x5": (lambda: (_MC_A, _MC_B), True, 2e-4, 240),
    "scipy-big-11x10": (_big, True, 2e-4, 240),
}
PLANTS: tuple[str, ...] = tuple(_CATALOGUE)
"""Names accepted by :func:`make_plant`."""


def _spread(p: np.ndarray, tol: float = 1e-3, step: float = 0.01) -> np.ndarray:
    """Real poles within ``tol`` of each other are spread ``step`` apart around their mean
    (repeated target poles make the true poles hypersensitive; not what this battery tests)."""
    p = np.where(np.abs(p.imag) < 1e-12, p.real + 0j, p)
    real = np.sort(p[p.imag == 0].real)
    groups: list[list[float]] = []
    for r in real:
        if groups and r - groups[-1][-1] < tol:
            groups[-1].append(float(r))
        else:
            groups.append([float(r)])
    spread = [float(np.mean(g)) + step * (j - (len(g) - 1) / 2) for g in groups
              for j in range(len(g))]
    return np.concatenate([np.array(spread, dtype=complex), p[p.imag != 0]])


def make_plant(name: str, *, h: float | None = None, window: int | None = None,
               amplitude: float = 1.0, shrink: float = 0.9, seed: int = 0,
               poles: Sequence[complex] | None = None) -> Plant:
    """Build a catalogue plant (see the module docstring for the list).

    Parameters
    ----------
    name : str
        One of :data:`PLANTS`.
    h : float, optional
        Sampling period (default per plant); ignored for plants defined in discrete time.
    window : int, optional
        Window length N (default 240, 15 for ``batch-reactor-15``).
    amplitude : float
        Excitation amplitude a.
    shrink : float
        Target poles = LQR closed-loop poles times ``shrink`` (ignored when ``poles`` given).
    seed : int
        Seed of the random plant (``random-6x2`` only).
    poles : sequence of complex, optional
        Explicit target poles.

    Raises
    ------
    SpecError
        Unknown name (the message lists the valid ones) or bad values.
    """
    if name not in _CATALOGUE:
        raise SpecError(f"plant: unknown plant {name!r}; valid: {', '.join(PLANTS)}")
    build, continuous, h0, n0 = _CATALOGUE[name]
    A, B = _random(seed=seed) if name == "random-6x2" else build()
    hh = float(h0 if h is None or not continuous else h)
    if continuous:
        A, B = c2d(A, B, hh)
    F0 = lqr_gain(A, B)
    if poles is None:
        p = matlab_sort(_spread(shrink * np.linalg.eigvals(A + B @ F0)))
    else:
        p = np.asarray(poles, dtype=complex)
        if p.size != A.shape[0]:
            raise SpecError(f"plant.poles: expected {A.shape[0]} poles for {name}, got {p.size}")
    if not np.all(np.abs(p) < 1):
        raise SpecError(f"plant {name}: target poles must lie inside the unit circle")
    for a in (A, B, F0):
        a.setflags(write=False)
    return Plant(name, A, B, hh, F0, p, int(n0 if window is None else window), float(amplitude))


# ------------------------------------------------------------------------------ conditions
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


# ------------------------------------------------------------------------------ evaluation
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


# ------------------------------------------------------------------------------------ spec
@dataclass(frozen=True, eq=False)
class BatterySpec:
    """A validated battery specification (see ``formulations/real-plants.toml``).

    Attributes
    ----------
    title : str
    plants : tuple of Plant
    conditions : tuple of Condition
    seeds : tuple of int
    methods : dict
        label -> keyword arguments of :func:`ddpp_opt.place` (``noise_std = "true"`` is
        replaced by the case's true noise level).
    verdict_labels : tuple of str
        Labels counted in the verdict hit rates (ls and tls).
    auto_label : str or None
        The label scored against ``compare_labels`` and ``eiv_label``.
    compare_labels : tuple of str
    eiv_label : str or None
    burn_in : int
    bad_tol, good_tol : float
    """

    title: str
    plants: tuple[Plant, ...]
    conditions: tuple[Condition, ...]
    seeds: tuple[int, ...]
    methods: dict[str, dict[str, Any]]
    verdict_labels: tuple[str, ...] = ("ls", "tls")
    auto_label: str | None = "auto"
    compare_labels: tuple[str, ...] = ("ls", "tls", "two-step", "iv")
    eiv_label: str | None = "eiv-true"
    burn_in: int = 100
    bad_tol: float = 0.1
    good_tol: float = 0.02
    source: str = field(default="")


_TOP = ("kind", "title", "seeds", "burn_in", "bad_tol", "good_tol", "plants", "conditions",
        "methods", "verdict", "auto")
_PLANT_KEYS = ("name", "h", "window", "amplitude", "shrink", "seed", "poles")
_COND_KEYS = ("name", "meas", "proc", "bias", "units")


def _parse_poles(value: Any, path: str) -> list[complex]:
    out: list[complex] = []
    for i, p in enumerate(value):
        if isinstance(p, (int, float)) and not isinstance(p, bool):
            out.append(complex(p))
        elif isinstance(p, list) and len(p) == 2 and all(isinstance(q, (int, float)) for q in p):
            out.append(complex(p[0], p[1]))
        else:
            raise SpecError(f"{path}[{i}]: expected a number or [re, im], got {p!r}")
    return out


def load_spec(source: str | Path | dict[str, Any]) -> BatterySpec:
    """Read and validate a battery specification (a TOML path or its parsed dict).

    Raises
    ------
    SpecError
        Unreadable file, unknown or missing keys, wrong types, unknown plant or condition
        names; the message names the key.
    """
    raw = source if isinstance(source, dict) else read_toml(source)
    spec_unknown(raw, _TOP, "")
    if spec_get(raw, "kind", "", str, "battery") != "battery":
        raise SpecError(f"kind: expected \"battery\", got {raw['kind']!r}")
    title = spec_get(raw, "title", "", str, "battery")
    seeds = spec_get(raw, "seeds", "", int, 5)
    if seeds < 1:
        raise SpecError(f"seeds: expected an integer >= 1, got {seeds}")
    burn_in = spec_get(raw, "burn_in", "", int, 100)
    if burn_in < 0:
        raise SpecError(f"burn_in: expected an integer >= 0, got {burn_in}")
    bad_tol = spec_get(raw, "bad_tol", "", float, 0.1)
    good_tol = spec_get(raw, "good_tol", "", float, 0.02)

    plants = []
    for i, d in enumerate(spec_get(raw, "plants", "", list)):
        path = f"plants[{i}]"
        if isinstance(d, str):
            d = {"name": d}
        if not isinstance(d, dict):
            raise SpecError(f"{path}: expected a plant name or a table, got {d!r}")
        spec_unknown(d, _PLANT_KEYS, path)
        name = spec_get(d, "name", path, str)
        if name not in _CATALOGUE:
            raise SpecError(f"{path}.name: unknown plant {name!r}; valid: {', '.join(PLANTS)}")
        poles = d.get("poles")
        if poles is not None:
            poles = _parse_poles(spec_get(d, "poles", path, list), f"{path}.poles")
        window = spec_get(d, "window", path, int, None)
        if window is not None and window < 2:
            raise SpecError(f"{path}.window: expected an integer >= 2, got {window}")
        plants.append(make_plant(
            name, h=spec_get(d, "h", path, float, None), window=window,
            amplitude=spec_get(d, "amplitude", path, float, 1.0),
            shrink=spec_get(d, "shrink", path, float, 0.9),
            seed=spec_get(d, "seed", path, int, 0), poles=poles))

    conditions = []
    for i, d in enumerate(spec_get(raw, "conditions", "", list)):
        path = f"conditions[{i}]"
        if isinstance(d, str):
            if d not in CONDITIONS:
                raise SpecError(f"{path}: unknown condition {d!r}; valid: "
                                f"{', '.join(CONDITIONS)} (or a table with name, meas, proc, "
                                f"bias, units)")
            conditions.append(CONDITIONS[d])
            continue
        if not isinstance(d, dict):
            raise SpecError(f"{path}: expected a condition name or a table, got {d!r}")
        spec_unknown(d, _COND_KEYS, path)
        levels = {k: spec_get(d, k, path, float, 0.0) for k in ("meas", "proc", "bias")}
        for k, val in levels.items():
            if val < 0:
                raise SpecError(f"{path}.{k}: expected a level >= 0, got {val}")
        units = spec_get(d, "units", path, list, None)
        if units is not None:
            if not units or not all(isinstance(q, (int, float)) and not isinstance(q, bool)
                                    and q > 0 for q in units):
                raise SpecError(f"{path}.units: expected a list of positive numbers, got {units}")
            units = tuple(float(q) for q in units)
        conditions.append(Condition(spec_get(d, "name", path, str), units=units, **levels))

    methods: dict[str, dict[str, Any]] = {}
    for i, d in enumerate(spec_get(raw, "methods", "", list)):
        path = f"methods[{i}]"
        if not isinstance(d, dict):
            raise SpecError(f"{path}: expected a table, got {d!r}")
        opts = dict(d)
        label = spec_get(opts, "label", path, str)
        spec_get(opts, "method", path, str)
        if label in methods:
            raise SpecError(f"{path}.label: duplicate label {label!r}")
        ns = opts.get("noise_std")
        if isinstance(ns, str) and ns != "true":
            raise SpecError(f"{path}.noise_std: expected \"true\" or a list of numbers, got {ns!r}")
        del opts["label"]
        methods[label] = opts

    verdict = spec_get(raw, "verdict", "", dict, {})
    spec_unknown(verdict, ("labels",), "verdict")
    auto = spec_get(raw, "auto", "", dict, {})
    spec_unknown(auto, ("label", "compare", "eiv"), "auto")
    vlabels = tuple(spec_get(verdict, "labels", "verdict", list, ["ls", "tls"]))
    compare = tuple(spec_get(auto, "compare", "auto", list, ["ls", "tls", "two-step", "iv"]))
    for key, labels in (("verdict.labels", vlabels), ("auto.compare", compare)):
        for lab in labels:
            if not isinstance(lab, str):
                raise SpecError(f"{key}: expected method labels (strings), got {lab!r}")
    return BatterySpec(title, tuple(plants), tuple(conditions), tuple(range(seeds)), methods,
                       vlabels, spec_get(auto, "label", "auto", str, "auto"), compare,
                       spec_get(auto, "eiv", "auto", str, "eiv-true"), burn_in, bad_tol,
                       good_tol, str(source) if not isinstance(source, dict) else "")


# ---------------------------------------------------------------------------------- runner
def _place_row(case: Case, label: str, options: dict[str, Any], bad_tol: float,
               good_tol: float) -> dict[str, Any]:
    from .place import place

    opts = dict(options)
    if opts.get("noise_std") == "true":
        ns = case.true_noise_std
        if ns is None:
            del opts["noise_std"]
        else:
            opts["noise_std"] = ns
    row: dict[str, Any] = {"plant": case.plant, "condition": case.condition, "seed": case.seed,
                           "method": label}
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            p = place(case.traj, case.poles, **opts)
            F, status, message, cond_T = p.F, p.status.value, p.message, float(p.cond_T)
        except DDPPError as exc:
            F, status, message, cond_T = None, "error", f"{type(exc).__name__}: {exc}", math.nan
        except Exception as exc:  # a library bug must not end a long run; it is a row
            F, status, message, cond_T = None, "crash", f"{type(exc).__name__}: {exc}", math.nan
            print(f"battery: place() crashed on {case.plant} {case.condition} seed {case.seed} "
                  f"{label}: {message}", file=sys.stderr)
    seconds = time.perf_counter() - t0
    err, rho = (math.inf, math.inf) if F is None else evaluate_gain(case.A, case.B, F,
                                                                      case.poles)
    bad = not (rho < 1 and err <= bad_tol)
    row.update(status=status, message=message, pole_error=err, rho=rho, bad=bad,
               good=bool(err <= good_tol), cond_T=cond_T, seconds=seconds,
               warnings="; ".join(sorted({f"{w.category.__name__}: {w.message}"
                                          for w in caught})))
    return row


def run_battery(
    spec_or_path: BatterySpec | str | Path | dict[str, Any],
    seeds: int | Sequence[int] | None = None,
    methods: Sequence[str] | dict[str, dict[str, Any]] | None = None,
    progress: bool | Callable[[int, int, dict[str, Any]], None] | None = None,
    *,
    plants: Sequence[str] | None = None,
    conditions: Sequence[str] | None = None,
) -> list[dict[str, Any]]:
    """Run every plant x condition x seed x method and score it on the true plant.

    Parameters
    ----------
    spec_or_path : BatterySpec, path or dict
        The specification (see :func:`load_spec`).
    seeds : int or sequence of int, optional
        A count (seeds 0 ... seeds - 1) or explicit seeds; default: the spec's.
    methods : sequence of str or dict, optional
        A subset of the spec's labels, or ``{label: place() keyword arguments}``.
    progress : bool or callable, optional
        True prints one line per placement to stderr; a callable gets
        ``(done, total, row)``.
    plants, conditions : sequence of str, optional
        Restrict to these plant / condition names.

    Returns
    -------
    list of dict
        One row per placement: plant, condition, seed, method, status, message, pole_error,
        rho, bad, good, cond_T, seconds, warnings. ``status`` is ``"error"`` when ``place``
        raised a :class:`~ddpp_opt.errors.DDPPError` and ``"crash"`` for any other exception
        (the message holds it; a crash is also reported on stderr).
    """
    spec = spec_or_path if isinstance(spec_or_path, BatterySpec) else load_spec(spec_or_path)
    if seeds is None:
        seed_list: Sequence[int] = spec.seeds
    elif isinstance(seeds, int):
        seed_list = range(seeds)
    else:
        seed_list = [int(s) for s in seeds]
    if methods is None:
        meths = spec.methods
    elif isinstance(methods, dict):
        meths = {str(k): dict(v) for k, v in methods.items()}
    else:
        missing = [lab for lab in methods if lab not in spec.methods]
        if missing:
            raise SpecError(f"methods: unknown label(s) {missing}; valid: "
                            f"{', '.join(spec.methods)}")
        meths = {lab: spec.methods[lab] for lab in methods}
    pls = [p for p in spec.plants if plants is None or p.name in plants]
    cds = [c for c in spec.conditions if conditions is None or c.name in conditions]
    total = len(pls) * len(cds) * len(seed_list) * len(meths)
    if progress is True:
        def report(i: int, tot: int, row: dict[str, Any]) -> None:
            print(f"[{i}/{tot}] {row['plant']} {row['condition']} seed {row['seed']} "
                  f"{row['method']}: {row['status']} pole error {row['pole_error']:.3g} "
                  f"({row['seconds']:.2f} s)", file=sys.stderr, flush=True)
        cb: Callable[[int, int, dict[str, Any]], None] | None = report
    else:
        cb = progress or None
    rows: list[dict[str, Any]] = []
    for plant in pls:
        for cond in cds:
            for seed in seed_list:
                case = make_case(plant, cond, int(seed), burn_in=spec.burn_in)
                for label, opts in meths.items():
                    row = _place_row(case, label, opts, spec.bad_tol, spec.good_tol)
                    rows.append(row)
                    if cb is not None:
                        cb(len(rows), total, row)
    return rows


# --------------------------------------------------------------------------------- summary
def _median(values: list[float]) -> float:
    return float(np.median(values)) if values else math.nan


def _verdict(rows: list[dict[str, Any]]) -> dict[str, Any]:
    bad = [r for r in rows if r["bad"]]
    good = [r for r in rows if r["good"]]
    bad_flag = sum(r["status"] != "optimal" for r in bad)
    good_flag = sum(r["status"] != "optimal" for r in good)
    return {"placements": len(rows), "bad": len(bad), "bad_flagged": bad_flag,
            "bad_optimal": len(bad) - bad_flag,
            "hit_rate": bad_flag / len(bad) if bad else math.nan,
            "good": len(good), "good_flagged": good_flag,
            "false_alarm_rate": good_flag / len(good) if good else math.nan}


def summarize(rows: list[dict[str, Any]], spec: BatterySpec | None = None) -> dict[str, Any]:
    """Per-cell medians, verdict hit rates and the ``auto`` ratios.

    Parameters
    ----------
    rows : list of dict
        The output of :func:`run_battery`.
    spec : BatterySpec, optional
        Gives ``verdict_labels``, ``auto_label``, ``compare_labels`` and ``eiv_label``
        (default: ls/tls, "auto", ls/tls/two-step/iv, "eiv-true").

    Returns
    -------
    dict
        ``cells``: list of {plant, condition, method, n, median_pole_error, bad, good,
        optimal, bad_optimal}; ``verdict``: {labels, placements, bad, bad_flagged,
        bad_optimal, hit_rate (target >= 0.95), good, good_flagged, false_alarm_rate (target
        <= 0.10)} over the verdict labels, with the same per condition (``by_condition``) and
        per plant (``by_plant``);
        ``auto``: per (plant, condition) ratios of the auto median to the best compare median
        and to the eiv median, with counts (None when the rows hold no auto label).
    """
    vlabels = spec.verdict_labels if spec else ("ls", "tls")
    alabel = spec.auto_label if spec else "auto"
    clabels = spec.compare_labels if spec else ("ls", "tls", "two-step", "iv")
    elabel = spec.eiv_label if spec else "eiv-true"
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["plant"], r["condition"], r["method"]), []).append(r)
    cells = []
    med: dict[tuple[str, str, str], float] = {}
    for (pl, cd, me), rs in groups.items():
        opt = [r["status"] == "optimal" for r in rs]
        med[(pl, cd, me)] = m_ = _median([r["pole_error"] for r in rs])
        cells.append({"plant": pl, "condition": cd, "method": me, "n": len(rs),
                      "median_pole_error": m_, "bad": sum(r["bad"] for r in rs),
                      "good": sum(r["good"] for r in rs), "optimal": sum(opt),
                      "bad_optimal": sum(r["bad"] and o for r, o in zip(rs, opt))})
    vr = [r for r in rows if r["method"] in vlabels]
    verdict = _verdict(vr)
    verdict["labels"] = list(vlabels)
    verdict["by_condition"] = {cd: _verdict([r for r in vr if r["condition"] == cd])
                               for cd in dict.fromkeys(r["condition"] for r in vr)}
    verdict["by_plant"] = {pl: _verdict([r for r in vr if r["plant"] == pl])
                           for pl in dict.fromkeys(r["plant"] for r in vr)}
    auto = None
    if alabel and any(r["method"] == alabel for r in rows):
        per = []
        for pl, cd in dict.fromkeys((r["plant"], r["condition"]) for r in rows):
            a = med.get((pl, cd, alabel), math.nan)
            best = min((med[(pl, cd, c)] for c in clabels if (pl, cd, c) in med),
                       default=math.nan)
            e = med.get((pl, cd, elabel), math.nan) if elabel else math.nan
            per.append({"plant": pl, "condition": cd, "auto": a, "best": best, "eiv": e,
                        "ratio_best": a / best if best > 0 else (1.0 if a == best else math.inf),
                        "ratio_eiv": a / e if e > 0 else (1.0 if a == e else math.inf)})
        auto = {"label": alabel, "cells": per,
                "within_1.25_best": sum(c["ratio_best"] <= 1.25 for c in per),
                "worse_2x_eiv": sum(c["ratio_eiv"] > 2 for c in per), "n_cells": len(per)}
    return {"cells": cells, "verdict": verdict, "auto": auto}


def _fmt(x: float) -> str:
    return "nan" if x != x else ("inf" if math.isinf(x) else f"{x:.3g}")


def markdown(summary: dict[str, Any]) -> str:
    """Markdown tables of a :func:`summarize` result."""
    cells = summary["cells"]
    methods = list(dict.fromkeys(c["method"] for c in cells))
    keys = list(dict.fromkeys((c["plant"], c["condition"]) for c in cells))
    by = {(c["plant"], c["condition"], c["method"]): c for c in cells}
    out = ["### Median true pole error (bad / n, bad-but-optimal in brackets)", "",
           "| plant | condition | " + " | ".join(methods) + " |",
           "|---|---|" + "---|" * len(methods)]
    for pl, cd in keys:
        vals = []
        for me in methods:
            c = by.get((pl, cd, me))
            vals.append("" if c is None else f"{_fmt(c['median_pole_error'])} "
                        f"({c['bad']}/{c['n']} [{c['bad_optimal']}])")
        out.append(f"| {pl} | {cd} | " + " | ".join(vals) + " |")
    v = summary["verdict"]
    out += ["", f"### Verdict over {', '.join(v['labels'])} ({v['placements']} placements)"]
    for key, head in (("by_condition", "condition"), ("by_plant", "plant")):
        out += ["", f"| {head} | placements | bad | bad flagged | bad but optimal | hit rate "
                "(>= 95%) | good | good flagged | false alarms (<= 10%) |",
                "|---|---|---|---|---|---|---|---|---|"]
        for name, w in [*v.get(key, {}).items(), ("**all**", v)]:
            out.append(f"| {name} | {w['placements']} | {w['bad']} | {w['bad_flagged']} | "
                       f"{w['bad_optimal']} | {_fmt(w['hit_rate'])} | {w['good']} | "
                       f"{w['good_flagged']} | {_fmt(w['false_alarm_rate'])} |")
    per_method: dict[str, list[int]] = {}
    for c in cells:
        t = per_method.setdefault(c["method"], [0, 0, 0, 0])
        t[0] += c["n"]
        t[1] += c["bad"]
        t[2] += c["bad_optimal"]
        t[3] += c["good"]
    out += ["", "### Per method", "", "| method | placements | bad | bad but optimal | good |",
            "|---|---|---|---|---|"]
    out += [f"| {me} | {t[0]} | {t[1]} | {t[2]} | {t[3]} |" for me, t in per_method.items()]
    a = summary.get("auto")
    if a:
        out += ["", f"### `{a['label']}` against the best of the compare labels and eiv", "",
                "| plant | condition | auto | best | ratio | eiv | ratio |",
                "|---|---|---|---|---|---|---|"]
        out += [f"| {c['plant']} | {c['condition']} | {_fmt(c['auto'])} | {_fmt(c['best'])} | "
                f"{_fmt(c['ratio_best'])} | {_fmt(c['eiv'])} | {_fmt(c['ratio_eiv'])} |"
                for c in a["cells"]]
        out += ["", f"within 1.25x best: {a['within_1.25_best']} of {a['n_cells']} cells; "
                f"worse than 2x eiv: {a['worse_2x_eiv']} (target <= 2)"]
    return "\n".join(out) + "\n"


def _json_safe(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None if x != x else ("inf" if x > 0 else "-inf")
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.bool_,)):
        return bool(x)
    return x


def write_rows(rows: list[dict[str, Any]], path: str | Path) -> Path:
    """Write the rows as a tidy CSV."""
    path = Path(path)
    cols = ["plant", "condition", "seed", "method", "status", "pole_error", "rho", "bad", "good",
            "cond_T", "seconds", "message", "warnings"]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    return path


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m ddpp_opt.battery SPEC.toml [--seeds N] [--json] [--out DIR]``.

    Prints the Markdown tables (or, with ``--json``, one JSON object with the summary and the
    rows) on stdout, progress on stderr, and writes ``rows.csv`` and ``summary.md`` to
    ``--out`` (default ``results/<spec stem>``). Returns 0, or 2 on a bad specification.
    """
    ap = argparse.ArgumentParser(prog="ddpp battery", description=__doc__.splitlines()[0])
    ap.add_argument("spec", help="battery specification (TOML)")
    ap.add_argument("--seeds", type=int, default=None, help="number of seeds (default: spec)")
    ap.add_argument("--methods", default=None, help="comma-separated subset of method labels")
    ap.add_argument("--plants", default=None, help="comma-separated subset of plants")
    ap.add_argument("--conditions", default=None, help="comma-separated subset of conditions")
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    ap.add_argument("--out", default=None, help="output directory")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    args = ap.parse_args(argv)

    def split(s: str | None) -> list[str] | None:
        return None if s is None else [t.strip() for t in s.split(",") if t.strip()]

    try:
        spec = load_spec(args.spec)
        if args.seeds is not None and args.seeds < 1:
            raise SpecError(f"--seeds: expected an integer >= 1, got {args.seeds}")
        rows = run_battery(spec, seeds=args.seeds, methods=split(args.methods),
                           progress=not args.quiet, plants=split(args.plants),
                           conditions=split(args.conditions))
    except SpecError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    summary = summarize(rows, spec)
    md = f"## {spec.title}\n\n" + markdown(summary)
    out = Path(args.out) if args.out else Path("results") / Path(args.spec).stem
    out.mkdir(parents=True, exist_ok=True)
    write_rows(rows, out / "rows.csv")
    (out / "summary.md").write_text(md)
    if args.json:
        print(json.dumps(_json_safe({"title": spec.title, "summary": summary, "rows": rows,
                                     "out": str(out)})))
    else:
        print(md, end="")
        print(f"wrote {out / 'rows.csv'} and {out / 'summary.md'}", file=sys.stderr)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

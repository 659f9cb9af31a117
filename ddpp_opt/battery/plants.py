"""The battery's plants: a catalogue of discrete-time test plants with initial gains and
target poles (see :mod:`ddpp_opt.battery` for the list)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
import scipy.signal

from ..errors import SpecError, UncontrollableError
from ..metrics import matlab_sort
from ..simulate import PairSizes
from ..validate import check_controllable

__all__ = ["PLANTS", "Plant", "c2d", "lqr_gain", "make_plant", "user_pair"]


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
class Plant(PairSizes):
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


# ---- stress battery plants (formulations/real-plants-stress.toml, docs/stress-battery.md) ----

def _dc_motor_servo(J: float = 0.01, b: float = 0.1, K: float = 0.01, R: float = 1.0,
                    L: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """DC-motor position servo, states (theta, omega, current), voltage input; the parameters
    of the "DC Motor Speed" example of Control Tutorials for MATLAB & Simulink (CTMS, Univ. of
    Michigan) with the position integrator added (an open-loop pole at s = 0)."""
    A = np.array([[0, 1, 0], [0, -b / J, K / J], [0, -K / L, -R / L]], dtype=float)
    B = np.array([[0], [0], [1 / L]], dtype=float)
    return A, B


def _three_mass_chain(k: float = 1.0, c: float = 0.005) -> tuple[np.ndarray, np.ndarray]:
    """Wall - k - m1 - k - m2 - k - m3 (unit masses, springs k, light dampers c in parallel:
    zeta 0.001-0.004), force on m3 only (non-collocated with the anchored end); states
    (x1, x2, x3, v1, v2, v3)."""
    Kst = k * np.array([[2, -1, 0], [-1, 2, -1], [0, -1, 1]], dtype=float)
    C = (c / k) * Kst
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [-Kst, -C]])
    B = np.array([[0], [0], [0], [0], [0], [1]], dtype=float)
    return A, B


def _b747_longitudinal() -> tuple[np.ndarray, np.ndarray]:
    """Boeing 747 longitudinal dynamics at cruise (Mach 0.8, 40 kft), states (u [ft/s],
    w [ft/s], q [rad/s], theta [rad]), elevator input [rad]; Franklin, Powell & Emami-Naeini,
    Feedback Control of Dynamic Systems (the 747 longitudinal example, after Bryson 1994).
    Lightly damped phugoid, states of very different scales."""
    A = np.array([[-0.006868, 0.01395, 0.0, -32.2],
                  [-0.09055, -0.3151, 773.98, 0.0],
                  [0.0001187, -0.001026, -0.4285, 0.0],
                  [0.0, 0.0, 1.0, 0.0]])
    B = np.array([[-0.000187], [-17.85], [-1.158], [0.0]])
    return A, B


def _ball_beam(m: float = 0.111, R: float = 0.015, g: float = -9.8,
               J: float = 9.99e-6) -> tuple[np.ndarray, np.ndarray]:
    """Ball and beam, state-space form with the beam's angular acceleration as input (CTMS
    "Ball & Beam: System Modeling"): states (r, dr, alpha, dalpha), a chain of four
    integrators (H = -m g / (J / R^2 + m) = 7.0)."""
    H = -m * g / (J / R**2 + m)
    A = np.array([[0, 1, 0, 0], [0, 0, H, 0], [0, 0, 0, 1], [0, 0, 0, 0]], dtype=float)
    B = np.array([[0], [0], [0], [1]], dtype=float)
    return A, B


def _planar_quadrotor(mass: float = 0.18, Ixx: float = 2.5e-4,
                      g: float = 9.81) -> tuple[np.ndarray, np.ndarray]:
    """Planar (y-z) quadrotor linearized at hover (the model of the Penn "Aerial Robotics"
    course, Mellinger & Kumar): states (y, z, phi, dy, dz, dphi), inputs (thrust deviation,
    roll moment); three double integrators, dd y = -g phi, dd z = u1 / m, dd phi = u2 / Ixx."""
    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    A[3, 2] = -g
    B = np.zeros((6, 2))
    B[4, 0] = 1 / mass
    B[5, 1] = 1 / Ixx
    return A, B


def _three_tank(S: float = 0.0154, k13: float = 0.012, k32: float = 0.010,
                k20: float = 0.008) -> tuple[np.ndarray, np.ndarray]:
    """Coupled three-tank process linearized at an operating point (layout of the Amira DTS200
    laboratory plant: tanks 1 - 3 - 2 in series, outflow from tank 2, pumps into tanks 1 and
    2, cross-section S = 0.0154 m^2; the linearized valve coefficients k [1/s] are ours): levels
    (h1, h2, h3) [m], pump flows [m^3/s]. Slow (time constants 30-300 s), well damped (real
    poles), two inputs."""
    A = np.array([[-k13, 0, k13], [0, -k32 - k20, k32], [k13, k32, -k13 - k32]], dtype=float)
    B = np.array([[1 / S, 0], [0, 1 / S], [0, 0]], dtype=float)
    return A, B


def _maglev(m: float = 0.05, x0: float = 0.01, i0: float = 1.0, L: float = 0.01,
            R: float = 1.0, g: float = 9.81) -> tuple[np.ndarray, np.ndarray]:
    """Magnetic levitation of a steel ball under an electromagnet (force k i^2 / x^2),
    linearized at gap x0 and current i0 (the textbook model, e.g. Franklin, Powell &
    Emami-Naeini; parameter values ours): states (gap, velocity, current), voltage input;
    open-loop unstable at s = sqrt(2 g / x0) = 44 rad/s, sampled fast."""
    A = np.array([[0, 1, 0], [2 * g / x0, 0, -2 * g / i0], [0, 0, -R / L]], dtype=float)
    B = np.array([[0], [0], [1 / L]], dtype=float)
    del m  # the linearization at equilibrium does not depend on the mass
    return A, B


def _random_8x3(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A seeded random 8x3 discrete plant, A scaled to spectral radius 1.02 (slightly
    unstable)."""
    return _random(n=8, m=3, rho=1.02, seed=1000 + seed)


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
    # the stress battery (formulations/real-plants-stress.toml)
    "dc-motor-servo": (_dc_motor_servo, True, 0.05, 240),
    "three-mass-chain": (_three_mass_chain, True, 0.2, 600),
    "b747-longitudinal": (_b747_longitudinal, True, 0.5, 240),
    "ball-beam": (_ball_beam, True, 0.05, 240),
    "planar-quadrotor": (_planar_quadrotor, True, 0.01, 240),
    "three-tank": (_three_tank, True, 5.0, 240),
    "maglev-fast": (_maglev, True, 0.002, 240),
    "random-8x3": (_random_8x3, False, 1.0, 240),
}
_SEEDED: dict[str, Callable[[int], tuple[np.ndarray, np.ndarray]]] = {
    "random-6x2": lambda seed: _random(seed=seed),
    "random-8x3": _random_8x3,
}
"""Catalogue plants built from the entry's ``seed``."""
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


def user_pair(where: str, A: Any, B: Any) -> tuple[np.ndarray, np.ndarray]:
    """The user's plant ``(A, B)`` as float arrays (a 1-D B is one column), checked; errors
    name ``where`` (e.g. ``"plants[0]"``) and the matrix.

    Raises
    ------
    SpecError
        Only one of A and B, non-numeric or non-finite entries, A not square, B without a
        row per state.
    """
    if A is None or B is None:
        raise SpecError(f"{where}: give both A and B, not only {'A' if B is None else 'B'}")
    try:
        A, B = np.array(A, dtype=float), np.array(B, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SpecError(f"{where}: A and B must be numeric matrices ({exc})") from None
    if B.ndim == 1:
        B = B[:, None]
    if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] == 0:
        raise SpecError(f"{where}.A: expected a square matrix, got shape {A.shape}")
    if B.ndim != 2 or B.shape[0] != A.shape[0] or B.shape[1] == 0:
        raise SpecError(f"{where}.B: expected {A.shape[0]} rows (one per state) and at least "
                        f"one column, got shape {B.shape}")
    if not (np.isfinite(A).all() and np.isfinite(B).all()):
        raise SpecError(f"{where}: A and B must be finite")
    if B.shape[1] > A.shape[0] or np.linalg.matrix_rank(B) < B.shape[1]:
        raise SpecError(f"{where}.B: expected full column rank with at most n = {A.shape[0]} "
                        f"columns, got shape {B.shape} and rank {np.linalg.matrix_rank(B)}")
    try:
        check_controllable("(A, B)", A, B)
    except UncontrollableError as exc:
        raise SpecError(f"{where}: {exc}; no gain can place every pole") from None
    return A, B


def make_plant(name: str, *, h: float | None = None, window: int | None = None,
               amplitude: float = 1.0, shrink: float = 0.9, seed: int = 0,
               poles: Sequence[complex] | None = None, A: Any = None,
               B: Any = None) -> Plant:
    """Build a catalogue plant (see the module docstring for the list), or the user's plant
    ``(A, B)``.

    Parameters
    ----------
    name : str
        One of :data:`PLANTS`, or any name with ``A`` and ``B``.
    h : float, optional
        Sampling period (default per plant); ignored for plants defined in discrete time.
        With ``A`` and ``B``: given, they are continuous-time and discretized by ZOH with this
        period; omitted, they are the discrete-time plant.
    window : int, optional
        Window length N (default 240, 15 for ``batch-reactor-15``).
    amplitude : float
        Excitation amplitude a.
    shrink : float
        Target poles = LQR closed-loop poles times ``shrink`` (ignored when ``poles`` given).
    seed : int
        Seed of the random plants (``random-6x2``, ``random-8x3``).
    poles : sequence of complex, optional
        Explicit target poles.
    A, B : array_like, optional
        The user's plant, shapes (n, n) and (n, m), given together: ``x(k+1) = A x + B u``
        (or ``dx/dt = A x + B u`` with ``h``). Its initial gain and target poles are made as
        for the catalogue's (discrete LQR; ``shrink`` x its closed-loop poles).

    Raises
    ------
    SpecError
        Unknown name (the message lists the valid ones), A without B or B without A, bad
        shapes or values.
    """
    if h is not None and not (np.isfinite(h) and h > 0):
        raise SpecError(f"plant {name}.h: expected a finite sampling period > 0, got {h}")
    for key, value in (("amplitude", amplitude), ("shrink", shrink)):
        if not (np.isfinite(value) and value > 0):
            raise SpecError(f"plant {name}.{key}: expected a finite number > 0, got {value}")
    if A is not None or B is not None:
        A, B = user_pair(f"plant {name}", A, B)
        continuous, h0, n0 = h is not None, h, 240
    elif name not in _CATALOGUE:
        raise SpecError(f"plant: unknown plant {name!r}; valid: {', '.join(PLANTS)} (or give "
                        f"the matrices A and B)")
    else:
        build, continuous, h0, n0 = _CATALOGUE[name]
        A, B = _SEEDED[name](seed) if name in _SEEDED else build()
    hh = float(1.0 if h0 is None else h0 if h is None or not continuous else h)
    if continuous:
        A, B = c2d(A, B, hh)
    try:
        F0 = lqr_gain(A, B)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise SpecError(f"plant {name}: no discrete LQR gain for its initial closed loop "
                        f"(not stabilizable?): {exc}") from None
    if poles is None:
        p = matlab_sort(_spread(shrink * np.linalg.eigvals(A + B @ F0)))
        source = f"the target poles (shrink = {shrink:g} x the LQR closed loop's)"
    else:
        p = np.asarray(poles, dtype=complex)
        if p.size != A.shape[0]:
            raise SpecError(f"plant {name}.poles: expected {A.shape[0]} poles, got {p.size}")
        source = "poles"
    if not np.all(np.abs(p) < 1):
        raise SpecError(f"plant {name}: {source} must lie inside the unit circle (largest "
                        f"modulus {np.max(np.abs(p)):.4g})")
    for a in (A, B, F0):
        a.setflags(write=False)
    return Plant(name, A, B, hh, F0, p, int(n0 if window is None else window), float(amplitude))


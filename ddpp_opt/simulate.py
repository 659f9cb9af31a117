"""Closed-loop simulation of linear and nonlinear plants under ``u = F x_meas + v``.

Every plant exposes ``n``, ``m``, ``h`` and ``step(x, u) -> x_next`` (one sampling period with
the input held, numpy in and out), so that callers such as the online update can drive a plant
one sample at a time with a changing gain. :class:`NonlinearPlant` imports CasADi only when it
is constructed; ``import ddpp_opt.simulate`` does not need CasADi.

:func:`simulate` (a fixed gain) and :func:`run_online` (the gain of an online estimator,
chapter 4) share one loop, :func:`closed_loop`, and one plant check; :func:`measurement_noise`
draws the measurement errors (3.1) with dropouts and bursts for the online runs.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from .data import Trajectory
from .errors import DimensionError, InvalidParameterError, NonFiniteError
from .validate import as_float, as_int, as_matrix, as_rng, as_vector

__all__ = ["LinearPlant", "NonlinearPlant", "OnlineRun", "Plant", "closed_loop", "check_plant",
           "measurement_noise", "run_online", "simulate"]


def check_plant(plant: Any) -> tuple[int, int]:
    """``(n, m)`` of a plant: anything with ``n``, ``m`` and ``step(x, u)``.

    Raises
    ------
    InvalidParameterError
        ``plant`` lacks one of them.
    """
    if not all(hasattr(plant, a) for a in ("n", "m", "step")):
        raise InvalidParameterError(
            f"plant: expected an object with n, m and step(x, u), got {type(plant).__name__}")
    return int(plant.n), int(plant.m)


def noise_levels(name: str, std: Any, n: int) -> np.ndarray:
    """Standard deviations of the measurement noise (3.1) per channel: one value for all or
    n values, each >= 0 (the message names ``name``)."""
    s = as_vector(name, std)
    s = np.full(n, s[0]) if s.size == 1 else s
    if s.size != n:
        raise DimensionError(f"{name}: expected 1 or {n} entries, got {s.size}")
    if (s < 0).any():
        raise InvalidParameterError(f"{name}: expected values >= 0, got {s.tolist()}")
    return s


def closed_loop(plant: Any, x0: np.ndarray, K: int, control: Callable[[int, np.ndarray], Any],
                x_max: float = math.inf) -> tuple[np.ndarray, np.ndarray, int, bool]:
    """The loop shared by :func:`simulate` and :func:`run_online`: ``u(k) = control(k, x(k))``
    from the true state, then one plant step with ``u(k)`` held, for ``k = 0 ... K-1``.

    Returns
    -------
    x : ndarray, shape (n, K+1)
        True states (NaN after a divergence).
    u : ndarray, shape (m, K)
    steps : int
        Steps taken: K, or the sample at which ``||x||_inf`` exceeded ``x_max`` or became
        non-finite.
    diverged : bool
    """
    n, m = int(plant.n), int(plant.m)
    xs = np.full((n, K + 1), np.nan)
    us = np.zeros((m, K))
    xs[:, 0] = x0
    x = xs[:, 0].copy()
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(K):
            uk = control(k, x)
            us[:, k] = uk
            x = plant.step(x, uk)
            xs[:, k + 1] = x
            size = np.abs(x).max()
            if not (size <= x_max and size < math.inf):
                return xs, us, k + 1, True
    return xs, us, K, False


class Plant(Protocol):
    """What :func:`simulate` needs from a plant."""

    @property
    def n(self) -> int:
        """Number of states."""

    @property
    def m(self) -> int:
        """Number of inputs."""

    @property
    def h(self) -> float | None:
        """Sampling period [s]."""

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Advance the state by one sampling period with the input ``u`` held."""
        ...


class PairSizes:
    """``n`` and ``m`` of a class that holds a pair ``A`` (n x n), ``B`` (n x m)."""

    A: np.ndarray
    B: np.ndarray

    @property
    def n(self) -> int:
        """Number of states."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """Number of inputs."""
        return self.B.shape[1]


@dataclass(frozen=True, eq=False)
class LinearPlant(PairSizes):
    """Discrete-time linear plant ``x(k+1) = A x(k) + B u(k)``.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    h : float, optional
        Sampling period [s] (recorded on the trajectory only).
    """

    A: np.ndarray
    B: np.ndarray
    h: float | None = None

    def __post_init__(self) -> None:
        A = as_matrix("A", self.A)
        A = as_matrix("A", A, cols=A.shape[0])
        B = as_matrix("B", self.B, rows=A.shape[0], allow_vector=A.shape[0] == 1)
        h = None if self.h is None else as_float("h", self.h, lo=0.0, lo_open=True)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "h", h)

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Return ``A x + B u``."""
        return self.A @ np.asarray(x, float) + self.B @ np.asarray(u, float)


MAX_SUBSTEPS = 10**9
"""Most RK4 steps per sampling period a :class:`NonlinearPlant` accepts."""
_UNROLL = 64
"""RK4 steps unrolled into one SX Function; longer periods repeat it with ``fold``."""


def _rk4_step(ca: Any, f: Any, n: int, m: int, h: float, substeps: int) -> Any:
    """``x_next = step(x, u)``: ``substeps`` RK4 steps of ``h / substeps`` with ``u`` held.

    Up to :data:`_UNROLL` steps are unrolled into one SX expression; more steps repeat an
    unrolled block with CasADi's ``fold`` (the state and the held input are the accumulator),
    so the graph stays bounded for any ``h`` and the arithmetic is the same as unrolling.
    """
    dt = h / substeps

    def unrolled(steps: int) -> Any:
        x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
        xk = x
        for _ in range(steps):
            k1 = f(xk, u)
            k2 = f(xk + dt / 2 * k1, u)
            k3 = f(xk + dt / 2 * k2, u)
            k4 = f(xk + dt * k3, u)
            xk = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x, u, xk

    if substeps <= _UNROLL:
        x, u, xk = unrolled(substeps)
        return ca.Function("step", [x, u], [xk], ["x", "u"], ["x_next"])
    q, r = divmod(substeps, _UNROLL)
    x, u, xk = unrolled(_UNROLL)
    block = ca.Function("block", [ca.vertcat(x, u)], [ca.vertcat(xk, u)])
    X, U = ca.MX.sym("x", n), ca.MX.sym("u", m)
    xu = block.fold(q)(ca.vertcat(X, U))
    xk_mx = xu[:n]
    if r:
        x, u, xk = unrolled(r)
        xk_mx = ca.Function("rest", [x, u], [xk])(xk_mx, U)
    return ca.Function("step", [X, U], [xk_mx], ["x", "u"], ["x_next"])


class NonlinearPlant:
    """Continuous-time plant ``xdot = f(x, u)`` sampled with a zero-order hold.

    One sampling period is integrated with the input held by ``substeps`` fixed steps of the
    classical fourth-order Runge-Kutta method (RK4), unrolled into one CasADi ``SX`` Function
    (blocks of 64 steps repeated by ``fold`` for long periods, so any ``h`` builds in
    constant time and memory) that is built once at construction and called through
    CasADi's low-overhead buffer interface (about 35 us per sample for the 3-D robot at
    ``h = 0.1`` with 40 substeps, 5 us for the 2-D robot at ``h = 0.01``).

    A fixed-step method was chosen over a CasADi (CVODES) integrator because its cost per
    sample is small and constant, it is deterministic, and its error is set by the step size
    alone. The default step ``max_step = 2.5e-3`` s keeps the integration error far below the
    linearization error of the robot models: the undamped 3-D robot conserves its energy to
    better than 1e-8 (relative) over 10 s, and the damped fast yaw mode (about -92 1/s for the
    chapter-3 robot, ``|lambda dt| = 0.23``) is integrated to about 1e-6 relative per step.

    Parameters
    ----------
    f : casadi.Function
        ``xdot = f(x, u)`` with ``x`` of shape ``(n, 1)`` and ``u`` of shape ``(m, 1)``.
    h : float
        Sampling period [s].
    substeps : int, optional
        Number of RK4 steps per period (default ``ceil(h / max_step)``).
    max_step : float
        Largest RK4 step when ``substeps`` is not given.

    Raises
    ------
    InvalidParameterError
        ``f`` is not a two-input CasADi Function, or a bad ``h``/``substeps``/``max_step``.
    """

    def __init__(self, f: Any, h: float, *, substeps: int | None = None,
                 max_step: float = 2.5e-3) -> None:
        import casadi as ca

        if not isinstance(f, ca.Function) or f.n_in() != 2:
            raise InvalidParameterError(
                f"f: expected a casadi.Function f(x, u) -> xdot, got {type(f).__name__}")
        self.h = as_float("h", h, lo=0.0, lo_open=True)
        max_step = as_float("max_step", max_step, lo=0.0, lo_open=True)
        if substeps is None:
            ratio = self.h / max_step - 1e-9
            if not ratio <= MAX_SUBSTEPS:
                raise InvalidParameterError(
                    f"h: {self.h} s needs more than {MAX_SUBSTEPS} RK4 steps of max_step = "
                    f"{max_step} s per period; pass a larger max_step or substeps")
            substeps = max(1, math.ceil(ratio))
        self.substeps = as_int("substeps", substeps, lo=1, hi=MAX_SUBSTEPS)
        self.n, self.m = f.size1_in(0), f.size1_in(1)
        if f.size1_out(0) != self.n or f.size1_in(0) < 1:
            raise DimensionError(f"f: output has {f.size1_out(0)} rows, expected {self.n}")
        self.f = f
        self.step_function = _rk4_step(ca, f, self.n, self.m, self.h, self.substeps)
        self._bind()

    def _bind(self) -> None:
        # Preallocated numpy buffers bound to the Function (casadi.Function.buffer).
        self._x, self._u, self._out = np.zeros(self.n), np.zeros(self.m), np.zeros(self.n)
        self._buf, self._eval = self.step_function.buffer()
        self._buf.set_arg(0, memoryview(self._x))  # type: ignore[call-arg,arg-type]
        self._buf.set_arg(1, memoryview(self._u))  # type: ignore[call-arg,arg-type]
        self._buf.set_res(0, memoryview(self._out))  # type: ignore[call-arg,arg-type]

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Integrate one sampling period from ``x`` with ``u`` held; return the next state."""
        self._x[:] = x
        self._u[:] = u
        self._eval()
        return self._out.copy()

    def __getstate__(self) -> dict[str, Any]:
        return {"f": self.f, "h": self.h, "substeps": self.substeps,
                "step_function": self.step_function}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.f, self.h, self.substeps = state["f"], state["h"], state["substeps"]
        self.step_function = state["step_function"]
        self.n, self.m = self.f.size1_in(0), self.f.size1_in(1)
        self._bind()

    def __repr__(self) -> str:
        return f"NonlinearPlant(n={self.n}, m={self.m}, h={self.h}, substeps={self.substeps})"


def simulate(
    plant: Plant,
    F: Any,
    v: Any,
    x0: Any,
    *,
    noise_std: Any = None,
    rng: int | np.random.Generator | None = None,
    state_names: tuple[str, ...] | None = None,
    input_names: tuple[str, ...] | None = None,
) -> Trajectory:
    """Simulate the closed loop ``u(k) = F x_meas(k) + v(k)`` (1.2) with measurement noise.

    ``x_meas(k) = x_true(k) + eps(k)`` (3.1) with ``eps_i(k) ~ N(0, noise_std_i^2)``; the
    plant is advanced one sample with ``u(k)`` held.

    Parameters
    ----------
    plant : LinearPlant or NonlinearPlant
        Anything with ``n``, ``m``, ``h`` and ``step(x, u)``.
    F : array_like, shape (m, n)
        State-feedback gain (sign convention ``u = F x``, closed loop ``A + B F``).
    v : array_like, shape (m, K)
        Excitation; a 1-D array is read as ``1 x K``.
    x0 : array_like, shape (n,)
        Initial true state.
    noise_std : float or array_like of shape (n,), optional
        Standard deviation of the measurement noise per state channel (zeros allowed).
    rng : int, numpy.random.Generator or None
        Source of the noise draws (used only when ``noise_std`` is given).
    state_names, input_names : tuple of str, optional
        Channel names for the trajectory.

    Returns
    -------
    Trajectory
        ``x`` the measured states (n x (K+1)), ``x_true``, ``u``, ``v``, ``h = plant.h``.

    Raises
    ------
    DimensionError
        Shapes of ``F``, ``v``, ``x0`` or ``noise_std`` inconsistent with the plant.
    InvalidParameterError
        Negative ``noise_std``, bad ``rng`` or a plant without ``step``.
    NonFiniteError
        Non-finite inputs, or the state became non-finite (diverging closed loop).
    """
    n, m = check_plant(plant)
    F = as_matrix("F", F, rows=m, cols=n, allow_vector=m == 1)
    v = as_matrix("v", v, rows=m, allow_vector=True)
    K = v.shape[1]
    if K < 1:
        raise DimensionError(f"v: expected at least one sample (column), got shape {v.shape}")
    x = as_vector("x0", x0, size=n)
    gen = as_rng("rng", rng)
    if noise_std is None:
        eps = np.zeros((n, K + 1))
    else:
        std = noise_levels("noise_std", noise_std, n)
        eps = std[:, None] * gen.standard_normal((n, K + 1))
    xt, u, steps, diverged = closed_loop(plant, x, K,
                                         lambda k, xk: F @ (xk + eps[:, k]) + v[:, k])
    if diverged:
        raise NonFiniteError(
            f"plant: the state became non-finite at sample {steps} of {K} "
            "(diverging closed loop?)")
    meta: dict[str, Any] = {"plant": type(plant).__name__}
    if noise_std is not None:
        meta["noise_std"] = std.tolist()
    return Trajectory(xt + eps, u, v, getattr(plant, "h", None), xt,
                      tuple(state_names or ()), tuple(input_names or ()), meta)


# ---------------------------------------------------------------------- online closed loop

def measurement_noise(n: int, K: int, std: Any, *, dropout: float = 0.0,
                      burst: tuple[int, int, float] | None = None,
                      rng: int | np.random.Generator | None = None) -> np.ndarray:
    """Additive measurement errors ``eps(k)`` (3.1) for samples ``k = 0 ... K``.

    Parameters
    ----------
    n, K : int
        Number of states and of steps (the result has ``K + 1`` columns).
    std : float or array_like of shape (n,)
        Standard deviation of the Gaussian noise per channel (zeros allowed).
    dropout : float
        Fraction of samples (columns) replaced by NaN, drawn at random (never sample 0).
    burst : (start, stop, std), optional
        Samples ``start <= k < stop`` get additional Gaussian noise of this standard deviation
        on every channel with ``std > 0`` (on all channels if none).
    rng : int, numpy.random.Generator or None

    Returns
    -------
    ndarray, shape (n, K + 1)
    """
    n, K = as_int("n", n, lo=1), as_int("K", K, lo=1)
    s = noise_levels("std", std, n)
    dropout = as_float("dropout", dropout, lo=0.0, hi=1.0)
    gen = as_rng("rng", rng)
    eps = s[:, None] * gen.standard_normal((n, K + 1))
    if burst is not None:
        if not isinstance(burst, (tuple, list)) or len(burst) != 3:
            raise InvalidParameterError(f"burst: expected (start, stop, std), got {burst!r}")
        b0 = as_int("burst start", burst[0], lo=0, hi=K + 1)
        b1 = as_int("burst stop", burst[1], lo=b0, hi=K + 1)
        bs = as_float("burst std", burst[2], lo=0.0)
        chans = s > 0 if (s > 0).any() else np.ones(n, bool)
        eps[np.ix_(chans, np.arange(b0, b1))] += bs * gen.standard_normal((chans.sum(), b1 - b0))
    if dropout > 0:
        drop = gen.random(K + 1) < dropout
        drop[0] = False
        eps[:, drop] = np.nan
    return eps


@dataclass(frozen=True, eq=False)
class OnlineRun:
    """A closed-loop run under the online update (see :func:`run_online`); time is the last
    axis of every array.

    Attributes
    ----------
    x : ndarray, shape (n, K+1)
        True states.
    x_meas : ndarray, shape (n, K+1)
        Measured states (NaN where a sample was dropped).
    u, v : ndarray, shape (m, K)
        Applied inputs ``u(k) = F(k) x_fb(k) + v(k)`` and excitation.
    F : ndarray, shape (m, n, K)
        Gains ``F(k)``.
    A, B : ndarray, shape (n, n, K) and (n, m, K)
        Models ``(A(k), B(k))``.
    accepted : ndarray of bool, shape (K,)
    reasons : list of str
        ``OnlineStep.reason`` per step.
    cond : ndarray, shape (K,)
    hold_counts : dict of str to int
        Hold events by kind.
    first_update_k : int or None
    h : float or None
    steps : int
        Steps simulated (K, or fewer if the state diverged).
    diverged_k : int or None
        Sample at which the true state left ``x_max`` or became non-finite.
    wall_s : float
        Wall time of the loop.
    c : ndarray, shape (n, K) or None
        The constant ``c(k)`` of the affine model per step (None unless the estimator has
        ``offset=True`` or ``"auto"``).
    """

    x: np.ndarray
    x_meas: np.ndarray
    u: np.ndarray
    v: np.ndarray
    F: np.ndarray
    A: np.ndarray
    B: np.ndarray
    accepted: np.ndarray
    reasons: list[str]
    cond: np.ndarray
    hold_counts: dict[str, int]
    first_update_k: int | None
    h: float | None
    steps: int
    diverged_k: int | None = None
    wall_s: float = 0.0
    c: np.ndarray | None = None


def run_online(plant: Any, estimator: Any, v: Any, x0: Any, *, noise: Any = None,
               F: Any = None, x_max: float = 1e6) -> OnlineRun:
    """Close the loop ``u(k) = F(k) x_meas(k) + v(k)`` with the online update (Algorithm 1).

    At every sample the estimator receives ``x_meas(k) = x(k) + eps(k)`` and ``u(k-1)`` and
    returns ``F(k)``; the plant is advanced one period with ``u(k)`` held (the loop of
    :func:`simulate`).

    Parameters
    ----------
    plant : object
        Anything with ``n``, ``m``, ``h`` and ``step(x, u)``.
    estimator : OnlineEstimator or None
        The online update (``reset()`` is called first). ``None`` runs the fixed gain ``F``
        (the ideal-gain reference run).
    v : array_like, shape (m, K)
        Excitation; a 1-D array is read as ``1 x K``.
    x0 : array_like, shape (n,)
        Initial true state.
    noise : array_like, shape (n, K+1), optional
        Additive measurement errors (:func:`measurement_noise`); NaN marks a dropped sample.
    F : array_like, shape (m, n), optional
        The fixed gain when ``estimator`` is None (default zeros).
    x_max : float
        The run stops when ``||x(k)||_inf`` exceeds this (or is non-finite).

    Returns
    -------
    OnlineRun

    Raises
    ------
    DimensionError, InvalidParameterError
        Shapes inconsistent with the plant, or an estimator that is not one.
    """
    from .online import HOLD_REASONS, OnlineEstimator

    n, m = check_plant(plant)
    v = as_matrix("v", v, rows=m, allow_vector=True)
    K = v.shape[1]
    x = as_vector("x0", x0, size=n)
    eps = np.zeros((n, K + 1)) if noise is None else as_matrix(
        "noise", noise, rows=n, cols=K + 1, allow_nan=True)
    x_max = as_float("x_max", x_max, lo=0.0, lo_open=True)
    est = estimator
    if est is not None:
        if not isinstance(est, OnlineEstimator):
            raise InvalidParameterError(
                f"estimator: expected an OnlineEstimator or None, got {type(est).__name__}")
        if (est.n, est.m) != (n, m):
            raise DimensionError(f"estimator: built for n = {est.n}, m = {est.m}, "
                                 f"the plant has n = {n}, m = {m}")
        est.reset()
    F0 = np.zeros((m, n)) if F is None else as_matrix("F", F, rows=m, cols=n,
                                                       allow_vector=m == 1)
    xm = np.full((n, K + 1), np.nan)
    Fs, As, Bs = np.zeros((m, n, K)), np.zeros((n, n, K)), np.zeros((n, m, K))
    accepted, cond = np.zeros(K, bool), np.full(K, np.nan)
    cs = np.zeros((n, K)) if est is not None and est.offset is not False else None
    reasons: list[str] = []
    u_prev: np.ndarray | None = None

    def control(k: int, x: np.ndarray) -> np.ndarray:
        nonlocal u_prev
        meas = x + eps[:, k]
        xm[:, k] = meas
        if est is not None:
            st = est.update(meas, u_prev)
            Fk, x_fb = st.F, st.x
            As[:, :, k], Bs[:, :, k] = st.A, st.B
            accepted[k], cond[k] = st.accepted, st.cond
            reasons.append(st.reason)
            if cs is not None and st.c is not None:
                cs[:, k] = st.c
        else:
            Fk = F0
            x_fb = meas if np.isfinite(meas).all() else (xm[:, k - 1] if k else x)
        Fs[:, :, k] = Fk
        uk = Fk @ x_fb + v[:, k]
        if not np.isfinite(uk).all():  # cannot happen with a finite F and x_fb
            uk = v[:, k].copy()
        u_prev = uk
        return uk

    t0 = time.perf_counter()
    xs, us, steps, diverged = closed_loop(plant, x, K, control, x_max)
    wall = time.perf_counter() - t0
    xm[:, steps] = xs[:, steps] + eps[:, steps]
    held = dict(est.hold_counts) if est is not None else {r: 0 for r in HOLD_REASONS}
    return OnlineRun(xs[:, : steps + 1], xm[:, : steps + 1], us[:, :steps], v[:, :steps],
                     Fs[:, :, :steps], As[:, :, :steps], Bs[:, :, :steps], accepted[:steps],
                     reasons, cond[:steps], held, est.first_update_k if est is not None else None,
                     getattr(plant, "h", None), steps, steps if diverged else None, wall,
                     None if cs is None else cs[:, :steps])

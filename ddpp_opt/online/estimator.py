"""The public front of the online estimator: :class:`OnlineEstimator` and :class:`OnlineStep`.

The estimator builds a :class:`~ddpp_opt.online.compose.Pipeline` of small parts for its
variant (:func:`~ddpp_opt.online.compose.build`) and runs one generic pass of the body of
Algorithm 1 per sample: feedback state, gate, history, accumulate, solve, recover (1.19),
check, hold or accept. No branch on the variant is left in the pass.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import lapack

from ..errors import DimensionError, InvalidParameterError
from ..identity import family_dim
from ..result import Status
from ..target import Target, as_target
from ..validate import as_int, as_poles, check_choice
from .compose import VARIANTS, Pipeline, build, check_offset, options

__all__ = ["HOLD_REASONS", "OnlineEstimator", "OnlineStep"]

HOLD_REASONS = ("warmup", "singular", "ill_conditioned", "singular_T", "nonfinite", "outlier",
                "unstable")
"""Kinds of hold events counted by :attr:`OnlineEstimator.hold_counts`."""


@dataclass(frozen=True, eq=False)
class OnlineStep:
    """What :meth:`OnlineEstimator.update` returns for sample k.

    Attributes
    ----------
    F : ndarray, shape (m, n)
        The gain ``F(k)`` to apply, ``u(k) = F(k) x(k) + v(k)`` (read-only; always finite).
    A, B : ndarray
        The model ``(A(k), B(k))`` of (1.19) (read-only).
    status : Status
        :attr:`Status.UPDATED <ddpp_opt.result.Status.UPDATED>` when this sample produced a
        new gain and model, :attr:`Status.HELD <ddpp_opt.result.Status.HELD>` when the previous
        ones were held (a ``str`` enum: it compares equal to ``"updated"`` / ``"held"``).
    reason : str
        ``"updated"`` or the kind of hold (one of :data:`HOLD_REASONS`).
    cond : float
        Condition estimate of X (1.17) for this window (NaN when nothing was solved).
    k : int
        Sample index (0 for the first call).
    x : ndarray, shape (n,)
        State to feed back: the measurement, or when it is non-finite, the one-step prediction
        ``A x(k-1) + B u(k-1)`` of the reference model of the check (of the accepted model
        without a history check; the last finite state before any model was accepted).
    c : ndarray, shape (n,) or None
        The constant of the affine model ``x(k+1) = A x + B u + c`` that goes with ``(A, B)``
        (zeros while ``offset="auto"`` has not fitted it); None with ``offset=False``.
    x_eq, u_eq : ndarray or None
        The equilibrium ``x* = (I - A - B F)^-1 c``, ``u* = F x*`` of the identified closed
        loop (NaN when ``I - A - B F`` is singular); None with ``offset=False``.
    offset : str
        How the constant is handled: ``"off"``, ``"fitted"`` (``offset=True``) or, for
        ``offset="auto"``, the last decision of the Wald test with its statistic.
    """

    F: np.ndarray
    A: np.ndarray
    B: np.ndarray
    status: Status
    reason: str
    cond: float
    k: int
    x: np.ndarray
    c: np.ndarray | None = None
    x_eq: np.ndarray | None = None
    u_eq: np.ndarray | None = None
    offset: str = "off"

    @property
    def accepted(self) -> bool:
        """True when this sample produced a new gain and model."""
        return self.status is Status.UPDATED

    @property
    def held(self) -> bool:
        """True when the previous gain and model were kept."""
        return self.status is Status.HELD


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _input(u_prev: Any, m: int) -> np.ndarray:
    """``u(k-1)`` as a float vector of m entries."""
    if u_prev is None:
        raise DimensionError("u_prev: expected the input u(k-1) for k >= 1, got None")
    uk = np.asarray(u_prev, dtype=float).reshape(-1)
    if uk.size != m:
        raise DimensionError(f"u_prev: expected {m} entries, got {uk.size}")
    return uk


def equilibrium(F: np.ndarray, A: np.ndarray, B: np.ndarray, zbar: np.ndarray | None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(c, x*, u*)`` (read-only) of the affine model that goes with an accepted update.

    The constant ``c = mean(x(j+1) - A x(j) - B u(j))`` from the (weighted) mean transition
    ``zbar`` of the solve (the intercept of the centred fit; zeros for ``zbar=None``, the
    constant not fitted) and the equilibrium ``x* = (I - A - B F)^-1 c``, ``u* = F x*`` of the
    identified closed loop (NaN when ``I - A - B F`` is singular).
    """
    n, m = B.shape
    c = np.zeros(n) if zbar is None else zbar[n + m:] - A @ zbar[:n] - B @ zbar[n: n + m]
    lu, piv, info = lapack.dgetrf(np.eye(n) - A - B @ F)
    x_eq = lapack.dgetrs(lu, piv, c)[0] if info == 0 else np.full(n, np.nan)
    return _frozen(c), _frozen(x_eq), _frozen(F @ x_eq)


def online_target(target: Target | Any, m: int = 1) -> Target:
    """The target of an online estimator (a Target or n poles); its identity must have a unique
    solution (``m = 1`` or ``m`` dividing ``n``).

    Raises
    ------
    InvalidParameterError
        Bad poles, or a target whose identity has a family of solutions.
    """
    if isinstance(target, Target):
        tgt = target
    else:
        poles = as_poles("target", target)
        tgt = as_target(poles, as_int("m", m, lo=1, hi=poles.size), poles.size)
    if family_dim(tgt) > 0:
        raise InvalidParameterError(
            f"target: the identity has a {family_dim(tgt)}-dimensional family of solutions "
            f"for n = {tgt.n}, m = {tgt.m} (unequal controllability indices); the online "
            "update needs a unique solution (m = 1 or m dividing n)")
    return tgt


class OnlineEstimator:
    """Recursive data-driven pole placement: Algorithm 1 and its variants.

    Parameters
    ----------
    target : Target or sequence of complex
        The reference model (A_d, B_d), or the n prescribed poles (controllable canonical form
        for ``m = 1``, :meth:`Target.from_poles`).
    variant : str
        One of :data:`VARIANTS` (a named composition of parts, :mod:`ddpp_opt.online.compose`).
    m : int
        Number of inputs (used only when ``target`` is given as poles).
    window : int, optional
        Window length N of the ``window-*`` variants (default 200; at least ``n + m``).
        ``algorithm1`` always uses ``N = n + m``.
    prefilter : int, optional
        Order M of the moving-average prefilter (3.11) (``window-*``, ``forgetting-*``).
    forgetting : float, optional
        Forgetting factor lambda in (0, 1] of the ``forgetting-*`` variants (default 0.99).
    cond_max, t_cond_max : float
        Windows with ``cond(X) > cond_max`` are held (``ill_conditioned``); T of (1.19) with
        a condition estimate over ``t_cond_max`` is treated as singular (``singular_T``).
    check : {"none", "previous", "history"}, optional
        Independent stability check of a new gain (default ``"none"`` for ``algorithm1``,
        ``"history"`` otherwise).
    history : float
        Forgetting factor of the history model of ``check="history"`` (default 0.995).
    rho_max : float
        A new gain with ``rho(A_ref + B_ref F) >= rho_max`` is held (``unstable``) unless it
        is better than the gain in use.
    gate : float or None, optional
        Innovation gate (``outlier``); default ``"auto"``: off for ``algorithm1``, else 6.
    offset : {False, True, "auto"}
        Fit an affine plant ``x(k+1) = A x + B u + c`` (see "Offsets" in
        :mod:`ddpp_opt.online`); ``False`` (default) is the dissertation's estimator.
    F_init, A_init, B_init : array_like, optional
        The initial gain and model ``F(0), A(0), B(0)`` (default zeros, as in section 4.3).
        A given ``A_init, B_init`` serves ``check="previous"`` and the prediction of dropped
        samples until the first update.

    Attributes
    ----------
    F, A, B : ndarray
        The gain and model in use (read-only arrays, replaced on every accepted update).
    c, x_eq, u_eq : ndarray or None
        The constant and equilibrium that go with them (None with ``offset=False``).
    k, updates : int
        Samples received; accepted updates.
    hold_counts : dict of str to int
        Hold events by kind (:data:`HOLD_REASONS`).
    first_update_k : int or None
        Sample of the first accepted update.
    pipeline : Pipeline
        The parts (accumulator, solver, safeguards) of the variant; a hand-built
        :class:`~ddpp_opt.online.compose.Pipeline` may replace it (then call :meth:`reset`).

    Raises
    ------
    InvalidParameterError
        Unknown variant or check, an option that does not apply to the variant, a value out
        of range, or a multi-input target whose identity has no unique solution.
    DimensionError
        Initial gain or model of the wrong shape.

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[1.1, 0.1], [0.0, 0.9]]); B = np.array([[0.0], [1.0]])
    >>> est = OnlineEstimator([0.5, 0.6], "algorithm1")
    >>> rng = np.random.default_rng(0); x = np.zeros(2); u = None
    >>> for k in range(10):
    ...     step = est.update(x, u)
    ...     u = step.F @ x + rng.uniform(-1, 1, 1)
    ...     x = A @ x + B @ u
    >>> est.first_update_k
    3
    >>> bool(np.allclose(np.sort(np.linalg.eigvals(A + B @ step.F)), [0.5, 0.6]))
    True
    """

    def __init__(self, target: Target | Any, variant: str = "algorithm1", *, m: int = 1,
                 window: int | None = None, prefilter: int | None = None,
                 forgetting: float | None = None, cond_max: float = 1e10,
                 t_cond_max: float = 1e12, check: str | None = None, history: float = 0.995,
                 rho_max: float = 0.98, gate: float | None | str = "auto", F_init: Any = None,
                 A_init: Any = None, B_init: Any = None, offset: bool | str = False) -> None:
        check_choice("variant", variant, tuple(VARIANTS))
        offset = check_offset(offset)
        tgt = online_target(target, m)
        opt = options(tgt, variant, window=window, prefilter=prefilter, forgetting=forgetting,
                      cond_max=cond_max, t_cond_max=t_cond_max, check=check, history=history,
                      rho_max=rho_max, gate=gate, F_init=F_init, A_init=A_init, B_init=B_init,
                      offset=offset)
        self.target, self.variant, self.n, self.m = tgt, variant, tgt.n, tgt.m
        self.options = opt
        self.window = opt.window if opt.forgetting is None else None
        self.prefilter, self.forgetting = opt.prefilter, opt.forgetting
        self.cond_max, self.t_cond_max = opt.cond_max, opt.t_cond_max
        self.check, self.history, self.rho_max = opt.check, opt.history, opt.rho_max
        self.gate, self.offset = opt.gate, opt.offset
        # the data carry a leading column of ones; the constant is fitted throughout
        self._o, self._c_fixed = int(offset is not False), offset is True
        self._model_given = opt.model_given
        self.pipeline: Pipeline = build(tgt, opt)
        self._z = np.zeros(2 * self.n + self.m)
        self.reset()

    def reset(self) -> None:
        """Forget all data; back to the initial gain and model (k = 0); reset every part."""
        opt = self.options
        self.F, self.A, self.B = (_frozen(a.copy()) for a in (opt.F_init, opt.A_init,
                                                              opt.B_init))
        self.k = self.updates = 0
        self.hold_counts = {r: 0 for r in HOLD_REASONS}
        self.first_update_k: int | None = None
        self._x_prev: np.ndarray | None = None  # last feedback state (measured or predicted)
        self._x_prev_ok = False  # whether it is a finite measurement
        self.pipeline.reset()
        self.c: np.ndarray | None = None
        self.x_eq: np.ndarray | None = None
        self.u_eq: np.ndarray | None = None
        if self._o:
            self.c, self.x_eq = _frozen(np.zeros(self.n)), _frozen(np.zeros(self.n))
            self.u_eq = _frozen(np.zeros(self.m))

    def update(self, x: Any, u_prev: Any = None) -> OnlineStep:
        """Take the measurement ``x(k)`` and the input ``u(k-1)``; return ``F(k)``, ``A(k)``,
        ``B(k)`` (one pass of the body of Algorithm 1).

        Parameters
        ----------
        x : array_like, shape (n,)
            Measured state ``x0(k)``; NaN entries mark a dropped sample (held, ``nonfinite``).
        u_prev : array_like, shape (m,), optional
            The input ``u(k-1)`` applied since the previous sample (ignored at k = 0).

        Returns
        -------
        OnlineStep

        Raises
        ------
        DimensionError
            ``x`` or ``u_prev`` of the wrong size, or ``u_prev`` missing for k >= 1.
        """
        n, m, P = self.n, self.m, self.pipeline
        xk = np.array(x, dtype=float).reshape(-1)
        if xk.size != n:
            raise DimensionError(f"x: expected {n} entries, got {xk.size}")
        k = self.k
        self.k = k + 1
        x_ok = math.isfinite(float(xk @ xk))
        if self._x_prev is None:
            return self._finish(xk, x_ok, None, "warmup", math.nan, k)
        uk = _input(u_prev, m)
        if not (x_ok and self._x_prev_ok and math.isfinite(float(uk @ uk))):
            if P.auto is not None:
                P.auto.interrupt()
            return self._finish(xk, x_ok, uk, "nonfinite", math.nan, k)
        z = self._z
        z[:n] = self._x_prev
        z[n: n + m] = uk
        z[n + m:] = xk
        if P.auto is not None and P.auto.update(z, k):
            P.solver.reset()  # (restart the TLS warm start)
        if P.gate is not None and self.updates and P.gate.outlier(xk, self._predict(z)):
            return self._finish(xk, x_ok, uk, "outlier", math.nan, k)
        if P.history is not None:
            P.history.add(z)
        reason, cond, model = self._identify(z)
        if model is not None:
            if P.check is not None and not P.check.stable(
                    model[0], self.F, self.A, self.B, self.updates > 0 or self._model_given):
                reason = "unstable"
            else:
                F, A, B = model
                self.F, self.A, self.B = _frozen(F), _frozen(A), _frozen(B)
                if self._o:
                    zbar = P.data.zbar if self._use_c() else None
                    self.c, self.x_eq, self.u_eq = equilibrium(self.F, self.A, self.B, zbar)
        return self._finish(xk, x_ok, uk, reason, cond, k)

    def _identify(self, z: np.ndarray) -> tuple[str, float, Any]:
        """Accumulate ``z`` and solve the identity (1.15): ``(reason, cond, (F, A, B) or None)``."""
        P = self.pipeline
        if P.prefilter is not None:
            zf = P.prefilter.update(z)  # (3.11)
            if zf is None:
                return "warmup", math.nan, None
            z = zf
        data = P.data
        data.add(z)
        use_c = self._c_fixed if P.auto is None else P.auto.use_c
        if not data.ready(use_c):
            return "warmup", math.nan, None
        verdict, rcond, eta = P.solver.solve(data.system(use_c))
        cond = 1.0 / rcond if rcond > 0 else math.inf
        if verdict:
            return verdict, cond, None
        assert eta is not None  # no verdict: a solution
        if not math.isfinite(float(eta @ eta)):
            return "nonfinite", cond, None
        model = P.recovery.recover(eta)  # (1.19)
        return ("updated" if model is not None else "singular_T"), cond, model

    def _finish(self, xk: np.ndarray, x_ok: bool, uk: np.ndarray | None, reason: str,
                cond: float, k: int) -> OnlineStep:
        if x_ok:
            x_fb = xk
        elif self._x_prev is None:
            x_fb = np.zeros(self.n)
        elif (self.updates or self._model_given) and uk is not None and math.isfinite(
                float(uk @ uk)):  # a model (accepted, or A_init, B_init) predicts
            x_fb = self._predict(np.concatenate([self._x_prev, uk]))
        else:
            x_fb = self._x_prev.copy()
        self._x_prev, self._x_prev_ok = x_fb, x_ok
        if reason == "updated":
            self.updates += 1
            if self.first_update_k is None:
                self.first_update_k = k
            status = Status.UPDATED
        else:
            self.hold_counts[reason] += 1
            status = Status.HELD
        x_fb.setflags(write=False)
        auto = self.pipeline.auto
        note = auto.note if auto is not None else "fitted" if self.offset else "off"
        return OnlineStep(self.F, self.A, self.B, status, reason, cond, k, x_fb, self.c,
                          self.x_eq, self.u_eq, note)

    def _predict(self, z: np.ndarray) -> np.ndarray:
        """One-step prediction ``A x(k-1) + B u(k-1)`` from ``z[:n+m] = [x(k-1); u(k-1)]``
        with the history model of the check when there is one (a least-squares predictor),
        else with the accepted model."""
        h = self.pipeline.history
        x_hat = h.predict(z) if h is not None else None
        if x_hat is not None:
            return x_hat
        n, m = self.n, self.m
        x = self.A @ z[:n] + self.B @ z[n: n + m]
        return x + self.c if self._o and self.c is not None else x

    def _use_c(self) -> bool:
        """Whether the constant of the affine plant is fitted now."""
        return self._c_fixed if self.pipeline.auto is None else self.pipeline.auto.use_c

    def __repr__(self) -> str:
        return _describe(self)


def _describe(est: OnlineEstimator) -> str:
    windowed = VARIANTS[est.variant].data == "window"
    opts = {"window": est.window if windowed else None, "prefilter": est.prefilter,
            "forgetting": est.forgetting, "check": est.check, "offset": est.offset or None}
    text = ", ".join(f"{k}={v}" for k, v in opts.items() if v is not None)
    return f"OnlineEstimator({est.variant!r}, n={est.n}, m={est.m}, {text})"

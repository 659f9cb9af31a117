"""Real-time data-driven pole placement (chapter 4): the gain and model updated every sample.

:class:`OnlineEstimator` receives one sample at a time, ``update(x(k), u(k-1))``, and returns the
gain ``F(k)`` for ``u(k) = F(k) x(k) + v(k)`` and the model ``(A(k), B(k))`` (1.19). Variants:

``"algorithm1"``
    Algorithm 1 exactly: the square window ``N = n + m`` (X of (1.17) is square), solved by
    LU, ``eta = X^-1 U`` (4.2), when X is numerically nonsingular, else the previous gain and
    model are held. For the controllable canonical form ``det X != 0`` iff the rank test (4.1)
    holds (4.3).
``"window-ls"``, ``"window-tls"``
    A sliding window of ``window`` transitions (optionally FIR-prefiltered, (3.11)), solved by
    least squares or total least squares (3.7)-(3.8).
``"forgetting-ls"``, ``"forgetting-tls"``
    Exponentially weighted least squares / TLS with forgetting factor ``forgetting``.

Recommended: ``"window-tls"`` with its defaults (N = 200, the history check, the innovation
gate). On the chapter-4 robot with noise on the angles, the square window of Algorithm 1 is
conditioned around 1e7 and yields destabilizing gains; least squares over a long window is
biased by the noise in X (errors in variables) towards a destabilizing gain; TLS over a long
window is consistent enough and stays stable. The forgetting variant is as accurate at the
end but slow to forget the large nonlinear start-up transient (its weight decays as
``lambda^k`` while its amplitude is 100 times larger), so its gain is off by 60-110 % for the
first 10 s; a sliding window drops it after N samples.

Data. A transition ``z_j = [x(j); u(j); x(j+1)]`` contributes the n rows ``z_j^T L_i``
(i = 1 ... n) to ``[X U]`` of (1.17)-(1.18), with fixed matrices ``L_i`` built once from
``(A_d, B_d)`` (a preallocated index map). So ``[X U] = Z L`` for the window's rows Z (one
matmul into a preallocated block, rows permuted), and the R factor of ``[X U]`` follows from the
``(2n+m) x (2n+m)`` R factor of the window: ``R = qr(qr(Z) L)``. The forgetting variant updates
R in place by one QR of ``[sqrt(lambda) R; z^T L]``. LAPACK is called directly
(``scipy.linalg.lapack``), the condition number is LAPACK's 1-norm estimate (``dgecon`` /
``dtrcon``), and TLS is inverse iteration on R warm-started from the previous sample instead of
an SVD. Nothing but a few small temporaries is allocated per sample.

Safeguards. A candidate is rejected and the previous gain and model are held when there are too
few samples (``warmup``), X is numerically singular (``singular``: reciprocal condition below
``p eps``, the floating-point reading of ``rank(X) == n N`` in Algorithm 1) or ill-conditioned
(``ill_conditioned``: ``cond > cond_max``), T of (1.19) is singular (``singular_T``), a sample
is non-finite (``nonfinite``: a dropped sample; the feedback then uses the model's one-step
prediction), a sample's prediction error is far beyond its running RMS (``outlier``: a sensor
burst), or an independent check says the new gain is destabilizing (``unstable``:
``rho(A_ref + B_ref F) >= rho_max``). The model identified from the same window cannot serve as
that check, since ``eig(A + B F) = eig(A_d)`` holds for it by construction (1.19);
``check="history"`` uses a least-squares fit of ``[A B]`` over a longer, exponentially weighted
history (factor ``history``), ``check="previous"`` the previously accepted model. Every hold is
counted by kind (:attr:`OnlineEstimator.held`); no non-finite gain is ever returned.

Offsets (``offset=True | "auto"``, issue 11). Data that do not sit at an equilibrium at the
origin (sensor bias, a constant disturbance, an operating point other than 0) come from an affine
plant ``x(k+1) = A x(k) + B u(k) + c``. The identity (1.15) then gains the n unknowns
``g = T c``: every row ``(i, j)`` of (1.17) gets the free constant ``g_i``. For a (weighted) least
squares problem ``min sum_j w_j (a_j^T theta + g)^2`` the intercept is ``g = -abar^T theta`` with
the weighted mean ``abar = sum_j w_j a_j / sum_j w_j`` (set the derivative in g to 0), and
substituting it leaves ``min sum_j w_j ((a_j - abar)^T theta)^2``: weighted centring eliminates
the intercept exactly (the Frisch-Waugh-Lovell theorem, weighted form; e.g. A. Bjorck, *Numerical
Methods for Least Squares Problems*, SIAM 1996, sec. 2.7.1). For TLS the column of ones is known
exactly and is projected out the same way (mixed LS-TLS: S. Van Huffel and J. Vandewalle,
*The Total Least Squares Problem*, SIAM 1991, sec. 3.5). Since each row of ``[X U]`` is linear in
``z_j``, centring ``z_j`` centres every row, so every variant keeps the factor of ``[1, z_j]``
(the ones first): with ``[1, Z] = Q R_a``, ``R_a[1:, 1:]`` is the factor of the centred Z
(``R_a[0, 1:] / R_a[0, 0]`` is the mean) and ``R = qr(R_a[1:, 1:] L)`` as above. The sliding
window re-factors its ``N x (2n+m+1)`` rows, the forgetting variant updates ``R_a`` by one QR of
``[sqrt(lambda) R_a; 1, z^T]`` (weights ``w_j = lambda^(k-j)``: exponentially weighted means),
Algorithm 1 solves the square ``n (n+m)`` system of the last ``n + m`` rows of ``R_a``: its window
needs one transition more, ``N = n + m + 1`` (the centred ``N`` rows have rank ``N - 1``). The
constant is recovered as the (weighted) mean one-step residual ``c = xbar(+) - A xbar - B ubar``
and each step reports it with the equilibrium of the identified closed loop
``x* = (I - A - B F)^-1 c``, ``u* = F x*`` (:class:`OnlineStep`); the history model of the check
and the one-step predictions include the constant. ``"auto"`` re-decides on the last window of
consecutive samples by :func:`ddpp_opt.evidence.offset_test` and says so in ``OnlineStep.offset``.
``offset=False`` (the default) runs the dissertation's estimator bit for bit. The constant costs
information: within a short window a slowly moving state is nearly collinear with it. On the
chapter-4 robot (nonlinear, no offset, 6 deg start) ``algorithm1`` with ``offset=True`` diverges
within 0.12 s and the windowed TLS variants tilt to 16 deg instead of 9 at start-up (both
converge as well as without it afterwards); fit the constant only when the data are affine.

:func:`run_online` closes the loop around a (nonlinear) plant, :func:`tracking_errors`
computes the quantities of Figs. 4.2-4.5, (2.18), (2.19), (2.21) against the plant's own
linearization, and :func:`run_spec` runs the TOML specification of ``ddpp online``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.linalg import lapack

from . import evidence
from .errors import DimensionError, InvalidParameterError, SpecError
from .identity import family_dim
from .metrics import matlab_sort
from .regression.two_step import ideal_gain
from .target import Target, as_target
from .validate import (
    as_float,
    as_int,
    as_matrix,
    as_poles,
    as_rng,
    as_vector,
    check_choice,
    read_toml,
    spec_get,
    spec_number,
    spec_unknown,
)

__all__ = [
    "HOLD_REASONS",
    "OFFSETS",
    "VARIANTS",
    "OnlineEstimator",
    "OnlineRun",
    "OnlineStep",
    "ideal_gain",
    "measurement_noise",
    "parse_spec",
    "run_online",
    "run_spec",
    "load_spec",
    "summarize",
    "tracking_errors",
]

VARIANTS = ("algorithm1", "window-ls", "window-tls", "forgetting-ls", "forgetting-tls")
"""Estimator variants (see the module docstring)."""

HOLD_REASONS = ("warmup", "singular", "ill_conditioned", "singular_T", "nonfinite", "outlier",
                "unstable")
"""Kinds of hold events counted by :attr:`OnlineEstimator.held`."""

CHECKS = ("none", "previous", "history")
OFFSETS = (False, True, "auto")
"""Values of ``OnlineEstimator(offset=...)``."""
_EPS = np.finfo(float).eps
_TINY = np.finfo(float).tiny
_GATE_LAMBDA = 0.99  # memory of the innovation gate's running scale (about 100 samples)
_GATE_MIN = 25  # accepted samples before the gate acts
_GATE_PATIENCE = 100  # outliers in a row after which the gate restarts
_TLS_WARM_ITERATIONS = 3  # bound on the TLS inverse iterations per sample from a warm start
_HIST_EARLY = 100  # samples folded one at a time into the history model, ...
_HIST_BATCH = 10  # ... then in batches of this many (the reference model is that old at most)


@dataclass(frozen=True, eq=False)
class OnlineStep:
    """What :meth:`OnlineEstimator.update` returns for sample k.

    Attributes
    ----------
    F : ndarray, shape (m, n)
        The gain ``F(k)`` to apply, ``u(k) = F(k) x(k) + v(k)`` (read-only; always finite).
    A, B : ndarray
        The model ``(A(k), B(k))`` of (1.19) (read-only).
    status : {"updated", "held"}
        Whether this sample produced a new gain and model or the previous ones were held.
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
    status: str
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
        return self.status == "updated"

    @property
    def held(self) -> bool:
        """True when the previous gain and model were kept."""
        return self.status == "held"


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _row_maps(target: Target) -> np.ndarray:
    """``L = [L_1 ... L_n]`` of shape ``(2n+m, n (p+1))``: row ``(i, j)`` of ``[X U]``
    (1.17)-(1.18) is ``z_j^T L_i`` for ``z_j = [x(j); u(j); x(j+1)]``.

    So ``(Z L).reshape(-1, p + 1)`` holds the rows of ``[X U]`` for the samples (rows) of Z,
    ordered ``(j, i)`` instead of the ``(i, j)`` of the Kronecker form (a row permutation,
    which changes no solution and no condition number).
    """
    n, m = target.n, target.m
    p = (n + m) * n
    S1 = np.hstack([np.eye(n), np.zeros((n, m))])  # (1.13)
    S2 = np.hstack([-target.Ad, target.Bd])
    L = np.zeros((n, 2 * n + m, p + 1))
    for i in range(n):
        for a in range(n + m):
            for b in range(n):
                L[i, b, a * n + b] = S2[i, a]  # X0 P2 = x(j)
                L[i, n + m + b, a * n + b] = S1[i, a]  # X0 P1 = x(j+1)
        L[i, n: n + m, p] = target.Bd[i]  # U = (B_d kron U0^T) vec I_m
    return L.transpose(1, 0, 2).reshape(2 * n + m, n * (p + 1)).copy()


def _rho2(M: np.ndarray) -> float:
    """Squared spectral radius (2.21) of a small matrix (or of its transpose)."""
    wr, wi = lapack.dgeev(M, compute_vl=0, compute_vr=0)[:2]
    return max(a * a + b * b for a, b in zip(wr.tolist(), wi.tolist()))


class OnlineEstimator:
    """Recursive data-driven pole placement: Algorithm 1 and its variants.

    Parameters
    ----------
    target : Target or sequence of complex
        The reference model (A_d, B_d), or the n prescribed poles (controllable canonical form
        for ``m = 1``, :meth:`Target.from_poles`).
    variant : str
        One of :data:`VARIANTS`.
    m : int
        Number of inputs (used only when ``target`` is given as poles).
    window : int, optional
        Window length N of the ``window-*`` variants (default 200; at least ``n + m``).
        ``algorithm1`` always uses ``N = n + m``.
    prefilter : int, optional
        Order M of the moving-average prefilter (3.11) for the ``window-*`` and
        ``forgetting-*`` variants: each transition is replaced by the mean of the last M
        (a linear combination of transitions satisfies the identity as well).
    forgetting : float, optional
        Forgetting factor lambda in (0, 1] of the ``forgetting-*`` variants (default 0.99:
        a memory of about 100 samples).
    cond_max : float
        Windows with ``cond(X) > cond_max`` are held (``ill_conditioned``).
    t_cond_max : float
        T of (1.19) with a larger condition estimate is treated as singular.
    check : {"none", "previous", "history"}, optional
        Independent stability check of a new gain (default ``"none"`` for ``algorithm1``,
        ``"history"`` otherwise).
    history : float
        Forgetting factor of the history model of ``check="history"`` (default 0.995: a
        memory of about 200 samples, twice that of the default ``forgetting``).
    rho_max : float
        A new gain with ``rho(A_ref + B_ref F) >= rho_max`` is held (``unstable``) unless it
        is better than the gain in use. The default 0.98 leaves a margin for the error of the
        reference model.
    gate : float or None, optional
        Innovation gate: a sample whose one-step prediction error under the accepted model
        exceeds ``gate`` times its running RMS in some channel is not used for identification
        (``outlier``). Default ``"auto"``: None (off) for ``algorithm1``, 6 otherwise.
    offset : {False, True, "auto"}
        Fit an affine plant ``x(k+1) = A x + B u + c`` (sensor bias, constant disturbance,
        operating point away from 0; see "Offsets" in the module docstring). ``False``
        (default) is the dissertation's estimator, unchanged. ``True`` centres the data of every
        solve (the window needs ``n + m + 1`` transitions; Algorithm 1's square window becomes
        ``N = n + m + 1``); ``"auto"`` fits the constant when the Wald test
        :func:`ddpp_opt.evidence.offset_test` on the last ``window`` consecutive samples (the
        memory ``1 / (1 - lambda)`` of the forgetting variants, ``4 (n + m + 1)`` for
        Algorithm 1) rejects ``c = 0`` at the 1e-3 level, re-deciding every such stretch
        (first after ``5 (n + m + 1)`` samples).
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
    k : int
        Samples received.
    held : dict of str to int
        Hold events by kind (:data:`HOLD_REASONS`).
    updates : int
        Accepted updates.
    first_update_k : int or None
        Sample of the first accepted update.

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
        check_choice("variant", variant, VARIANTS)
        if not (isinstance(offset, (bool, np.bool_)) or
                (isinstance(offset, str) and offset == "auto")):
            raise InvalidParameterError(
                f"offset: expected True, False or 'auto', got {offset!r}")
        self.offset: bool | str = offset if isinstance(offset, str) else bool(offset)
        o = int(self.offset is not False)  # the data carry a leading column of ones
        self._o = o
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
        n, m = tgt.n, tgt.m
        kind, _, method = variant.partition("-")
        given = {"window": window, "prefilter": prefilter, "forgetting": forgetting}
        allowed = {"algorithm1": (), "window": ("window", "prefilter"),
                   "forgetting": ("forgetting", "prefilter")}[kind]
        for name, value in given.items():
            if value is not None and name not in allowed:
                raise InvalidParameterError(
                    f"{name}: not an option of variant {variant!r} (its options: "
                    f"{', '.join(allowed) or 'none; the window is square, N = n + m'})")
        self.target, self.variant, self.n, self.m = tgt, variant, n, m
        self._kind, self._tls = kind, method == "tls"
        N = {"algorithm1": n + m + o, "forgetting": 0}[kind] if kind != "window" else \
            as_int("window", 200 if window is None else window, lo=n + m + o)
        self.window = N if kind != "forgetting" else None
        self.prefilter = None if prefilter is None else as_int("prefilter", prefilter, lo=1)
        self.forgetting = None if kind != "forgetting" else as_float(
            "forgetting", 0.99 if forgetting is None else forgetting, lo=0.0, hi=1.0,
            lo_open=True)
        self.cond_max = as_float("cond_max", cond_max, lo=1.0)
        self.t_cond_max = as_float("t_cond_max", t_cond_max, lo=1.0)
        default_check = "none" if kind == "algorithm1" else "history"
        self.check = check_choice("check", default_check if check is None else check, CHECKS)
        self.history = as_float("history", history, lo=0.0, hi=1.0, lo_open=True)
        self.rho_max = as_float("rho_max", rho_max, lo=0.0, lo_open=True)
        if gate == "auto":
            gate = None if kind == "algorithm1" else 6.0
        self.gate = None if gate is None else as_float("gate", gate, lo=1.0)
        w0 = 5 * (n + m + 1)  # the fewest samples evidence.offset_test decides on
        memory = {"algorithm1": 2 * w0, "window": N,
                  "forgetting": round(min(1e3, 1.0 / max(1.0 - (self.forgetting or 1.0), 1e-3)))
                  }[kind]
        self._auto_w = (w0, max(w0, int(memory)))  # first decision, then every this many
        self._init = (
            np.zeros((m, n)) if F_init is None else as_matrix(
                "F_init", F_init, rows=m, cols=n, allow_vector=m == 1),
            np.zeros((n, n)) if A_init is None else as_matrix("A_init", A_init, rows=n, cols=n),
            np.zeros((n, m)) if B_init is None else as_matrix("B_init", B_init, rows=n, cols=m),
        )
        self._model_given = A_init is not None and B_init is not None
        # Preallocated data blocks (nothing below is reallocated per step).
        q, p = 2 * n + m, (n + m) * n
        self._q, self._p = q, p
        self._L = _row_maps(tgt)  # [X U] rows = z_j^T L_i
        self._Ad, self._Bd = np.array(tgt.Ad), np.array(tgt.Bd)
        self._z = np.zeros(q)
        self._ring = np.zeros((N or 1, q + o))  # window rows z_j (any order), [1, z_j] with o
        self._ZL = np.zeros((max(1, min(N or q + o, q + o)), n * (p + 1)))  # rows, R_z: x L
        self._Rz = np.zeros((q, q))
        self._pf = np.zeros((self.prefilter or 1, q))  # last M raw transitions
        self._pf_w = np.full(self.prefilter or 1, 1.0 / (self.prefilter or 1))
        lam = self.forgetting or 1.0
        self._astack = np.zeros((q + 2, q + 1))  # [sqrt(lambda) R_a; 1, z] (forgetting, o)
        self._amask = math.sqrt(lam) * np.triu(np.ones((q + 1, q + 1)))
        self._triu_a = np.triu(np.ones((q + 1, q + 1)))
        self._Rab = np.zeros((q + 1, q + 1))  # R_a of the current solve
        self._traw = np.zeros((self._auto_w[1], q))  # last consecutive transitions ("auto")
        self._stack = np.zeros((p + 1 + n, p + 1))  # [sqrt(lambda) R; new rows] (forgetting)
        self._rows_z = self._stack[p + 1:].reshape(-1)  # a view
        self._mask = math.sqrt(lam) * np.triu(np.ones((p + 1, p + 1)))
        b, lam_h = _HIST_BATCH, self.history
        qh = q + o  # history rows [1, z] with the offset: an affine reference model
        self._hstack = np.zeros((qh + b, qh))  # [lambda_h^(b/2) R_h; weighted new rows]
        self._hmask = {1: math.sqrt(lam_h) * np.triu(np.ones((qh, qh))),
                       b: math.sqrt(lam_h ** b) * np.triu(np.ones((qh, qh)))}
        self._hweight = np.sqrt(lam_h ** np.arange(b - 1, -1, -1.0))[:, None]  # by age
        self._triu = np.triu(np.ones((q, q)))
        self._triu_h = np.triu(np.ones((qh, qh)))
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget all data; back to the initial gain and model (k = 0)."""
        self.F, self.A, self.B = (_frozen(a.copy()) for a in self._init)
        self.k = 0
        self.held = {r: 0 for r in HOLD_REASONS}
        self.updates = 0
        self.first_update_k: int | None = None
        self._x_prev: np.ndarray | None = None  # last feedback state (measured or predicted)
        self._x_prev_ok = False  # whether it is a finite measurement
        self._count = 0  # transitions in the data (after the prefilter)
        self._pos = 0
        self._pf_count = 0
        self._hist_count = 0
        self._hist_pos = 0
        self._theta: np.ndarray | None = None  # last [A_ref B_ref]^T of the check
        self._gate_s2 = [0.0] * self.n  # running mean square prediction error per channel
        self._gate_count = 0
        self._gate_run = 0  # outliers in a row
        self._w: np.ndarray | None = None  # TLS warm start
        self._R: np.ndarray | None = None  # R factor of [X U] (upper triangle of dgeqrf)
        self._Rh: np.ndarray | None = None  # R factor of the history data
        self._Ra: np.ndarray | None = None  # R factor of [1, z] (forgetting with the offset)
        self._use_c = self.offset is True  # whether the constant is fitted now
        self._offset_note = ("auto: undecided" if isinstance(self.offset, str) else
                             "fitted" if self.offset else "off")
        self._traw_count = 0  # consecutive finite transitions seen ("auto")
        self._zbar = np.zeros(self._q)  # (weighted) mean transition of the last solve
        self.c: np.ndarray | None = None
        self.x_eq: np.ndarray | None = None
        self.u_eq: np.ndarray | None = None
        if self._o:
            self.c, self.x_eq = _frozen(np.zeros(self.n)), _frozen(np.zeros(self.n))
            self.u_eq = _frozen(np.zeros(self.m))
        for a in (self._ring, self._stack, self._hstack, self._astack):
            a[:] = 0.0

    # ------------------------------------------------------------------ one sample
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
        n, m = self.n, self.m
        xk = np.array(x, dtype=float).reshape(-1)
        if xk.size != n:
            raise DimensionError(f"x: expected {n} entries, got {xk.size}")
        k = self.k
        self.k = k + 1
        x_ok = math.isfinite(float(xk @ xk))
        if self._x_prev is None:
            return self._finish(xk, x_ok, None, "warmup", math.nan, k)
        if u_prev is None:
            raise DimensionError("u_prev: expected the input u(k-1) for k >= 1, got None")
        uk = np.asarray(u_prev, dtype=float).reshape(-1)
        if uk.size != m:
            raise DimensionError(f"u_prev: expected {m} entries, got {uk.size}")
        if not (x_ok and self._x_prev_ok and math.isfinite(float(uk @ uk))):
            self._traw_count = 0  # the Wald test needs consecutive samples
            return self._finish(xk, x_ok, uk, "nonfinite", math.nan, k)
        z = self._z
        z[:n] = self._x_prev
        z[n: n + m] = uk
        z[n + m:] = xk
        if isinstance(self.offset, str):
            self._auto_offset(z, k)
        if self.gate is not None and self.updates and self._outlier(xk, z):
            return self._finish(xk, x_ok, uk, "outlier", math.nan, k)
        if self.check == "history":
            self._history_add(z)
        reason, cond, F, A, B = self._solve() if self._push(z) else \
            ("warmup", math.nan, None, None, None)
        if reason == "updated":
            assert F is not None and A is not None and B is not None  # an update has all three
            if self.check != "none" and not self._stable(F):
                reason = "unstable"
            else:
                self.F, self.A, self.B = _frozen(F), _frozen(A), _frozen(B)
                if self._o:
                    self._set_equilibrium()
        return self._finish(xk, x_ok, uk, reason, cond, k)

    def _set_equilibrium(self) -> None:
        """The constant ``c = mean(x(j+1) - A x(j) - B u(j))`` over the (weighted) data of the
        solve (the intercept of the centred fit) and ``x* = (I - A - B F)^-1 c``, ``u* = F x*``
        (zeros while the constant is not fitted)."""
        n, m = self.n, self.m
        c = np.zeros(n)
        if self._use_c:
            zb = self._zbar
            c = zb[n + m:] - self.A @ zb[:n] - self.B @ zb[n: n + m]
        lu, piv, info = lapack.dgetrf(np.eye(n) - self.A - self.B @ self.F)
        x_eq = lapack.dgetrs(lu, piv, c)[0] if info == 0 else np.full(n, np.nan)
        self.c, self.x_eq, self.u_eq = _frozen(c), _frozen(x_eq), _frozen(self.F @ x_eq)

    def _auto_offset(self, z: np.ndarray, k: int) -> None:
        """``offset="auto"``: keep the last consecutive transitions and decide whether to fit
        the constant by :func:`ddpp_opt.evidence.offset_test` on them, first after
        ``5 (n + m + 1)`` transitions, then every ``window`` (memory) transitions."""
        n, m = self.n, self.m
        W0, W = self._auto_w
        self._traw[self._traw_count % W] = z
        self._traw_count += 1
        t = self._traw_count
        if t != W0 and t % W:
            return
        rows = self._traw[:t] if t < W else np.roll(self._traw, -(t % W), axis=0)
        X0 = np.vstack([rows[:, :n], rows[-1:, n + m:]]).T  # x(j) ... x(j + N)
        use, stat = evidence.offset_test(X0, rows[:, n: n + m].T)
        self._offset_note = (f"auto (k = {k}, last {rows.shape[0]} samples): Wald statistic "
                             f"{stat:.3g} for c = 0: {'fitted' if use else 'not fitted'}")
        if use != self._use_c:
            self._use_c, self._w = use, None  # (restart the TLS warm start)

    def _finish(self, xk: np.ndarray, x_ok: bool, uk: np.ndarray | None, reason: str,
                cond: float, k: int) -> OnlineStep:
        if x_ok:
            x_fb = xk
        elif self._x_prev is None:
            x_fb = np.zeros(self.n)
        elif self._has_model() and uk is not None and math.isfinite(float(uk @ uk)):
            x_fb = self._predict(np.concatenate([self._x_prev, uk]))
        else:
            x_fb = self._x_prev.copy()
        self._x_prev, self._x_prev_ok = x_fb, x_ok
        if reason == "updated":
            self.updates += 1
            if self.first_update_k is None:
                self.first_update_k = k
        else:
            self.held[reason] += 1
        x_fb.setflags(write=False)
        status = "updated" if reason == "updated" else "held"
        return OnlineStep(self.F, self.A, self.B, status, reason, cond, k, x_fb, self.c,
                          self.x_eq, self.u_eq, self._offset_note)

    # ------------------------------------------------------------------ data
    def _outlier(self, xk: np.ndarray, z: np.ndarray) -> bool:
        """Innovation gate: is the one-step prediction error ``e = x(k) - x_hat(k)``
        (:meth:`_predict`) beyond ``gate`` running RMS values in some channel (exponentially
        weighted over the accepted samples, with a clipped, robust update)? Outliers are not
        used for identification; after ``_GATE_PATIENCE`` outliers in a row the gate restarts
        (the plant changed). Plain floats: faster than numpy calls for a few channels."""
        e2 = [v * v for v in (xk - self._predict(z)).tolist()]
        s2 = self._gate_s2
        assert self.gate is not None  # called only with the gate on
        g2 = self.gate * self.gate
        restart = self._gate_count == 0 or self._gate_run >= _GATE_PATIENCE
        if not restart and self._gate_count >= _GATE_MIN:
            for a, s, x in zip(e2, s2, xk.tolist()):
                if a > g2 * s + 1e-16 * x * x:  # (floor: rounding errors of exact data)
                    self._gate_run += 1
                    return True
        if restart:
            self._gate_s2 = [a + _TINY for a in e2]
            self._gate_count = 0
        else:
            lam = _GATE_LAMBDA
            self._gate_s2 = [lam * s + (1.0 - lam) * min(a, g2 * s) + _TINY
                             for a, s in zip(e2, s2)]
        self._gate_count += 1
        self._gate_run = 0
        return False

    def _predict(self, z: np.ndarray) -> np.ndarray:
        """One-step prediction ``A x(k-1) + B u(k-1)`` from ``z[:n+m] = [x(k-1); u(k-1)]``
        with the history model of the check when there is one (a least-squares predictor),
        else with the accepted model."""
        n, m, o = self.n, self.m, self._o
        theta = self._theta
        if theta is not None:
            return z[: n + m] @ theta[o:] + (theta[0] if o else 0.0)
        x = self.A @ z[:n] + self.B @ z[n: n + m]
        return x + self.c if o and self.c is not None else x

    def _history_add(self, z: np.ndarray) -> None:
        """Fold a transition into the exponentially weighted history of ``check="history"``:
        ``R_h <- qr([lambda_h^(b/2) R_h; weighted rows])``, one sample at a time for the first
        ``_HIST_EARLY`` samples, then in batches of ``_HIST_BATCH`` (one QR per batch); the
        reference model is refreshed after each fold."""
        q, o = self._q + self._o, self._o
        S = self._hstack
        S[q + self._hist_pos, :o] = 1.0
        S[q + self._hist_pos, o:] = z
        self._hist_pos += 1
        self._hist_count += 1
        b = 1 if self._hist_count <= _HIST_EARLY else _HIST_BATCH
        if self._hist_pos < b:
            return
        S[q: q + b] *= self._hweight[-b:]
        if self._Rh is not None:
            np.multiply(self._Rh[:q], self._hmask[b], out=S[:q])
        self._Rh = lapack.dgeqrf(S[: q + b])[0]
        self._hist_pos = 0
        self._theta = self._reference()

    def _has_model(self) -> bool:
        """A model to predict with or check against: accepted, or given as A_init, B_init."""
        return bool(self.updates) or self._model_given

    def _push(self, z: np.ndarray) -> bool:
        """Store one transition (the prefiltered one when asked); True when X can be formed."""
        if self.prefilter:
            M = self.prefilter
            self._pf[self._pf_count % M] = z
            self._pf_count += 1
            if self._pf_count < M:
                return False
            z = self._pf_w @ self._pf  # (3.11): the mean of the last M transitions
        if self._o:
            if self._kind == "forgetting":  # R_a <- qr([sqrt(lambda) R_a; 1, z]) (rank one)
                S, q = self._astack, self._q
                if self._Ra is not None:
                    np.multiply(self._Ra[: q + 1], self._amask, out=S[: q + 1])
                S[q + 1, 0] = 1.0
                S[q + 1, 1:] = z
                self._Ra = lapack.dgeqrf(S)[0]
            else:
                self._ring[self._pos, 0] = 1.0
                self._ring[self._pos, 1:] = z
                self._pos = (self._pos + 1) % self._ring.shape[0]
        elif self._kind == "forgetting":
            # rows of [X U] for z, appended to sqrt(lambda) R; the QR restores the triangle
            S = self._stack
            if self._R is not None:
                np.multiply(self._R[: self._p + 1], self._mask, out=S[: self._p + 1])
            np.dot(z, self._L, out=self._rows_z)  # the n new rows of [X U]
            self._R = lapack.dgeqrf(S)[0]
        else:
            self._ring[self._pos] = z
            self._pos = (self._pos + 1) % self._ring.shape[0]
        self._count += 1
        return self._count >= self.n + self.m + int(self._use_c)

    def _solve(self) -> tuple[str, float, Any, Any, Any]:
        """Solve the identity (1.15) for the current data; returns (reason, cond, F, A, B)."""
        p = self._p
        if self._o and self._kind == "algorithm1" and self._use_c:
            # (4.2) on the centred square window: the last n + m rows of the R factor of
            # [1, Z] (N = n + m + 1 transitions) span the centred rows (Frisch-Waugh)
            Ra = lapack.dgeqrf(self._ring)[0]
            Ra = np.multiply(Ra, self._triu_a[: Ra.shape[0]], out=self._Rab[: Ra.shape[0]])
            self._zbar = Ra[0, 1:] / Ra[0, 0]
            XU = np.matmul(Ra[1:, 1:], self._L, out=self._ZL[: self.n + self.m])
            verdict, rcond, eta = self._square_solve(XU.reshape(p, p + 1), p)
            if verdict:
                return verdict, _inv(rcond), None, None, None
        elif self._kind == "algorithm1":
            ring = self._ring
            if self._o:  # "auto", not fitted: Algorithm 1 on the newest n + m transitions
                N = ring.shape[0]
                keep = (np.arange(min(self._count, N)) + (self._pos if self._count >= N
                                                          else 0)) % N  # oldest first
                ring = ring[keep[-(self.n + self.m):], 1:]
            XU = np.matmul(ring, self._L, out=self._ZL[: self.n + self.m])
            # [X U] of (1.17)-(1.18), rows permuted
            verdict, rcond, eta = self._square_solve(XU.reshape(p, p + 1), p)
            if verdict:
                return verdict, _inv(rcond), None, None, None
        else:
            if self._o:
                # [1, Z] = Q R_a: R_a[1:, 1:] is the factor of the (weighted) centred Z, the
                # whole R_a[:, 1:] that of Z; R_a[0, 1:] / R_a[0, 0] the (weighted) mean
                if self._kind == "forgetting":
                    assert self._Ra is not None  # set by _push
                    Ra = self._Ra[: self._q + 1]
                else:
                    rows = self._ring[: min(self._count, self._ring.shape[0])]
                    Ra = lapack.dgeqrf(rows)[0][: self._q + 1]
                Ra = np.multiply(Ra, self._triu_a[: Ra.shape[0]], out=self._Rab[: Ra.shape[0]])
                self._zbar = Ra[0, 1:] / Ra[0, 0]
                rows = Ra[1:, 1:] if self._use_c else Ra[:, 1:]
                ZL = np.matmul(rows, self._L, out=self._ZL[: rows.shape[0]])
                self._R = lapack.dgeqrf(ZL.reshape(-1, p + 1))[0]
            elif self._kind == "window":
                rows = self._ring[: min(self._count, self._ring.shape[0])]
                r = min(rows.shape[0], self._q)
                if rows.shape[0] > self._q:  # compress the window to its R factor first
                    rows = np.multiply(lapack.dgeqrf(rows)[0][:r], self._triu[:r],
                                       out=self._Rz[:r])
                ZL = np.matmul(rows, self._L, out=self._ZL[:r])  # stacked rows (R_z) L_i
                self._R = lapack.dgeqrf(ZL.reshape(-1, p + 1))[0]  # same R as [X U]
            assert self._R is not None  # set by the branches above
            R = self._R[: p + 1]
            rcond = lapack.dtrcon(R[:p, :p], norm="1")[0]
            verdict = self._verdict(rcond)
            if verdict:
                return verdict, _inv(rcond), None, None, None
            eta = lapack.dtrtrs(R[:p, :p], R[:p, p])[0]  # least squares
            if self._tls and R.shape[0] > p:  # (p rows: [X U] is p x (p+1), TLS = LS)
                eta = self._tls_solve(R, eta)
        if not math.isfinite(float(eta @ eta)):
            return "nonfinite", _inv(rcond), None, None, None
        return self._recover(eta, _inv(rcond))

    def _square_solve(self, XU: np.ndarray, p: int) -> tuple[str | None, float, Any]:
        """(4.2) ``eta = X^-1 U`` for the square ``[X U]`` by LU, with the reciprocal condition
        estimate and the hold verdict of :meth:`_verdict` (eta None when held)."""
        from scipy.linalg import lapack

        X = XU[:, :p]
        lu, piv, info = lapack.dgetrf(X)
        rcond = lapack.dgecon(lu, lapack.dlange("1", X), norm="1")[0] if info == 0 else 0.0
        verdict = self._verdict(rcond)
        if verdict:
            return verdict, rcond, None
        return None, rcond, lapack.dgetrs(lu, piv, XU[:, p])[0]

    def _verdict(self, rcond: float) -> str:
        """The nonsingularity test: ``singular`` for a reciprocal condition estimate below
        ``p eps`` (the floating-point reading of ``rank(X) == n N`` in Algorithm 1),
        ``ill_conditioned`` for ``cond > cond_max``, else ``""``."""
        if not rcond > self._p * _EPS:
            return "singular"
        return "ill_conditioned" if rcond * self.cond_max < 1.0 else ""

    def _tls_solve(self, R: np.ndarray, eta_ls: np.ndarray) -> np.ndarray:
        """TLS (3.7)-(3.8): the smallest right singular vector ``[eta; -1]`` of ``[X U]`` (of its
        R factor) by inverse iteration ``w <- (R^T R)^-1 w`` to convergence, warm-started from
        the previous sample's vector (typically two iterations; from the LS solution at a cold
        start). The error shrinks by ``(s_{p+1} / s_p)^2`` per iteration; when that ratio is
        close to 1 (barely identifiable data) a warm start stops after ``_TLS_WARM_ITERATIONS``
        and the next samples continue (tracking). NaN when the TLS solution does not exist
        (``V22 ~ 0``)."""
        p = self._p
        cold = self._w is None
        w = np.append(eta_ls, -1.0) if self._w is None else self._w
        w = w / math.sqrt(float(w @ w))
        for _ in range(50 if cold else _TLS_WARM_ITERATIONS):
            y = lapack.dtrtrs(R, lapack.dtrtrs(R, w, trans=1)[0])[0]
            nrm = math.sqrt(float(y @ y))
            if not 0.0 < nrm < math.inf:  # exact data: R singular, LS is exact
                self._w = None
                return eta_ls
            y /= nrm if y[p] * w[p] >= 0 else -nrm
            converged = float(w @ y) > 1.0 - 1e-15
            w = y
            if converged:
                break
        if abs(w[p]) < 1e3 * _EPS:
            self._w = None
            return np.full(p, np.nan)
        self._w = w
        return w[:p] / -w[p]

    def _recover(self, eta: np.ndarray, cond: float) -> tuple[str, float, Any, Any, Any]:
        """(1.19): ``A = T^-1 (A_d T - B_d F)``, ``B = T^-1 B_d``."""
        n = self.n
        T = eta[: n * n].reshape(n, n)
        F = eta[n * n:].reshape(self.m, n)
        lu, piv, info = lapack.dgetrf(T)
        if info != 0:
            return "singular_T", cond, None, None, None
        Ti = lapack.dgetri(lu, piv)[0]  # n x n inverse (no multi-RHS triangular solve)
        if not lapack.dlange("1", T) * lapack.dlange("1", Ti) <= self.t_cond_max:  # cond_1(T)
            return "singular_T", cond, None, None, None
        B = Ti @ self._Bd
        return "updated", cond, F, Ti @ (self._Ad @ T) - B @ F, B

    def _stable(self, F: np.ndarray) -> bool:
        """The independent check: accept F when ``rho(A_ref + B_ref F) < rho_max``, or when it
        is better than the gain in use (so that a poor reference model or a tight
        ``rho_max`` cannot freeze an unstable initial gain such as F(0) = 0)."""
        theta = self._theta if self.check == "history" else self._reference()
        if theta is None:
            return True
        n = self.n
        if self.check == "history":
            theta = theta[self._o:]  # (drop the constant of the affine history model)
        rho2 = _rho2(theta[:n] + F.T @ theta[n:])  # (A + B F)^T = A^T + F^T B^T
        return rho2 < self.rho_max ** 2 or rho2 < _rho2(theta[:n] + self.F.T @ theta[n:])

    def _reference(self) -> np.ndarray | None:
        """``[A_ref B_ref]^T`` of the stability check, or None before a model exists."""
        n, m = self.n, self.m
        if self.check == "previous":
            return np.vstack([self.A.T, self.B.T]) if self._has_model() else None
        if self.check != "history" or self._hist_count < n + m:
            return None
        assert self._Rh is not None  # history rows were added (count >= n + m)
        r = n + m + self._o  # with the offset: [c A B]^T, the constant first
        if self._hist_count < r:
            return None
        R11 = self._Rh[:r, :r]
        if not lapack.dtrcon(R11, norm="1")[0] > r * _EPS:
            return None
        Ri = np.multiply(lapack.dtrtri(R11)[0], self._triu_h[:r, :r])
        return Ri @ self._Rh[:r, r: self._q + self._o]  # least squares [(c) A B]^T

    def __repr__(self) -> str:
        opts = {"window": self.window if self._kind == "window" else None,
                "prefilter": self.prefilter, "forgetting": self.forgetting, "check": self.check,
                "offset": self.offset or None}
        text = ", ".join(f"{k}={v}" for k, v in opts.items() if v is not None)
        return f"OnlineEstimator({self.variant!r}, n={self.n}, m={self.m}, {text})"


def _inv(rcond: float) -> float:
    return 1.0 / rcond if rcond > 0 else math.inf


# ---------------------------------------------------------------------- closed loop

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
    s = as_vector("std", std)
    s = np.full(n, s[0]) if s.size == 1 else s
    if s.size != n:
        raise DimensionError(f"std: expected 1 or {n} entries, got {s.size}")
    if (s < 0).any():
        raise InvalidParameterError(f"std: expected values >= 0, got {s.tolist()}")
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
    """A closed-loop run under the online update (see :func:`run_online`).

    Attributes
    ----------
    x : ndarray, shape (n, K+1)
        True states.
    x_meas : ndarray, shape (n, K+1)
        Measured states (NaN where a sample was dropped).
    u, v : ndarray, shape (m, K)
        Applied inputs ``u(k) = F(k) x_fb(k) + v(k)`` and excitation.
    F : ndarray, shape (K, m, n)
        Gains ``F(k)``.
    A, B : ndarray, shape (K, n, n) and (K, n, m)
        Models ``(A(k), B(k))``.
    accepted : ndarray of bool, shape (K,)
    reasons : list of str
        ``OnlineStep.reason`` per step.
    cond : ndarray, shape (K,)
    held : dict of str to int
        Hold events by kind.
    first_update_k : int or None
    h : float or None
    steps : int
        Steps simulated (K, or fewer if the state diverged).
    diverged_k : int or None
        Sample at which the true state left ``x_max`` or became non-finite.
    wall_s : float
        Wall time of the loop.
    c : ndarray, shape (K, n) or None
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
    held: dict[str, int]
    first_update_k: int | None
    h: float | None
    steps: int
    diverged_k: int | None = None
    wall_s: float = 0.0
    c: np.ndarray | None = None


def run_online(plant: Any, estimator: OnlineEstimator | None, v: Any, x0: Any, *,
               noise: Any = None, F: Any = None, x_max: float = 1e6) -> OnlineRun:
    """Close the loop ``u(k) = F(k) x_meas(k) + v(k)`` with the online update (Algorithm 1).

    At every sample the estimator receives ``x_meas(k) = x(k) + eps(k)`` and ``u(k-1)`` and
    returns ``F(k)``; the plant is advanced one period with ``u(k)`` held.

    Parameters
    ----------
    plant : object
        Anything with ``n``, ``m``, ``h`` and ``step(x, u)`` (:mod:`ddpp_opt.simulate`).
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
        Shapes inconsistent with the plant.
    """
    if not all(hasattr(plant, a) for a in ("n", "m", "step")):
        raise InvalidParameterError(
            f"plant: expected an object with n, m and step(x, u), got {type(plant).__name__}")
    n, m = int(plant.n), int(plant.m)
    v = as_matrix("v", v, rows=m, allow_vector=True)
    K = v.shape[1]
    x = as_vector("x0", x0, size=n)
    eps = np.zeros((n, K + 1)) if noise is None else as_matrix(
        "noise", noise, rows=n, cols=K + 1, allow_nan=True)
    x_max = as_float("x_max", x_max, lo=0.0, lo_open=True)
    if estimator is not None:
        if not isinstance(estimator, OnlineEstimator):
            raise InvalidParameterError(
                f"estimator: expected an OnlineEstimator or None, got {type(estimator).__name__}")
        if (estimator.n, estimator.m) != (n, m):
            raise DimensionError(f"estimator: built for n = {estimator.n}, m = {estimator.m}, "
                                 f"the plant has n = {n}, m = {m}")
        estimator.reset()
        Fk = estimator.F
    else:
        Fk = np.zeros((m, n)) if F is None else as_matrix("F", F, rows=m, cols=n,
                                                          allow_vector=m == 1)
    xs, xm = np.full((n, K + 1), np.nan), np.full((n, K + 1), np.nan)
    us = np.zeros((m, K))
    Fs, As, Bs = np.zeros((K, m, n)), np.zeros((K, n, n)), np.zeros((K, n, m))
    accepted, cond = np.zeros(K, bool), np.full(K, np.nan)
    cs = np.zeros((K, n)) if estimator is not None and estimator.offset is not False else None
    reasons: list[str] = []
    xs[:, 0] = x
    u_prev = None
    diverged = None
    steps = K
    t0 = time.perf_counter()
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(K):
            meas = x + eps[:, k]
            xm[:, k] = meas
            if estimator is not None:
                st = estimator.update(meas, u_prev)
                Fk, x_fb = st.F, st.x
                As[k], Bs[k] = st.A, st.B
                accepted[k], cond[k] = st.accepted, st.cond
                reasons.append(st.reason)
                if cs is not None and st.c is not None:
                    cs[k] = st.c
            else:
                x_fb = meas if np.isfinite(meas).all() else (xm[:, k - 1] if k else x)
            Fs[k] = Fk
            uk = Fk @ x_fb + v[:, k]
            if not np.isfinite(uk).all():  # cannot happen with a finite F and x_fb
                uk = v[:, k].copy()
            us[:, k] = uk
            u_prev = uk
            x = plant.step(x, uk)
            xs[:, k + 1] = x
            if not (np.abs(x).max() <= x_max):
                diverged, steps = k + 1, k + 1
                break
    wall = time.perf_counter() - t0
    xm[:, steps] = xs[:, steps] + eps[:, steps]
    held = dict(estimator.held) if estimator is not None else {r: 0 for r in HOLD_REASONS}
    first = estimator.first_update_k if estimator is not None else None
    return OnlineRun(xs[:, : steps + 1], xm[:, : steps + 1], us[:, :steps], v[:, :steps],
                     Fs[:steps], As[:steps], Bs[:steps], accepted[:steps], reasons,
                     cond[:steps], held, first, getattr(plant, "h", None), steps, diverged,
                     wall, None if cs is None else cs[:steps])


def _sorted_eigs(M: np.ndarray) -> np.ndarray:
    """Eigenvalues of a stack of matrices, each row sorted like MATLAB ``sort``."""
    e = np.linalg.eigvals(M)
    e = np.where(e.imag == 0, e.real + 0j, e)
    order = np.lexsort((np.angle(e), np.abs(e)), axis=-1)
    return np.take_along_axis(e, order, axis=-1)


def tracking_errors(run: OnlineRun, A: Any, B: Any, F0: Any, poles: Any) -> dict[str, np.ndarray]:
    """Per-step errors of Figs. 4.3 / 4.5 against the plant's linearization ``(A, B)``.

    Returns
    -------
    dict of str to ndarray, each of length ``run.steps``
        ``dA``, ``dB``: (2.18) ``||A(k) - A||_2``, ``||B(k) - B||_2``; ``dlambda``: (2.19)
        ``max_j |lambda_j(A + B F(k)) - p_j|`` (MATLAB-sorted pairing, as
        :func:`ddpp_opt.metrics.pole_error`); ``rho``: (2.21) ``rho(A + B F(k))``;
        ``F_err``: ``||F(k) - F0||_2``; ``x_norm``: ``||x(k)||_2`` of the true state.
    """
    A = as_matrix("A", A)
    n = A.shape[0]
    A = as_matrix("A", A, cols=n)
    B = as_matrix("B", B, rows=n)
    F0 = as_matrix("F0", F0, rows=B.shape[1], cols=n, allow_vector=B.shape[1] == 1)
    target = matlab_sort(as_poles("poles", poles, n=n))
    cl = A[None] + B[None] @ run.F
    lam = _sorted_eigs(cl)
    return {
        "dA": np.linalg.norm(run.A - A[None], 2, axis=(1, 2)),
        "dB": np.linalg.norm(run.B - B[None], 2, axis=(1, 2)),
        "dlambda": np.abs(lam - target[None]).max(axis=1),
        "rho": np.abs(lam).max(axis=1),
        "F_err": np.linalg.norm(run.F - F0[None], 2, axis=(1, 2)),
        "x_norm": np.linalg.norm(run.x[:, : run.steps], axis=0),
    }


# ---------------------------------------------------------------------- TOML runs (ddpp online)

_SPEC_KEYS = ("title", "description", "plant", "experiment", "run")
_PLANT_KEYS = ("model", "preset", "h")
_EXPERIMENT_KEYS = ("duration", "x0", "poles", "excitation", "noise_states", "seed", "settle",
                    "last")
_RUN_KEYS = ("label", "variant", "noise_std", "options", "dropout", "burst", "seed",
             "offset")
MAX_SAMPLES = 10**6
"""Longest online run (samples) a spec may ask for."""
_X_MAX = 1e3  # a spec run stops when a state exceeds this (the robot has long fallen over)
_OPTION_KEYS = ("window", "prefilter", "forgetting", "cond_max", "t_cond_max", "check",
                "history", "rho_max", "gate")


def _numbers(value: Any, path: str, size: int | None = None) -> list[float]:
    if not isinstance(value, list) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise SpecError(f"{path}: expected a list of numbers, got {value!r}")
    if size is not None and len(value) != size:
        raise SpecError(f"{path}: expected {size} numbers, got {len(value)}")
    if not all(math.isfinite(v) for v in value):
        raise SpecError(f"{path}: expected finite numbers, got {value!r}")
    return [float(v) for v in value]


def load_spec(path: str | Path) -> dict[str, Any]:
    """Read and validate the TOML specification of ``ddpp online`` (see :func:`parse_spec`).

    Raises
    ------
    SpecError
        Unreadable file, bad TOML, or an invalid entry (the message names the key).
    """
    raw = read_toml(path)
    return parse_spec(raw, str(path))


def parse_spec(raw: dict[str, Any], source: str = "") -> dict[str, Any]:
    """Validate an online-run specification (as read from TOML).

    Layout: ``[plant]`` (``model``, ``preset``, ``h``: a mechanics preset, simulated
    nonlinearly), ``[experiment]`` (``duration`` [s], ``x0``, ``poles`` (numbers or
    ``[re, im]`` pairs), ``excitation = {low, high}`` (uniform v), ``noise_states`` (state
    names the noise acts on), ``seed``, ``settle`` [s] and ``last`` [s] of the summary) and one
    ``[[run]]`` table per run (``label``, ``variant``, ``noise_std``, ``options`` (estimator
    options), ``dropout``, ``burst = {start, duration, std}`` (times in s), ``seed``,
    ``offset`` (``false`` (default), ``true`` or ``"auto"``, as :class:`OnlineEstimator`)).

    Returns
    -------
    dict
        The normalized spec.

    Raises
    ------
    SpecError
        The first problem found, naming its key (e.g. ``run[2].variant``).
    """
    from .mechanics.robot import MODELS, PRESETS, STATES_2D, STATES_3D

    if not isinstance(raw, dict):
        raise SpecError(f"spec: expected a table, got {type(raw).__name__}")
    spec_unknown(raw, _SPEC_KEYS, "")
    title = spec_get(raw, "title", "", str, Path(source).stem or "online")
    plant = dict(spec_get(raw, "plant", "", dict))
    spec_unknown(plant, _PLANT_KEYS, "plant")
    model = spec_get(plant, "model", "plant", str)
    if model not in MODELS:
        raise SpecError(f"plant.model: unknown model {model!r}; valid: {', '.join(MODELS)}")
    preset = spec_get(plant, "preset", "plant", str)
    valid = tuple(PRESETS[model]) + (("chapter2-printed",) if model == "robot-2d" else ())
    if preset not in valid:
        raise SpecError(f"plant.preset: unknown preset {preset!r} for {model}; valid: "
                        f"{', '.join(valid)}")
    h = spec_number(plant, "h", "plant", lo=0.0, lo_open=True, hi=2.5e6)
    n = 4 if model == "robot-2d" else 6

    exp = dict(spec_get(raw, "experiment", "", dict))
    spec_unknown(exp, _EXPERIMENT_KEYS, "experiment")
    duration = spec_number(exp, "duration", "experiment")
    if not 10 * h <= duration <= MAX_SAMPLES * h:
        raise SpecError(f"experiment.duration: expected 10 to {MAX_SAMPLES} samples "
                        f"({10 * h:g} to {MAX_SAMPLES * h:g} s), got {duration}")
    samples = int(round(duration / h))
    x0 = _numbers(spec_get(exp, "x0", "experiment", list), "experiment.x0", n)
    poles: list[complex] = []
    for i, p in enumerate(spec_get(exp, "poles", "experiment", list)):
        if isinstance(p, list):
            re_im = _numbers(p, f"experiment.poles[{i}]", 2)
            poles.append(complex(*re_im))
        elif isinstance(p, (int, float)) and not isinstance(p, bool):
            poles.append(complex(p))
        else:
            raise SpecError(f"experiment.poles[{i}]: expected a number or [re, im], got {p!r}")
    try:
        as_poles("experiment.poles", poles, n=n)
    except (InvalidParameterError, DimensionError) as exc:
        raise SpecError(str(exc)) from exc
    exc_ = dict(spec_get(exp, "excitation", "experiment", dict))
    spec_unknown(exc_, ("low", "high"), "experiment.excitation")
    low = spec_number(exc_, "low", "experiment.excitation")
    high = spec_number(exc_, "high", "experiment.excitation")
    if not low <= high:
        raise SpecError(f"experiment.excitation.high: expected high >= low, got low={low}, "
                        f"high={high}")
    states = STATES_2D if n == 4 else STATES_3D
    noise_states = spec_get(exp, "noise_states", "experiment", list, list(states))
    for i, s in enumerate(noise_states):
        if s not in states:
            raise SpecError(f"experiment.noise_states[{i}]: unknown state {s!r}; valid: "
                            f"{', '.join(states)}")
    seed = spec_number(exp, "seed", "experiment", 0, lo=0, integer=True)
    settle = spec_number(exp, "settle", "experiment", 1.0, lo=0.0)
    last = spec_number(exp, "last", "experiment", 5.0, lo=0.0, lo_open=True)

    runs = spec_get(raw, "run", "", list)
    if not runs:
        raise SpecError("run: expected at least one [[run]] table")
    parsed = []
    for i, r in enumerate(runs):
        path = f"run[{i}]"
        if not isinstance(r, dict):
            raise SpecError(f"{path}: expected a table, got {type(r).__name__}")
        spec_unknown(r, _RUN_KEYS, path)
        variant = spec_get(r, "variant", path, str)
        if variant not in VARIANTS:
            raise SpecError(f"{path}.variant: unknown variant {variant!r}; valid: "
                            f"{', '.join(VARIANTS)}")
        label = spec_get(r, "label", path, str, variant)
        noise = spec_get(r, "noise_std", path, (float, list), 0.0)
        if isinstance(noise, list):
            _numbers(noise, f"{path}.noise_std", n)
        else:
            spec_number(r, "noise_std", path, 0.0)  # finite; the sign is checked below
        if (min(noise) if isinstance(noise, list) else noise) < 0:
            raise SpecError(f"{path}.noise_std: expected values >= 0, got {noise!r}")
        options = dict(spec_get(r, "options", path, dict, {}))
        spec_unknown(options, _OPTION_KEYS, f"{path}.options")
        for key in ("window", "prefilter"):  # sizes of preallocated buffers
            if key in options:
                spec_number(options, key, f"{path}.options", lo=1, hi=samples, integer=True)
        dropout = spec_number(r, "dropout", path, 0.0, lo=0.0)
        if not dropout < 1:
            raise SpecError(f"{path}.dropout: expected a fraction in [0, 1), got {dropout}")
        burst = spec_get(r, "burst", path, dict, None)
        if burst is not None:
            spec_unknown(burst, ("start", "duration", "std"), f"{path}.burst")
            burst = {k: spec_number(burst, k, f"{path}.burst", lo=0.0) for k in
                     ("start", "duration", "std")}
        run_seed = spec_number(r, "seed", path, seed, lo=0, integer=True)
        offset = spec_get(r, "offset", path, (bool, str), False)
        if isinstance(offset, str) and offset != "auto":
            raise SpecError(f'{path}.offset: expected true, false or "auto", got {offset!r}')
        try:  # the estimator checks its options (values, and whether the variant has them)
            OnlineEstimator(poles, variant, offset=offset, **options)
        except (InvalidParameterError, DimensionError) as exc:
            raise SpecError(f"{path}.options: {exc}") from exc
        parsed.append({"label": label, "variant": variant, "noise_std": noise,
                       "options": options, "dropout": dropout, "burst": burst,
                       "seed": run_seed, "offset": offset})
    return {"title": title, "source": source, "plant": {"model": model, "preset": preset, "h": h},
            "experiment": {"duration": duration, "x0": x0, "poles": poles, "low": low,
                           "high": high, "noise_states": list(noise_states), "seed": seed,
                           "settle": settle, "last": last},
            "runs": parsed}


def run_spec(spec: dict[str, Any]) -> list[dict[str, Any]]:
    """Run every ``[[run]]`` of a parsed spec next to its ideal-gain reference run.

    Each run and its reference use the same seed: the same excitation, measurement noise,
    dropouts and bursts; the reference applies the fixed gain F0 placing the poles of the
    plant's own linearization (:func:`ideal_gain`).

    Returns
    -------
    list of dict
        Per run: the summary of ``ddpp online --json`` (see :func:`summarize`) under
        ``"summary"`` and the time series for :func:`ddpp_opt.plots.online_figures`.
    """
    from .mechanics.robot import derive

    pl, ex = spec["plant"], spec["experiment"]
    model = derive(pl["model"], pl["preset"], pl["h"])
    n = model.A.shape[0]
    poles = ex["poles"]
    F0 = ideal_gain(model.A, model.B, poles)
    K = int(round(ex["duration"] / pl["h"]))
    out = []
    for r in spec["runs"]:
        gen = np.random.default_rng(r["seed"])
        g_v, g_noise = gen.spawn(2)
        v = g_v.uniform(ex["low"], ex["high"], (model.B.shape[1], K))
        std = np.zeros(n)
        if isinstance(r["noise_std"], list):
            std[:] = r["noise_std"]
        else:
            std[[model.states.index(s) for s in ex["noise_states"]]] = r["noise_std"]
        burst = None
        if r["burst"] is not None:
            b0 = min(int(round(r["burst"]["start"] / pl["h"])), K + 1)
            b1 = min(b0 + int(round(r["burst"]["duration"] / pl["h"])), K + 1)
            burst = (b0, b1, r["burst"]["std"])
        eps = measurement_noise(n, K, std, dropout=r["dropout"], burst=burst, rng=g_noise)
        est = OnlineEstimator(poles, r["variant"], offset=r.get("offset", False), **r["options"])
        run = run_online(model.plant, est, v, ex["x0"], noise=eps, x_max=_X_MAX)
        ideal = run_online(model.plant, None, v, ex["x0"], noise=eps, F=F0, x_max=_X_MAX)
        err = tracking_errors(run, model.A, model.B, F0, poles)
        summary = summarize(run, ideal, err, F0, model.states, pl["h"], ex["settle"],
                            ex["last"])
        summary = {"label": r["label"], "variant": r["variant"], "noise_std": r["noise_std"],
                   **summary, "options": r["options"], "dropout": r["dropout"],
                   "burst": r["burst"], "seed": r["seed"], "offset": r.get("offset", False)}
        h = pl["h"]
        out.append({"summary": summary, "label": r["label"], "states": list(model.states),
                    "t": h * np.arange(run.steps + 1), "x": run.x, "u": run.u, "F": run.F,
                    "F0": F0, "x_ideal": ideal.x[:, : run.steps + 1], "held_k":
                    np.flatnonzero(~run.accepted), **err})
    return out


def summarize(run: OnlineRun, ideal: OnlineRun, err: dict[str, np.ndarray], F0: np.ndarray,
              states: tuple[str, ...], h: float, settle: float = 1.0,
              last: float = 5.0) -> dict[str, Any]:
    """The acceptance numbers of one run (the ``ddpp online --json`` fields).

    ``state_rms_last`` is ``sqrt(mean ||x(k)||^2)`` of the true state over the last ``last``
    seconds (the same window of the ideal-gain run for ``state_rms_ideal_last``; None for a
    run that diverged, see ``diverged_k``);
    ``rho_true_max_settled`` the largest ``rho(A + B F(k))`` (2.21) of the true linearization
    from ``settle`` seconds on; ``final_F_rel_error`` ``||F(K-1) - F0|| / ||F0||``;
    ``nonfinite`` the number of non-finite gains or inputs emitted (always 0);
    ``final`` the (2.18)-(2.19) errors of the last step.
    """
    K = run.steps
    n_last = max(1, int(round(last / h)))

    def rms(x: np.ndarray) -> float:  # sqrt(mean ||x(k)||^2) over the last n_last samples
        return float(np.sqrt(np.mean(np.sum(x[:, -n_last:] ** 2, axis=0))))

    k_settle = int(round(settle / h))
    tilt = states.index("theta_b") if "theta_b" in states else None
    return {
        "steps": K,
        "first_update_k": run.first_update_k,
        "max_tilt_deg": (float(np.rad2deg(np.max(np.abs(run.x[tilt])))) if tilt is not None
                         else None),
        "state_rms_last": rms(run.x) if run.diverged_k is None else None,
        "state_rms_ideal_last": rms(ideal.x) if ideal.diverged_k is None else None,
        "rho_true_max_settled": (float(np.max(err["rho"][k_settle:])) if K > k_settle
                                 else None),
        "final_F_rel_error": float(err["F_err"][-1] / np.linalg.norm(F0, 2)),
        "nonfinite": int(np.sum(~np.isfinite(run.F).all(axis=(1, 2)))
                         + np.sum(~np.isfinite(run.u).all(axis=0))),
        "held": dict(run.held),
        "updates": int(run.accepted.sum()),
        "diverged_k": run.diverged_k,
        "final": {"dA": float(err["dA"][-1]), "dB": float(err["dB"][-1]),
                  "dlambda": float(err["dlambda"][-1])},
        "wall_s": run.wall_s,
    }

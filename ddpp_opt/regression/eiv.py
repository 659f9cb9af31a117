"""Errors-in-variables (structured TLS) with the noise model (3.1)-(3.6).

The formulation poses a structured-EIV problem (:class:`~ddpp_opt.regression.kinds.EIVFit`);
two registered solvers solve it: ``structured`` (default), variable projection over the model
with a banded Cholesky factor in time, O(N n^3) per iteration and nothing built per window
length (:func:`~ddpp_opt.regression.eiv_structured.solve_eiv_structured`), and ``casadi``,
IPOPT over the model and the corrections together (the reference, :func:`solve_eiv_casadi`).

The measured states are ``x0(k) = x(k) + eps(k)`` (3.1) with independent noise of standard
deviation ``sigma_i`` in channel i, the inputs u are known exactly (they were computed from the
measurements, (1.2)), and the plant is exactly linear. The identity (3.3) then holds for
``X0 - E``; equivalently the true states obey ``x(k+1) = A x(k) + B u(k)`` (3.14). The
maximum-likelihood estimate is

.. math::

    \\min_{A, B, E} \\sum_k \\sum_i \\varepsilon_i(k)^2 / \\sigma_i^2 \\quad \\text{s.t.} \\quad
    (X_0 - E) P_1 = A (X_0 - E) P_2 + B U_0,

a structured total least squares problem: the correction of ``[X dU]`` in (3.5)-(3.6) is
built from E alone (``dU = 0``) instead of being an arbitrary matrix as in TLS (3.7)-(3.8).
With ``offset`` (``IdentityProblem.offset``) the plant is affine, ``x(k+1) = A x(k) + B u(k) +
c``, and c is estimated as well (``Solution.info["c"]``); with the trend (offset level 2)
``c + d k / N`` (``info["d"]``); with steps of the constant (``IdentityProblem.steps``, which
``offset="auto"`` fits when the data confirm them) ``+ sum_i s_i [k >= kb_i]`` (``info["c"]``
is then the constant at the window's end), as exactly known regressors like u.

Parametrization: ``(A, B, Z)`` with ``E = diag(sigma) Z`` (noise in units of its standard
deviation), constraints scaled to the same units. In ``(A, B)`` the constraints are the plant
equations: bilinear in ``(A, Z)``, banded in time (sample k couples ``z(k)`` and ``z(k + 1)``
only; CasADi passes the sparse exact Hessian and Jacobian to IPOPT) and with entries of order
one. ``(T, F, E)`` has the same structure, but through T, which is badly conditioned for these
plants (cond T = 2.3e3 for Table 3.1), and its constraint Jacobian is singular at ``T = 0``.
``(T, F)`` follow from the fitted model by the model-based identity ``T A - A_d T + B_d F = 0``,
``T B = B_d W`` (:func:`~ddpp_opt.backends.numpy_.model_identity`, with the input coupling W
of :mod:`ddpp_opt.identity`). For m >= 2 that gain is one of a family, with the target's
eigenvectors mapped through T. A target you give (a ``Target``, or
``realization="canonical"``) is honoured; with the library's refined realization
(``Target.free``) the gain is kept only while its closed-loop eigenvectors on the fitted
model are within :data:`ROBUST_RATIO` of ``place_poles``' conditioning, otherwise the poles
are placed on the fitted model (``Placement.T`` is then None; the message says why).

Channels with ``sigma_i = 0`` are exact: their rows of E are 0 and are eliminated. Their rows of
the state equation then cannot all stay hard constraints: with 2 of 4 channels exact the window
of Table 3.1 gives 1600 equations for 822 unknowns, consistent only because the data are exact
(IPOPT stops with ``Not_Enough_Degrees_Of_Freedom``; the Jacobian is rank-deficient on the whole
feasible set). Each exact row instead gets an equation error ``gamma w_i(k)`` with ``w`` in the
objective, ``gamma = exact_tol * min_j sigma_j`` over the noisy channels: a process noise far
below the measurement noise. As ``exact_tol -> 0`` this is the hard constraint; the estimate
moves by ``~0.3 exact_tol^2`` of its own error (Table 3.1: 2.5e-4 of dA1 at the default
``exact_tol = 0.03``). All rows are then equality constraints whose Jacobian has full row rank
(``-I`` in ``z(k + 1)``, resp. in ``w(k)``). The same error as a penalty ``||r_i||^2 / gamma^2``
in the objective is equivalent but stiffer: IPOPT needs more iterations and fails
(``Error_In_Step_Computation``) from some starts.

The fit uses the raw (unfiltered) window ``problem.raw``: the prefilter (3.11) correlates the
noise in time, which this noise model does not describe. The prefilter serves the initial
guess only (by default the LS fit of (1.1) to the prefiltered window, dA1 ~ 0.02 on Table 3.1,
from which IPOPT needs 4-5 iterations and ``structured`` 4-7; from the TLS + PF model
(dA1 ~ 2) 7-10 and 11-26; from ``A = B = 0`` IPOPT needs 6-8, while ``structured`` mostly
does not converge (a status, not a wrong answer; see :mod:`~.eiv_structured`)).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np

from ..backends.numpy_ import two_step_model
from ..errors import DimensionError, InvalidParameterError
from ..identity import IdentityProblem, recover
from ..result import Status
from ..validate import as_float, as_int, as_vector, check_choice
from . import eiv_structured as _eiv_structured  # noqa: F401  (registers its solver)
from .base import Formulation, Solution
from .eiv_structured import _terms, fit_terms, initial_terms, step_samples
from .kinds import EIVFit, Posed
from .registry import Kind, register_formulation, register_solver
from .tls import TLS

__all__ = ["EIV", "WHITE_CARRY", "WHITE_RHO", "WHITE_Z", "eiv_fit", "not_white",
           "solve_eiv_casadi", "whiteness"]


WHITE_Z = 4.0
"""The estimated noise counts as not white when a channel's lag-1 autocorrelation is beyond
this many standard errors (``1 / sqrt(N)``): about 5e-4 over 8 channels (Bonferroni) for white
noise. Measured on the 19 plants of the three batteries x 10 seeds (docs/real-plants.md,
session 8): white measurement noise 1e-3 / 3e-3 / 1e-2 above 4 in 0, 0 and 1 of 180 windows
each (max 3.9, 3.3, 7.2); with process noise 1e-3 added to measurement noise 3e-3 in 95 %,
with 3e-4 in 38 %, with 1e-4 in 9 % (median 10.0 at 1e-3). At 3 instead of 4, 2-6 % of the
white windows would leave eiv."""


WHITE_RHO = 0.1
"""A channel beyond :data:`WHITE_Z` counts as not white (:func:`not_white`) only when its
lag-1 autocorrelation itself is at least this. In the battery's windows (N <= 600) the first
condition implies it; in long windows it keeps a colouring too small to matter from counting
(``z = sqrt(N) rho`` exceeds 4 at rho = 0.03 for N = 20000)."""


WHITE_CARRY = 0.5
""":func:`whiteness` tests a channel only when its estimated noise has at least this times the
assumed standard deviation (rms): under the model it has about all of it (0.96-1.06 on the
three-mass chain), under process noise more (2.3-3.6). A channel assumed noisier than it is
(a noise level given to an exact channel; the estimate's floor) gets a small correction that
is not noise but a share of the other channels' (0.005-0.02 of its level on the linear robot
(3.31), whose channels 2 and 3 are exact), autocorrelated whatever the dynamics. Without
given levels (``noise_std=None``: the same in every channel), the level is the pooled rms of
the estimate."""


def whiteness(E: np.ndarray, noise_std: np.ndarray | None = None) -> np.ndarray:
    """The lag-1 autocorrelation of each channel of an estimated noise ``E`` (n x K, the K =
    N + 1 samples of ``Placement.info["E"]``) in standard errors: ``sqrt(K) sum_k e(k)
    e(k+1) / sum_k e(k)^2`` of the centred channel; 0 for a channel without noise and for one
    whose estimate has less than :data:`WHITE_CARRY` of its assumed level (``noise_std``, in
    the units of E; None: one common level, the pooled rms of E).

    Under eiv's model (white measurement noise, exact dynamics) the estimate is the noise less
    its projection on the model's trajectories, nearly white, so each value is about N(0, 1).
    Process noise makes the exact-dynamics fit drift away from the measured states between
    samples: the estimate then carries that drift, correlated from one sample to the next.
    """
    E = np.asarray(E, float)
    E = E - E.mean(axis=1, keepdims=True)
    den = np.sum(E * E, axis=1)
    num = np.sum(E[:, 1:] * E[:, :-1], axis=1)
    z = np.sqrt(E.shape[1]) * num / np.where(den > 0, den, 1.0)
    level = (np.full(E.shape[0], np.sqrt(np.mean(den) / E.shape[1])) if noise_std is None
             else np.asarray(noise_std, float))
    keep = (den > 0) & (den >= (WHITE_CARRY * level) ** 2 * E.shape[1])
    return np.where(keep, z, 0.0)


def not_white(white: np.ndarray, samples: int) -> np.ndarray:
    """The channels whose :func:`whiteness` ``white`` (of ``samples`` samples) says that the
    estimated noise is not white: beyond :data:`WHITE_Z` standard errors, with an
    autocorrelation of at least :data:`WHITE_RHO`."""
    a = np.abs(np.asarray(white, float))
    return (a > WHITE_Z) & (a >= WHITE_RHO * np.sqrt(samples))


ROBUST_RATIO = 2.0
"""With m >= 2 and the library's realization (``Target.free``) the model-based identity's gain
is kept only while the eigenvector condition number of its closed loop on the fitted model is
at most this many times that of ``place_poles``' gain (issue 11, item 3); else the poles are
placed on the model directly."""


def _accurate(problem: IdentityProblem, A: np.ndarray, B: np.ndarray, F: np.ndarray,
              name: str) -> tuple[np.ndarray, str]:
    """:func:`~ddpp_opt.realization.accurate_gain` for the fitted model (A, B), with the band of
    the window's LS fit (no raw window: F as given): a gain that misses the poles of its own
    noiseless model by more than the data leave uncertain is replaced by the robust one (on a
    10 x 3 plant of decoupled single-input parts the identity's gain missed them by 2e-8)."""
    from ..evidence import window_ls
    from ..realization import accurate_gain

    fit = window_ls(problem) if problem.prefilter is None else None
    if fit is None:
        return F, ""
    return accurate_gain(replace(fit, A=A, B=B), problem.target.poles, F, name)


def _cond_v(A: np.ndarray, B: np.ndarray, F: np.ndarray) -> float:
    """The eigenvector condition number of ``A + B F``."""
    return float(np.linalg.cond(np.linalg.eig(A + B @ F)[1]))


def _eiv_solver(n: int, m: int, N: int, free: tuple[bool, ...], tol: float,
                max_iter: int, offset: int = 0, steps: tuple[int, ...] = ()) -> Any:
    """IPOPT for the EIV problem in ``(A, B[, c[, d]][, s], Z, W)`` (offset level 0, 1, 2;
    ``s``: the coefficients of steps of the constant at the samples ``steps``).

    The parameter is ``(vec X0, vec U0, 1 / sigma (noisy channels), 1 / gamma)``.
    """
    from ..backends.casadi_ import casadi, ipopt_options

    ca = casadi()
    noisy = [i for i in range(n) if free[i]]
    exact = [i for i in range(n) if not free[i]]
    A, B = ca.SX.sym("A", n, n), ca.SX.sym("B", n, m)
    c = ca.SX.sym("c", n, int(offset) + len(steps))  # of the terms [1, k / N, steps]
    Z = ca.SX.sym("Z", len(noisy), N + 1)  # noise of the noisy channels / sigma
    W = ca.SX.sym("W", len(exact), N)  # equation error of the exact rows / gamma
    X0, U0 = ca.SX.sym("X0", n, N + 1), ca.SX.sym("U0", m, N)
    inv_sigma, inv_gamma = ca.SX.sym("inv_sigma", len(noisy)), ca.SX.sym("inv_gamma")
    # x(k) = x0(k) - sigma_i z_i(k) (3.1); exact channels as measured
    Xt = ca.vertcat(*[X0[i, :] - Z[noisy.index(i), :] / inv_sigma[noisy.index(i)] if free[i]
                      else X0[i, :] for i in range(n)])
    Rk = Xt[:, 1:] - ca.mtimes(A, Xt[:, :-1]) - ca.mtimes(B, U0)  # (3.14), n x N
    if offset:
        Rk = Rk - ca.mtimes(c, ca.DM(_terms(N, offset, steps)))
    g = ca.vertcat(*[Rk[i, :] * inv_sigma[noisy.index(i)] if free[i]
                     else Rk[i, :] * inv_gamma - W[exact.index(i), :] for i in range(n)])
    nlp = {"x": ca.vertcat(ca.vec(A), ca.vec(B), ca.vec(c), ca.vec(Z), ca.vec(W)),
           "p": ca.vertcat(ca.vec(X0), ca.vec(U0), inv_sigma, inv_gamma),
           "f": ca.sumsqr(Z) + ca.sumsqr(W), "g": ca.vec(g)}
    return ca.nlpsol("eiv", "ipopt", nlp, ipopt_options(tol=tol, max_iter=max_iter))


def eiv_fit(X0: np.ndarray, U0: np.ndarray, noise_std: np.ndarray, A0: np.ndarray,
            B0: np.ndarray, *, exact_tol: float = 0.03, tol: float = 1e-8,
            max_iter: int = 200, offset: bool | int = False,
            c0: np.ndarray | None = None, steps: Sequence[int] = ()) -> dict[str, Any]:
    """Fit (A, B[, c[, d]]) to a raw window by the EIV problem of this module with IPOPT.

    The IPOPT solver is built once per ``(n, m, N, noisy channels, tol, max_iter, offset,
    steps)`` and reused (:func:`ddpp_opt.backends.casadi_.get_solver`); the data enter as
    parameters.

    Parameters
    ----------
    X0 : ndarray, shape (n, N + 1)
    U0 : ndarray, shape (m, N)
    noise_std : ndarray, shape (n,)
        Standard deviation per state channel, >= 0, not all zero.
    A0, B0 : ndarray
        The initial model.
    exact_tol, tol, max_iter
        See :class:`EIV`.
    offset : bool or int
        Fit the affine model ``x(k+1) = A x(k) + B u(k) + c`` (True or 1), or with the trend
        ``c + d k / N`` (2).
    c0 : ndarray, shape (n,) or (n, offset), optional
        Initial offset ``[c [, d]]`` (default: the least-squares fit of the terms to the
        equation error of (A0, B0)).
    steps : sequence of int
        Also steps of the constant at these samples, with the constant
        (:func:`~ddpp_opt.regression.eiv_structured.eiv_vp_fit`).

    Returns
    -------
    dict
        ``A``, ``B``, ``c`` and ``d`` (zeros without them), ``s`` (the steps'
        coefficients, n x len(steps)), ``E`` (n x (N + 1) estimated noise), ``result``
        (:class:`~ddpp_opt.backends.casadi_.NLPResult`), ``setup`` (seconds to fetch or build
        the solver), ``built`` (bool).

    Raises
    ------
    InvalidParameterError
        ``steps`` outside the window
        (:func:`~ddpp_opt.regression.eiv_structured.step_samples`).
    """
    from ..backends import casadi_ as cb

    n, m = B0.shape
    N = U0.shape[1]
    level, steps = step_samples(steps, N, offset)
    free = tuple(bool(s > 0) for s in noise_std)
    sig = noise_std[list(free)]
    key = ("eiv", n, m, N, free, tol, max_iter, level, steps)
    solver, setup, built = cb.get_solver(
        key, lambda: _eiv_solver(n, m, N, free, tol, max_iter, level, steps))
    q = level + len(steps)
    nc = n * q
    C0 = initial_terms(X0, U0, A0, B0, level, c0, steps)
    p = np.concatenate([X0.ravel("F"), U0.ravel("F"), 1.0 / sig,
                        [1.0 / (exact_tol * sig.min())]])
    x0 = np.concatenate([A0.ravel("F"), B0.ravel("F"), C0.ravel("F"),
                         np.zeros(len(sig) * (N + 1) + (n - len(sig)) * N)])
    res = cb.solve_nlp(solver, x0, p)
    A = res.x[: n * n].reshape(n, n, order="F")
    B = res.x[n * n: n * n + n * m].reshape(n, m, order="F")
    C = np.zeros((n, 2))
    Cq = res.x[n * n + n * m: n * n + n * m + nc].reshape(n, q, order="F")
    C[:, :level] = Cq[:, :level]
    E = np.zeros((n, N + 1))
    z = res.x[n * n + n * m + nc: n * n + n * m + nc + len(sig) * (N + 1)]
    E[list(free)] = sig[:, None] * z.reshape(len(sig), N + 1, order="F")
    return {"A": A, "B": B, "c": C[:, 0], "d": C[:, 1], "s": Cq[:, level:], "E": E, "result": res,
            "setup": setup, "built": built}


@register_solver(Kind.STRUCTURED_EIV, "casadi")
def solve_eiv_casadi(posed: EIVFit, options: Mapping[str, Any]) -> Solution:
    """The EIV fit with CasADi + IPOPT (:func:`eiv_fit`; exact sparse Hessian, the solver
    cached per size). ``setup`` is fetching (or, once per size, building) the solver."""
    fit = eiv_fit(posed.X0, posed.U0, posed.noise_std, posed.A0, posed.B0,
                  exact_tol=posed.exact_tol, tol=posed.tol, max_iter=posed.max_iter,
                  offset=posed.offset, steps=posed.steps)
    res = fit["result"]
    info = {**res.info, "cached": not fit["built"], "E": fit["E"], **fit_terms(posed, fit)}
    return Solution(None, res.status, res.message, A=fit["A"], B=fit["B"], setup=fit["setup"],
                    solve=res.seconds, info=info)


@register_formulation
@dataclass(frozen=True)
class EIV(Formulation):
    """Errors-in-variables / structured TLS for measurement noise (3.1)-(3.6).

    Solves the maximum-likelihood problem of the module docstring on the raw window, started
    from a model fitted to the prefiltered window, and returns eta from the model-based
    identity (:func:`~ddpp_opt.backends.numpy_.model_identity`), so that
    :func:`ddpp_opt.place` recovers the fitted (A, B) by (1.19). ``Placement.info["E"]``
    holds the estimated measurement noise (n x (N + 1)), ``info["whiteness"]`` its lag-1
    autocorrelation per channel in standard errors (:func:`whiteness`) and
    ``info["not_white"]`` the channels where it says the noise model does not hold
    (:func:`not_white`; the message then says so), ``info["c"]`` the
    offset when the problem has one (``IdentityProblem.offset``; with the trend also
    ``info["d"]``). Backends: ``structured``
    (default, variable projection, :mod:`~ddpp_opt.regression.eiv_structured`) and ``casadi``
    (IPOPT); both reach the same optimum.

    Parameters
    ----------
    noise_std : sequence of float, optional
        Standard deviation of the measurement noise per state channel (length n, >= 0, not all
        zero); zeros mark exact channels. Default: the same in every channel (then the
        weighting is plain ``||E||_F^2``). Table 3.1: ``[1e-3, 0, 0, 1e-4]``.
    init : {"ls", "tls"}
        Initial model: the least-squares fit of (1.1) to the prefiltered window (default; 4-5
        iterations on Table 3.1), or TLS (3.7) on the prefiltered window recovered by (1.19)
        (Table 3.1 (d); 7-10 IPOPT iterations). Falls back to the other when it fails (e.g.
        a singular T).
    init_prefilter : int
        FIR order M (3.11) for the initial guess when ``place`` was called without
        ``prefilter`` (clipped to what the window allows).
    exact_tol : float
        ``gamma / min sigma``, in (0, 1]: the equation error allowed in the rows of exact
        channels instead of hard constraints (module docstring).
    tol : float
        IPOPT tolerance; for ``structured`` the relative length of the last Gauss-Newton step.
    max_iter : int
        Iteration limit (``Status.MAX_ITER`` beyond).
    """

    name: ClassVar[str] = "eiv"
    poses: ClassVar[Mapping[str, Kind]] = {"structured": Kind.STRUCTURED_EIV,
                                           "casadi": Kind.STRUCTURED_EIV}

    noise_std: tuple[float, ...] | None = None
    init: str = "ls"
    init_prefilter: int = 6
    exact_tol: float = 0.03
    tol: float = 1e-8
    max_iter: int = 200

    def __post_init__(self) -> None:
        if self.noise_std is not None:
            std = as_vector("noise_std", self.noise_std)
            if (std < 0).any() or not (std > 0).any():
                raise InvalidParameterError(
                    f"noise_std: expected standard deviations >= 0, not all zero, got "
                    f"{std.tolist()}")
            object.__setattr__(self, "noise_std", tuple(float(s) for s in std))
        check_choice("init", self.init, ("tls", "ls"))
        for name, value in (
                ("init_prefilter", as_int("init_prefilter", self.init_prefilter, lo=1)),
                ("exact_tol", as_float("exact_tol", self.exact_tol, lo=0.0, hi=1.0,
                                       lo_open=True)),
                ("tol", as_float("tol", self.tol, lo=0.0, lo_open=True)),
                ("max_iter", as_int("max_iter", self.max_iter, lo=1))):
            object.__setattr__(self, name, value)

    def in_units(self, scaling: Any) -> EIV:
        """``noise_std`` divided by the state scales (the measurement noise in internal
        units)."""
        if self.noise_std is None:
            return self
        std = np.asarray(self.noise_std, float)
        if std.size != scaling.x_scale.size:
            return self  # _std reports the size mismatch
        return replace(self, noise_std=tuple(std / scaling.x_scale))

    def _std(self, n: int) -> np.ndarray:
        if self.noise_std is None:
            return np.ones(n)
        if len(self.noise_std) != n:
            raise DimensionError(
                f"noise_std: expected {n} entries (one per state channel), got "
                f"{len(self.noise_std)}")
        return np.asarray(self.noise_std)

    def initial_model(self, problem: IdentityProblem, offset: int = 0
                      ) -> tuple[np.ndarray, np.ndarray] | None:
        """(A0, B0) from TLS or LS on the prefiltered window (None if both fail).

        The prefiltered problem has the problem's offset level and steps of the constant
        (centred out of the prefiltered data, :meth:`IdentityProblem.from_window`), so that
        both starts fit them (session 16: the TLS start had ignored them); the terms
        themselves are left to the solvers.
        """
        X0, U0 = problem.raw if problem.raw is not None else (None, None)
        pre = problem
        if problem.prefilter is None and X0 is not None and U0 is not None:
            n, m, N = problem.n, problem.m, U0.shape[1]
            M = min(self.init_prefilter, N - n - m + 1)
            if M > 1:
                try:
                    pre = IdentityProblem.from_window(X0, U0, problem.target, M, offset=offset,
                                                      steps=problem.steps)
                except ValueError:  # the prefiltered window fails the rank test (4.1)
                    pre = problem

        def tls() -> tuple[np.ndarray, np.ndarray] | None:
            sol = TLS().solve(pre)
            if sol.eta is None or np.linalg.cond(sol.eta[: pre.n**2].reshape(pre.n, pre.n)) > 1e12:
                return None
            _, _, A0, B0, _ = recover(sol.eta, pre.target)
            return A0, B0

        def ls() -> tuple[np.ndarray, np.ndarray] | None:
            A0, B0 = two_step_model(pre)  # on the centred data: LS with the terms
            return (A0, B0) if np.isfinite(A0).all() and np.isfinite(B0).all() else None

        first, second = (tls, ls) if self.init == "tls" else (ls, tls)
        return first() or second()

    def pose(self, problem: IdentityProblem, backend: str) -> EIVFit | Solution:
        """The EIV fit from the initial model (:meth:`initial_model`), or a Solution when
        there is none."""
        std = self._std(problem.n)
        if problem.raw is None:
            raise InvalidParameterError(
                "problem: eiv needs the raw window (build it with IdentityProblem.from_window)")
        X0, U0 = problem.raw
        offset = problem.offset
        with np.errstate(all="ignore"):
            start = self.initial_model(problem, offset)
        if start is None:
            return Solution(None, Status.SOLVER_ERROR,
                            "eiv: no initial model (TLS and LS on the prefiltered window failed)")
        return EIVFit(problem, X0, U0, std, *start, exact_tol=self.exact_tol, tol=self.tol,
                      max_iter=self.max_iter, offset=offset, steps=problem.steps)

    def finish(self, problem: IdentityProblem, posed: Posed, sol: Solution) -> Solution:
        """eta of the model-based identity of the fitted (A, B), or, when that identity is
        not exact for this target, the gain placed on the fitted model directly."""
        if not sol.status.ok or sol.A is None or sol.B is None:
            return replace(sol, A=None, B=None)
        A, B = sol.A, sol.B
        if "E" in sol.info and isinstance(posed, EIVFit):
            white = whiteness(sol.info["E"], None if self.noise_std is None else posed.noise_std)
            bad = not_white(white, sol.info["E"].shape[1])
            sol = replace(sol, info={**sol.info, "whiteness": white, "not_white": bad})
            if bad.any():
                sol = replace(sol, message=(
                    f"{sol.message}; the estimated noise is not white (lag-1 autocorrelation "
                    f"{np.max(np.abs(white[bad])):.3g} standard errors > {WHITE_Z:g}): the data "
                    "hold process or coloured noise, which this model lacks"))
        from .two_step import exact_identity_gain, place_on_model

        eta, F_id = exact_identity_gain(A, B, problem.target)
        if F_id is not None and (problem.m == 1 or not problem.target.free):
            return replace(sol, eta=eta, A=None, B=None)  # m = 1: the gain is unique
        # m >= 2 and a realization the library chose: it fixes the closed-loop eigenvectors
        # of the fitted model through T, which can be nearly singular for it (cond T 6e5 on
        # a 10-state building whose refined target came from the LS model, against 1.5 for LS
        # itself); no exact identity (e.g. controllability indices other than the generic
        # ones, scipy's 4x2 car): place the poles on the fitted model directly
        F, how = place_on_model(A, B, problem.target)
        if F_id is not None:
            c_id, c_pp = _cond_v(A, B, F_id), _cond_v(A, B, F)
            if c_id <= ROBUST_RATIO * c_pp:
                F_acc, note = _accurate(problem, A, B, F_id, "the model-based identity's gain")
                if not note:
                    return replace(sol, eta=eta, A=None, B=None)
                return replace(sol, message=f"{sol.message}; {note}", F=F_acc)
            how += (f" (the target's realization gives eigenvector condition {c_id:.3g} > "
                    f"{ROBUST_RATIO:g} x {c_pp:.3g})")
        F, note = _accurate(problem, A, B, F, "place_poles' gain")
        return replace(sol, message=f"{sol.message}; gain by {how} on the fitted model"
                       + (f"; {note}" if note else ""), F=F)


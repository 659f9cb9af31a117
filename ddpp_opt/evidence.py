"""Independent evidence for a placement: does the gain place the poles on the *plant*?

The identified model of every formulation has exactly the target poles under its own gain
((1.19): ``T (A + B F) T^-1 = A_d``), so the model cannot check itself. The evidence here is
built from the raw window with models the formulations do not use to build their answer:

* the direct least-squares fit of ``x(k+1) = A x(k) + B u(k) [+ c]`` (consistent under process
  noise, biased under measurement noise: the regressors carry the noise);
* an instrumental-variable fit of it, instruments ``z(k) = [v(k); x0(k-1); u(k-1) (; 1)]``
  (v of (1.2), recorded or reconstructed), consistent under white measurement and process
  noise alike, at a higher variance;
* when the lag-1 covariance of the IV residuals shows measurement noise (:func:`noise_variance`),
  a bias-compensated least-squares fit (:func:`fit_bc`), then the trusted model.

For a gain F the closed loop ``A + B F`` of each model is compared with the target poles
(bottleneck pairing), and a first-order band is predicted from the models' covariance and the
eigenvalue sensitivities ``d lambda_i = w_i^H [dA dB] [v_i; F v_i]`` (w, v left/right
eigenvectors, ``w_i^H v_i = 1``): ``E|d lambda_i|^2 = (w_i^H Sigma w_i) (z_i^H G^-1 z_i)``
with the residual covariance Sigma and the regressor Gram matrix G. When the two models'
closed loops differ by more than the instrumental one's band, the least-squares model is taken
to be biased and the instrumental one is used. :func:`assess` turns that into a
:class:`Verdict`. The thresholds (:data:`MISS`, :data:`VOUCH`, :data:`NOISE_Z`) were set on the
battery of ``formulations/real-plants.toml`` and checked on ``real-plants-holdout.toml``
(docs/real-plants.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .metrics import bottleneck
from .result import Verdict
from .structure import floored
from .terms import step_names
from .window_qr import WindowQR, r_factor

Offset = int | tuple[str, ...]  # an offset level 0 - 3, or the regressors' names (terms_of)

__all__ = ["ModelFit", "Verdict", "assess", "bottleneck", "fit_bc", "fit_iv", "fit_ls",
           "near_threshold", "noise_variance", "offset_test", "residual_parts", "sampled_miss",
           "terms_of", "window_ls"]

MISS = 0.05
"""A gain whose closed loop on the trusted independent model misses a target pole by more than
this (bottleneck distance, discrete-time poles) is :attr:`~ddpp_opt.result.Status.SUSPECT`."""
VOUCH = 0.1
"""... and so is one for which ``pole error + band`` (3 sigma) exceeds this: the data cannot
exclude that the gain misses a pole by 0.1 (the battery's "bad" threshold)."""
SAMPLE_FROM = 0.25
"""A gain the first-order band vouches for, with a band (3 sigma) of at least this times
:data:`VOUCH`, is checked again on models drawn from the trusted model's distribution
(:func:`sampled_miss`): near the threshold the first-order band understates the tail of the
pole error (the worst pole of n, and the curvature of the eigenvalues). Measured on the
batteries' scipy-tricky-b1 plant under process noise: a 3-sigma band of 0.086-0.099 against a
99.7 % sampled quantile of 0.14, and true errors of 0.11-0.14 (bad gains called ``optimal``)."""
SAMPLE_NEAR = 0.5
"""... and only when its pole error + band is at least this times :data:`VOUCH` (further away
the tail would have to be understated twofold). Measured on 3449 checks of seven batteries (10
seeds; ls, tls, two-step, iv, eiv-true) without it: no drawn model missed in the 1497 below
0.5 x VOUCH, the lowest finding over 1 % was at 0.66 x. A check costs 400 eigenvalue problems
(30-45 ms at n = 20)."""
SAMPLE_DRAWS = 400
"""Models drawn by :func:`sampled_miss` (fixed seed: the verdict is deterministic)."""
SAMPLE_Q = 0.99
"""... of which at least this share must have the gain within :data:`VOUCH` of every pole (the
99 % quantile of the drawn pole errors within it)."""
BIAS_Z = 3.0
"""The LS and IV closed loops differing by more than this many IV sigmas mark the LS model as
biased (measurement noise)."""


@dataclass(frozen=True)
class ModelFit:
    """A model ``x(k+1) = A x(k) + B u(k) + c`` fitted to a window, with its covariance.

    Attributes
    ----------
    A, B : ndarray
    c : ndarray, shape (n,)
        Zero without offset.
    d, e : ndarray or None
        The coefficients of the trend ``k / N`` and its curvature ``(k / N)^2`` when the fit
        has them (:func:`terms_of`), else None.
    s : dict or None
        The coefficients of the steps of the constant, ``[k >= kb_i]``, by name (``"s1"``,
        ...), when the fit has them.
    sigma : ndarray, shape (n, n)
        Residual covariance.
    ginv : ndarray, shape (q, q), q = n + m (+1 (+1))
        Inverse (effective) regressor Gram matrix: ``cov(row_i [A B c], row_j) = sigma_ij ginv``.
    method : str
        ``"ls"``, ``"iv"`` or ``"bc"`` (bias-compensated).
    R : ndarray or None
        The R factor of ``[Phi^T Y^T]`` of a least-squares fit (regressors first), reused by
        :func:`fit_iv` and :func:`fit_bc`.
    overid, overid_dof : ndarray or None, int
        Of an instrumental-variable fit: per state channel the Sargan statistic
        ``(N - 1) ||P_Z e_j||^2 / ||e_j||^2`` of its residual e_j, chi-square with
        ``overid_dof`` (instruments minus regressors) degrees of freedom when the instruments
        are valid (:mod:`ddpp_opt.structure`).
    """

    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    sigma: np.ndarray
    ginv: np.ndarray
    method: str
    R: np.ndarray | None = field(default=None, repr=False, compare=False)
    overid: np.ndarray | None = field(default=None, repr=False, compare=False)
    overid_dof: int = field(default=0, repr=False, compare=False)
    d: np.ndarray | None = field(default=None, repr=False, compare=False)
    e: np.ndarray | None = field(default=None, repr=False, compare=False)
    s: dict[str, np.ndarray] | None = field(default=None, repr=False, compare=False)


def _model(theta: np.ndarray, m: int, terms: tuple[str, ...], *args: Any, **kw: Any
           ) -> ModelFit:
    """The ModelFit of ``theta = [A B terms]`` (further arguments: ModelFit's)."""
    n = theta.shape[0]
    coef = {t: theta[:, n + m + i] for i, t in enumerate(terms)}
    return ModelFit(theta[:, :n], theta[:, n:n + m], coef.get("1", np.zeros(n)), *args,
                    **{**kw, "d": coef.get("t"), "e": coef.get("t2"),
                       "s": {t: b for t, b in coef.items() if t[0] == "s"} or None})


def _triangular_fit(R: np.ndarray, q: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """From the R factor of ``[Phi^T Y^T]`` (``q`` regressors first): ``theta`` with
    ``Y ~ theta Phi``, the residual Gram ``E E^T`` and ``R11^-1``."""
    from scipy.linalg import lapack

    R11 = R[:q, :q]
    Ri, info = lapack.dtrtri(R11)
    if info != 0:
        raise np.linalg.LinAlgError("singular regressors")
    # (dtrtri leaves the lower part as given: zeros, every R here comes from r_factor)
    theta = (Ri @ R[:q, q:]).T
    Re = R[q:, q:]
    return theta, Re.T @ Re, Ri


def fit_ls(X0: np.ndarray, U0: np.ndarray, offset: Offset = False,
           wqr: WindowQR | None = None) -> ModelFit:
    """Least-squares fit of ``[A B (c)]`` to the raw window (n x (N+1), m x N).

    ``offset``: 0 / False, 1 / True (the constant c), 2 (c and a trend ``d k / N``, for a
    window that drifts: :mod:`ddpp_opt.structure`), 3 (and ``e (k / N)^2``); so for every fit.

    From the R factor of ``[Phi^T Y^T]`` (:meth:`WindowQR.r`; ``wqr``: the window's factor if
    the caller has it): ``theta = R11^-1 R12``, the residual Gram ``E E^T = R22^T R22`` and
    ``cov = sigma (R11^T R11)^-1``.
    """
    n, m = X0.shape[0], U0.shape[0]
    wqr = WindowQR(X0, U0) if wqr is None else wqr
    terms = terms_of(offset)
    q = n + m + len(terms)
    R = wqr.r("x", "u", *terms, "y")
    theta, EE, Rinv = _triangular_fit(R, q)
    dof = max(U0.shape[1] - q, 1)
    return _model(theta, m, terms, EE / dof, Rinv @ Rinv.T, "ls", R)


def window_ls(problem: Any) -> ModelFit | None:
    """:func:`fit_ls` of an :class:`~ddpp_opt.identity.IdentityProblem`'s raw (unfiltered)
    window, with its offset and shared window factor, computed once per window (shared with
    the problem's copies): the verdict's LS model, the refined realization's first estimate and
    the weight of its eigenstructure. None without a raw window or for singular regressors."""
    if problem.raw is None:
        return None
    X0, U0 = problem.raw

    def fit() -> ModelFit | None:
        wqr, steps = problem.window_qr(), tuple(getattr(problem, "steps", ()))
        if steps and (wqr is None or wqr.step_at != steps):  # a factor with the step columns
            wqr = WindowQR(X0, U0, problem.V0)
            for kb in steps:
                wqr = wqr.with_step(X0, U0, problem.V0, kb)
        try:
            with np.errstate(all="ignore"):
                return fit_ls(X0, U0, problem_terms(problem), wqr)
        except np.linalg.LinAlgError:
            return None

    return problem._shared("raw_ls", problem.raw, fit)  # type: ignore[no-any-return]


def rounding_floor(xmax: np.ndarray) -> np.ndarray:
    """Per channel, the variance of rounding ``(1e3 eps max_k |x_i(k)|)^2`` (noiseless data)."""
    return (1e3 * np.finfo(float).eps * np.where(xmax > 0, xmax, 1.0)) ** 2


def terms_of(offset: Offset) -> tuple[str, ...]:
    """The deterministic regressors (WindowQR columns) of an offset level (:func:`fit_ls`), or
    the names themselves (a tuple: e.g. the steps ``"s1"``, ``"s2"`` of
    ``structure.offset_step``)."""
    return offset if isinstance(offset, tuple) else ("1", "t", "t2")[: int(offset)]


def problem_terms(problem: Any) -> Offset:
    """The model terms of an :class:`~ddpp_opt.identity.IdentityProblem`: its offset level, or
    with ``problem.steps`` the level's terms and the steps' (:func:`~ddpp_opt.terms.step_names`)."""
    steps = getattr(problem, "steps", ())
    if not steps:
        return int(problem.offset)
    return (*terms_of(problem.offset), *step_names(len(steps)))


def residual_parts(fit: ModelFit, offset: Offset) -> list[tuple[str, np.ndarray]]:
    """The residual ``y - A x - B u - terms`` of a fit as :meth:`WindowQR.stack` parts (a term
    whose coefficient the fit lacks is left out)."""
    coef = {"1": fit.c, "t": fit.d, "t2": fit.e, **(fit.s or {})}
    return [("y", np.eye(fit.A.shape[0])), ("x", -fit.A.T), ("u", -fit.B.T)] + [
        (t, -b[None]) for t in terms_of(offset) if (b := coef.get(t)) is not None]


def fit_iv(X0: np.ndarray, U0: np.ndarray, V0: np.ndarray | None,
           offset: Offset = False, ls: ModelFit | None = None,
           wqr: WindowQR | None = None, extra: tuple[str, ...] = ()) -> ModelFit | None:
    """Two-stage least-squares fit with ``z(k) = [v(k); x0(k-1); u(k-1) (; 1 (; k / N))]``, k >= 1
    (and the ``extra`` columns of ``wqr``, e.g. ``"v3"``, as further instruments).

    ``V0 = None`` reconstructs v as the residual of ``u = F0 x0 (+ u0) + v`` with F0 fitted by
    least squares (as :func:`ddpp_opt.regression.iv.excitation`); without the offset F0 comes
    from the R factor of ``ls`` (:func:`fit_ls` of the same window) when given. ``wqr``: the
    window's :class:`WindowQR` (with the excitation's columns when V0 is given). None when
    the instruments do not determine the model (too few samples, rank deficient).
    """
    n, m = X0.shape[0], U0.shape[0]
    N = U0.shape[1]
    if wqr is None or (V0 is not None and not wqr.has_v):
        wqr = WindowQR(X0, U0, V0)
    one = terms_of(offset)
    if V0 is None:
        if ls is not None and ls.R is not None and not one:
            # [x u] leads the R factor of the LS fit: R_xx^-1 R_xu is u regressed on x
            F0 = _triangular_fit(ls.R[: n + m, : n + m], n)[0]
        else:
            F0 = _triangular_fit(wqr.r("x", *one, "u"), n + len(one))[0]
        parts = [("u", np.eye(m)), ("x", -F0[:, :n].T)] + [
            (t, -F0[:, n + i: n + i + 1].T) for i, t in enumerate(one)]
        Cv = wqr.stack(*parts)  # v = u - F0 [x (; 1)]
    else:
        Cv = wqr.stack(("v", np.eye(m)))
    zs = ("xl", "ul", *one, *extra)
    r, q = m + int(wqr.cols(*zs).size), n + m + len(one)
    if N - 1 <= r + 1:
        return None
    # the QR of [Z^T Phi^T Y^T] = Q_a R_a (rows k >= 1): with Z^T = Q_z R_z,
    # Q_z^T Phi^T = R_a[:r, r:r+q] and Q_z^T Y^T = R_a[:r, r+q:], so the projected regressors
    # Phi Q_z Q_z^T have the R factor of R_a[:r, r:r+q] (two-stage least squares without Q);
    # rows of instruments that depend on the previous ones (e.g. v^3 = v for a binary v) only
    # carry rounding directions and are dropped
    Ra = wqr.r_of(Cv, *zs, "x", "u", *one, "y")
    keep = np.abs(np.diag(Ra)[:r]) > 1e-10 * np.linalg.norm(Ra[:, :r], axis=0)
    if int(keep.sum()) < q:
        return None
    # the second stage from the R factor of [P Y~] (P = the kept R_a[:r, r:r+q]): no Q formed
    R2 = r_factor(Ra[:r][keep, r:])
    # against the regressors' own norms: unit-free, and a weak instrument is caught
    if not (np.abs(np.diag(R2)[:q]) > 1e-10 * np.linalg.norm(Ra[:, r: r + q], axis=0)).all():
        return None
    theta, _, Rinv = _triangular_fit(R2, q)
    # E^T = Y^T - Phi^T theta^T = Q_a R_a[:, r:] [-theta^T; I]
    K = Ra[:, r:] @ np.vstack([-theta.T, np.eye(n)])
    E2 = K.T @ K
    dof = max(N - 1 - q, 1)
    # Sargan: the instruments span the kept first r columns of Q_a, so
    # ||P_Z e_j|| = ||K[:r][keep, j]||; a residual at the rounding level of the channel is not
    # tested (noiseless data)
    overid = (N - 1) * np.sum(K[:r][keep] ** 2, axis=0) / (np.diag(E2) + (N - 1)
                                                          * rounding_floor(wqr.xmax))
    return _model(theta, m, one, E2 / dof, Rinv @ Rinv.T, "iv", overid=overid,
                  overid_dof=int(keep.sum()) - q)


NOISE_Z = 4.0
"""A channel whose lag-1 measurement-noise estimate (:func:`noise_variance`) is above this many
standard errors carries measurement noise (3 gave false detections under process noise on the
battery of formulations/real-plants.toml: 2 of 55 (plant, condition) cells)."""


MIN_NOISE_SAMPLES = 10
"""The measurement-noise estimate is used only with ``N >= MIN_NOISE_SAMPLES q`` samples for the
q parameters per row (the 15-sample batch reactor of the hold-out battery: eiv with a noise level
estimated from 15 samples was 1.3-1.7x worse than two-step)."""


def noise_variance(X0: np.ndarray, U0: np.ndarray, iv: ModelFit | None,
                   offset: Offset, wqr: WindowQR | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Per-channel measurement-noise variance and its significance from a raw window.

    With a consistent model (the instrumental one) the one-step residual is
    ``r(k) = w(k) + eps(k+1) - A eps(k)`` for process noise w and measurement noise eps, so its
    lag-1 covariance is ``C1 = E[r(k+1) r(k)^T] = -A Sigma_eps`` whatever w is. With
    ``Sigma_eps = diag(s)`` each column gives ``s_j = -a_j^T c_j / ||a_j||^2``, with standard
    error ``sqrt(sum_i a_ij^2 C0_ii C0_jj / N) / ||a_j||^2``.

    Returns ``(s, z, se)``: the estimates (variances, clipped at 0), ``z_j = s_j / se_j`` (0
    for an estimate at the rounding level ``(1e3 eps max_k |x_j(k)|)^2`` of the channel:
    noiseless data) and the standard errors; None without a model. ``wqr``: the window's
    :class:`WindowQR` (built if not given), from which ``C0`` and ``C1`` are small products
    (both residuals at a row k >= 1 of its regression matrix D are combinations of D's
    columns: ``r(k) = D M1``, ``r(k-1) = D M0``).
    """
    if iv is None:
        return None
    N = U0.shape[1]
    wqr = WindowQR(X0, U0) if wqr is None else wqr
    parts = residual_parts(iv, offset)
    eye, c = parts[0][1], parts[3:]
    # at k - 1: d (k - 1) / N = d t - d / N, e (k - 1)^2 / N^2 = e (t2 - 2 t / N + 1 / N^2), and
    # a step [k - 1 >= kb] is the column "s<i>l"
    cl = [(t + "l" if t[0] == "s" else t, b) for t, b in c] + (
        [("1", iv.d[None] / N)] if iv.d is not None else []) + (
        [("t", 2 * iv.e[None] / N), ("1", -iv.e[None] / N**2)] if iv.e is not None else [])
    M1 = wqr.stack(*parts)
    M0 = wqr.stack(("x", eye), ("xl", -iv.A.T), ("ul", -iv.B.T), *cl)
    E1, E0 = wqr.R @ M1, wqr.R @ M0
    e0 = wqr.row0 @ M1  # r(0): the first sample, outside D
    c0 = (np.sum(E1 * E1, axis=0) + e0 * e0) / N
    C1 = E1.T @ E0 / (N - 1)
    a2 = np.sum(iv.A**2, axis=0)
    a2 = np.where(a2 > 0, a2, np.inf)
    s = -np.einsum("ij,ij->j", iv.A, C1) / a2
    se = np.sqrt(np.einsum("ij,i,j->j", iv.A**2, c0, c0) / N) / a2
    z = np.where(se > 0, s / np.where(se > 0, se, 1.0), 0.0)
    # rounding, not noise: a variance at the rounding level of the channel is not significant
    # (noiseless data gave z up to 20 for std 1e-15 on states of size 15)
    z = np.where(s > rounding_floor(wqr.xmax), z, 0.0)
    return np.maximum(s, 0.0), z, se


def fit_bc(X0: np.ndarray, U0: np.ndarray, V0: np.ndarray | None, s: np.ndarray,
           offset: Offset = False, ls: ModelFit | None = None,
           wqr: WindowQR | None = None) -> ModelFit | None:
    """Bias-compensated least squares for measurement noise of variances ``s`` on the states.

    With ``x0 = x + eps`` and ``u = F0 x0 + v`` (feedback from the measured state), the normal
    equations of the least-squares fit carry ``E[eps(k) phi(k)^T] = [S, S F0^T, 0]``
    (``S = diag(s)``), so ``Theta = Y Phi^T (Phi Phi^T - N M)^-1`` with
    ``M = [[S, S F0^T, 0], 0, 0]`` is consistent. F0 is fitted from the window (exactly, from
    ``u - v``, when v is recorded). The covariance is the sandwich ``Gc^-1 G Gc^-T``. None when
    the corrected Gram matrix is not positive definite (the noise estimate is too large). Every
    product comes from the R factor of ``[Phi^T Y^T]`` (``ls.R``, :func:`fit_ls` of this
    window, if the caller has it) and the window's factor ``wqr``: no pass over the data.
    """
    n, m, N = X0.shape[0], U0.shape[0], U0.shape[1]
    if wqr is None or (V0 is not None and not wqr.has_v):
        wqr = WindowQR(X0, U0, V0)
    one = terms_of(offset)
    R = ls.R if ls is not None and ls.R is not None else fit_ls(X0, U0, offset, wqr).R
    assert R is not None  # fit_ls keeps its factor
    q = n + m + len(one)
    if V0 is None and not one:  # [x u] leads R (as in fit_iv)
        F0 = _triangular_fit(R[: n + m, : n + m], n)[0]
    else:
        Rf = wqr.r("x", *one, "u") if V0 is None else wqr.r_of(  # u - v on [x (1)]
            "x", *one, wqr.stack(("u", np.eye(m)), ("v", -np.eye(m))))
        F0 = _triangular_fit(Rf, n + len(one))[0][:, :n]
    M = np.zeros((q, q))
    M[:n, :n] = np.diag(s)
    M[:n, n:n + m] = np.diag(s) @ F0.T
    R11, R12 = R[:q, :q], R[:q, q:]
    G = R11.T @ R11  # Phi Phi^T
    Gc = G - N * M
    w = np.linalg.eigvalsh(np.stack([(Gc + Gc.T) / 2, G]))  # ||G||_2 = lambda_max (G >= 0)
    if w[0, 0] <= 1e-8 * w[1, -1]:
        return None
    Gi = np.linalg.inv(Gc)
    theta = (R12.T @ R11) @ Gi  # Y Phi^T Gc^-1
    K = np.vstack([R12 - R11 @ theta.T, R[q:, q:]])  # E^T = Q K
    return _model(theta, m, one, K.T @ K / max(N - q, 1), Gi @ G @ Gi.T, "bc")


def offset_test(X0: np.ndarray, U0: np.ndarray, level: float = 1e-3,
                wqr: WindowQR | None = None) -> tuple[bool, float]:
    """Is the constant c of ``x(k+1) = A x + B u + c`` significant in this window?

    The Wald statistic ``c^T Sigma^-1 c / ginv_cc`` of the least-squares fit with a constant is
    chi-square with n degrees of freedom when c = 0 (white residuals); the test rejects at
    ``level`` (Wilson-Hilferty quantile). Windows shorter than 5 samples per parameter
    (``N < 5 (n + m + 1)``) are not tested (no offset: the statistic is unreliable there). A
    noiseless window (Sigma at rounding level) has an offset when c is above the rounding level
    of the data. Returns ``(offset, statistic)``.
    """
    n, m = X0.shape[0], U0.shape[0]
    if U0.shape[1] < 5 * (n + m + 1):
        return False, float("nan")  # too few samples to tell a constant from the model
    with np.errstate(all="ignore"):
        try:
            wqr = WindowQR(X0, U0) if wqr is None else wqr
            fit = fit_ls(X0, U0, offset=True, wqr=wqr)
            S = floored(fit.sigma, wqr.xmax)  # unit-free: a rank-1 Sigma
            stat = float(fit.c @ np.linalg.solve(S, fit.c) / fit.ginv[-1, -1])
        except np.linalg.LinAlgError:
            return False, float("nan")
    if not np.isfinite(stat):
        return False, stat
    # chi2 quantile by Wilson-Hilferty: n (1 - 2/(9n) + z sqrt(2/(9n)))^3
    z = {1e-2: 2.326, 1e-3: 3.090, 1e-4: 3.719}.get(level, 3.090)
    q = n * (1 - 2 / (9 * n) + z * np.sqrt(2 / (9 * n))) ** 3
    return bool(stat > q), stat


def closed_loop(fit: ModelFit, F: np.ndarray, poles: np.ndarray, eig: Any = None
                ) -> tuple[float, float, float, np.ndarray]:
    """``(pole error, 1-sigma band, spectral radius, eigenvalues)`` of ``A + B F`` of a fit
    (``eig``: ``np.linalg.eig`` of that matrix, if the caller has it).

    The band is the largest predicted standard deviation of an eigenvalue (first order, see the
    module docstring); inf for a defective closed loop.
    """
    n, m = fit.B.shape
    lam, V = np.linalg.eig(fit.A + fit.B @ F) if eig is None else eig
    err = bottleneck(lam, poles)
    try:
        Wh = np.linalg.inv(V)  # rows: left eigenvectors with w_i^H v_i = 1
    except np.linalg.LinAlgError:
        return err, np.inf, float(np.max(np.abs(lam))), lam
    Zs = np.vstack([V, F @ V, np.zeros((fit.ginv.shape[0] - n - m, n))])
    sw = np.sum((Wh @ fit.sigma) * Wh.conj(), axis=1).real  # w_i^H Sigma w_i
    gz = np.sum(Zs.conj() * (fit.ginv @ Zs), axis=0).real  # z_i^H G^-1 z_i
    band = float(np.sqrt(np.max(np.maximum(sw, 0) * np.maximum(gz, 0))))
    return err, band if np.isfinite(band) else np.inf, float(np.max(np.abs(lam))), lam


def sampled_miss(fit: ModelFit, F: np.ndarray, poles: np.ndarray, tol: float,
                 draws: int = SAMPLE_DRAWS) -> float:
    """The fraction of ``draws`` models drawn from the fit's distribution on which the gain
    misses a target pole by more than ``tol``: ``[A B] = theta + L_s Z L_g^T`` (``L_s L_s^T =
    sigma``, ``L_g L_g^T`` the ``[A B]`` block of ``ginv``, Z standard normal, seed 0), a check
    of the first-order band that keeps the nonlinearity of the eigenvalues and the maximum over
    the poles.

    The miss of a draw is decided exactly: its bottleneck distance exceeds ``tol`` when the
    largest row / column minimum of the distance matrix does (a lower bound), equals that bound
    when every eigenvalue's nearest pole is a different one, and otherwise exceeds ``tol`` when
    no perfect matching uses only distances within ``tol`` (one assignment problem).
    """
    from scipy.optimize import linear_sum_assignment

    n, m = fit.B.shape
    q = n + m

    def root(S: np.ndarray) -> np.ndarray:
        w, V = np.linalg.eigh((S + S.T) / 2)
        return V * np.sqrt(np.maximum(w, 0.0))

    Z = np.random.default_rng(0).standard_normal((draws, n, q))
    dT = root(fit.sigma) @ Z @ root(fit.ginv[:q, :q]).T
    lam = np.linalg.eigvals(fit.A + dT[:, :, :n] + (fit.B + dT[:, :, n:]) @ F)
    D = np.abs(np.asarray(poles, complex)[None, :, None] - lam[:, None, :])  # pole x eig
    low = np.maximum(D.min(axis=2).max(axis=1), D.min(axis=1).max(axis=1))
    miss = low > tol
    nearest = np.sort(D.argmin(axis=1), axis=1)  # the nearest pole of each eigenvalue
    unclear = ~miss & (nearest != np.arange(n)).any(axis=1)
    for i in np.flatnonzero(unclear):
        r, c = linear_sum_assignment(D[i] > tol)
        miss[i] = bool((D[i][r, c] > tol).any())
    return float(np.mean(miss))


MIN_DOF = 5
"""The independent LS model needs at least ``max(q, MIN_DOF)`` residual degrees of freedom
(``N >= q + max(q, MIN_DOF)`` for q = n + m (+1) parameters per row) for its covariance to mean
anything."""


Models = tuple[ModelFit, "ModelFit | None", "ModelFit | None"]


def evidence_models(X0: np.ndarray, U0: np.ndarray, V0: np.ndarray | None,
                    offset: Offset, ls: ModelFit | None = None,
                    wqr: WindowQR | None = None) -> Models | None:
    """The independent models of the module docstring for a raw window: ``(ls, iv, bc)``, the
    last the bias-compensated LS model (:func:`fit_bc`) when :func:`noise_variance` finds
    measurement noise (else None); None when the window is too short (see :data:`MIN_DOF`).
    ``ls``: :func:`fit_ls` of this window if the caller has it already, ``wqr`` its
    :class:`WindowQR`."""
    q = X0.shape[0] + U0.shape[0] + len(terms_of(offset))
    if U0.shape[1] < q + max(q, MIN_DOF):
        return None
    with np.errstate(all="ignore"):
        try:
            if wqr is None or (V0 is not None and not wqr.has_v):
                wqr = WindowQR(X0, U0, V0)
            ls = fit_ls(X0, U0, offset, wqr) if ls is None else ls
            iv = fit_iv(X0, U0, V0, offset, ls, wqr)
            est = noise_variance(X0, U0, iv, offset, wqr)
            bc = None
            if (est is not None and (est[1] > NOISE_Z).any()
                    and U0.shape[1] >= MIN_NOISE_SAMPLES * q):
                bc = fit_bc(X0, U0, V0, np.where(est[1] > NOISE_Z, est[0], 0.0), offset,
                            ls, wqr)
            return ls, iv, bc
        except np.linalg.LinAlgError:
            return None


def assess(F: np.ndarray, poles: np.ndarray, models: Models | None, *, miss: float = MISS,
           vouch: float = VOUCH, ls_is_own: bool = False) -> Verdict:
    """Judge the gain F (internal units) against the target poles with independent models.

    Parameters
    ----------
    F : ndarray, shape (m, n)
    poles : ndarray
        The prescribed poles.
    models : tuple or None
        ``(ls, iv, bc)`` from :func:`evidence_models` (``iv``, ``bc`` may be None); None
        (window too short) gives a suspect verdict: nothing can vouch for the gain. With
        measurement noise found (``bc`` given) the bias-compensated model is the trusted one;
        otherwise the LS model, unless its closed loop differs from the IV one by more than
        :data:`BIAS_Z` bands.
    miss, vouch : float
        Thresholds :data:`MISS` and :data:`VOUCH`.
    ls_is_own : bool
        The gain was computed from the least-squares model itself (``two-step``): that model
        is no independent evidence, so only the IV model is used.
    """
    if models is None:
        return Verdict(True, "the data cannot vouch for the gain: the window is too short for "
                       "an independent check (N >= q + max(q, 5) samples for the q parameters "
                       "per row of x(k+1) = A x + B u (+ c))", np.nan, np.inf, "none", False,
                       np.nan)
    ls, iv, bc = models
    if bc is not None:
        e, b, r, _ = closed_loop(bc, F, poles)
        if np.isfinite(b):
            return _resampled(_judge(e, 3.0 * b, r, poles, "bc", True, miss, vouch), bc, F,
                              poles, vouch)
    if ls_is_own and iv is None:
        return Verdict(True, "the data cannot vouch for the gain: it comes from the "
                       "least-squares model itself and no instrumental model could be fitted",
                       np.nan, np.inf, "none", False, np.nan)
    e_ls, b_ls, r_ls, lam_ls = closed_loop(ls, F, poles)
    use, err, band, radius, biased = "ls", e_ls, b_ls, r_ls, False
    if iv is not None:
        gap = bottleneck(lam_ls, np.linalg.eigvals(iv.A + iv.B @ F))
        if ls_is_own or (gap > BIAS_Z * b_ls and gap > 1e-8):  # else unbiased whatever b_iv
            e_iv, b_iv, r_iv, _ = closed_loop(iv, F, poles)
            biased = bool(np.isfinite(b_iv) and gap > BIAS_Z * max(b_iv, b_ls) and gap > 1e-8)
            if biased or ls_is_own:
                use, err, band, radius = "iv", e_iv, b_iv, r_iv
    return _resampled(_judge(err, 3.0 * band, radius, poles, use, biased, miss, vouch),
                      iv if use == "iv" else ls, F, poles, vouch)


def _resampled(v: Verdict, fit: ModelFit | None, F: np.ndarray, poles: np.ndarray,
               vouch: float) -> Verdict:
    """A vouched verdict near the threshold checked by :func:`sampled_miss`."""
    if v.suspect or fit is None or not near_threshold(v, vouch):
        return v
    try:
        with np.errstate(all="ignore"):
            share = sampled_miss(fit, F, poles, vouch)
    except np.linalg.LinAlgError:
        return v
    if share <= 1.0 - SAMPLE_Q:
        return v
    where = WHERE[v.model] + (" (the LS one is biased)" if v.biased and v.model == "iv" else "")
    return Verdict(True, f"the data cannot vouch for the gain: on {share:.0%} of {SAMPLE_DRAWS} "
                   f"models drawn from the uncertainty of the independent {where} it misses a "
                   f"target pole by more than {vouch:g} (allowed: {1.0 - SAMPLE_Q:.0%}; the "
                   f"first-order band +-{v.band:.2g} understates the tail)", v.pole_error,
                   v.band, v.model, v.biased, v.radius)


def near_threshold(v: Verdict, vouch: float = VOUCH) -> bool:
    """The verdict's band and pole error are near enough the threshold for the sampled check
    (:data:`SAMPLE_FROM`, :data:`SAMPLE_NEAR`)."""
    return bool(v.band >= SAMPLE_FROM * vouch and v.pole_error + v.band >= SAMPLE_NEAR * vouch)


WHERE = {"ls": "least-squares model of the raw window",
         "iv": "instrumental-variable model of the raw window",
         "bc": "bias-compensated least-squares model of the raw window (measurement noise found)"}


def _judge(err: float, band: float, radius: float, poles: np.ndarray, use: str, biased: bool,
           miss: float, vouch: float) -> Verdict:
    where = WHERE[use] + (" (the LS one is biased)" if biased and use == "iv" else "")
    stable, rest = bool(np.all(np.abs(poles) < 1)), (err, band, use, biased, radius)
    if stable and radius >= 1.0:
        return Verdict(True, f"the gain destabilizes the independent {where}: spectral radius "
                       f"{radius:.3g}", *rest)
    if err > miss:
        return Verdict(True, f"on the independent {where} the gain misses a target pole by "
                       f"{err:.3g} (> {miss:g}; band +-{band:.2g})", *rest)
    if not err + band <= vouch:
        return Verdict(True, f"the data cannot vouch for the gain: on the independent {where} "
                       f"its pole error is {err:.2g} +-{band:.2g}, which does not exclude a miss "
                       f"of {vouch:g}", *rest)
    return Verdict(False, f"checked on the independent {where}: pole error {err:.2g} "
                   f"+-{band:.2g}", *rest)

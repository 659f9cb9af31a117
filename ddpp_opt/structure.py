"""Does a window fit the model structure ``x(k+1) = A x(k) + B u(k) (+ c)`` at all?

Every model the verdict uses (:mod:`ddpp_opt.evidence`: least squares, instrumental variables,
bias-compensated least squares) and every formulation has that structure, so a defect they all
share lies outside the verdict's band, which is a variance band. Two such defects give bad gains
that every model vouches for (the adversarial battery ``formulations/real-plants-hunt.toml``,
docs/real-plants.md): an input applied a fraction of a sample late (a computation delay:
``x(k+1) = A x + B1 u(k) + B2 u(k-1)``; at 2 % of h, 132 of 390 ls gains were bad and
``optimal``) and an actuator that saturates while the log holds the commanded input. Two tests,
each at :data:`LEVEL` over the n state channels (Bonferroni), look for them:

* **Sargan's overidentification test** of the instrumental-variable model
  (:func:`ddpp_opt.evidence.fit_iv`, :attr:`~ddpp_opt.evidence.ModelFit.overid`): its r = n + 2m
  (+1) instruments ``v(k), x(k-1), u(k-1) (, 1)`` for q = n + m (+1) regressors leave m
  restrictions that hold, for white measurement and process noise alike, only if the residual
  is uncorrelated with every instrument. A missing ``B2 u(k-1)`` term is correlated with
  ``u(k-1)``.
* **The same test with the cubes** ``(v(k) / rms v)^3`` of the recorded excitation as m more
  instruments (when v is recorded): a clipped input ``sat(u) = u - a u^3 + ...`` leaves a
  residual correlated with them. (A first version tested ``u^3`` as extra LS regressors, a
  RESET test; under measurement noise and a non-Gaussian excitation the LS residual really
  is correlated with ``u^3``, and that test rejected good windows more often the longer they
  were: 8 of 8 at N = 20000 with a binary v. The excitation's cubes are exogenous.)

A window shorter than :data:`MIN_SAMPLES` samples per instrument is not tested.

A third test, :func:`drift`, asks whether the window drifts: **the Wald test of a trend**
``d k / N`` added to the least-squares model with a constant. A sensor bias that drifts (a
gyro, a thermocouple warming up: ``y = x + b0 + r k``) gives ``y(k+1) = A y + B u + c + d k / N``
exactly, with ``d = (I - A) r N``, which no constant c accounts for. On the sensor battery
(``formulations/real-plants-sensors.toml``, docs/real-plants.md "Session 12") a drift of 0.3 of
the rms over the window left ls / tls / two-step gains that missed a true pole by 0.10-0.14
and were ``optimal``. A failed drift test is not a verdict on the gain: the verdict then judges
it on models with the trend (``offset=2`` in :mod:`ddpp_opt.evidence`), which are consistent
for such a drift, and runs the two tests above on them. Under measurement noise the residual
is MA(1), whose long-run variance (what the smooth regressor sees) is below its variance, so
the test is conservative there when the noise is white (tests/test_structure.py). Slowly
coloured measurement noise (a sensor's own filter) looks like a drift to it: on the sensor
battery it fires in 195 of 480 windows with AR(1) noise of pole 0.9. Judging the gain on
models with a trend there changed no status on that battery; the message names the
possibility. With ``offset="auto"`` (the default of :func:`ddpp_opt.place`) a drifting window
gets the trend in the formulation too (:func:`auto_offset`; ``offset="trend"`` asks for it).
When a trend is in play, :func:`curvature` tests a term ``e (k / N)^2`` (a bias that settles
exponentially leaves it after the linear trend); if it fires the verdict's models get it too.
Last, :func:`offset_step` looks for a step of the constant mid-window (a load that changes, a
sensor that jumps), on top of the constant and the trend, and again on top of each one found
(:func:`steps_in`, at most :data:`MAX_STEPS`); the verdict's models, and ``method="auto"``'s
noise estimate, get the steps found, and with ``offset="auto"`` the formulations fit them
(``IdentityProblem.steps``: centred out with the constant; session 15).
"""

from __future__ import annotations

import contextlib
from typing import Any

import numpy as np

__all__ = ["LEVEL", "MAX_STEPS", "MIN_SAMPLES", "auto_offset", "curvature", "drift",
           "iv_confirmed", "misfit", "offset_step", "steps_in"]

LEVEL = 1e-3
"""Significance level of each test over the n state channels (Bonferroni: ``LEVEL / n`` per
channel). Measured on the three batteries' windows (30 seeds, every condition but the
noiseless ones): see docs/real-plants.md, session 7."""

MIN_SAMPLES = 5
"""The tests need at least this many samples per instrument (``N - 1 >= 5 (n + 3m (+1))``)."""


def misfit(X0: np.ndarray, U0: np.ndarray, V0: np.ndarray | None, iv: Any,
           offset: int | tuple[str, ...], wqr: Any, level: float = LEVEL) -> str | None:
    """Why the window does not fit ``x(k+1) = A x + B u (+ c)`` (module docstring), or None.

    Parameters
    ----------
    X0 : ndarray, shape (n, N + 1)
    U0 : ndarray, shape (m, N)
    V0 : ndarray or None, shape (m, N)
        The raw window and the recorded excitation, in the units of ``wqr``.
    iv : ModelFit or None
        The instrumental-variable fit of the window (:func:`ddpp_opt.evidence.fit_iv`).
    offset : int or tuple of str
        The model's deterministic terms: 0 none, 1 the constant c, 2 c and the trend
        (:func:`drift`), 3 and its curvature, or their names
        (:func:`ddpp_opt.evidence.terms_of`).
    wqr : WindowQR or None
        The window's factor (:class:`ddpp_opt.window_qr.WindowQR`, with V0's columns).
    level : float
        Significance level over the n channels.

    Returns
    -------
    str or None
        The first failed test, with its statistic; None when both pass or cannot be run.
    """
    tests: list[tuple[tuple[str, ...], str, str]] = [(
        (), "the instruments v(k), x(k-1), u(k-1)", "an input applied late (a computation "
        "delay) or dynamics the model lacks")]
    if V0 is not None and wqr is not None and wqr.has_v:
        tests.append((("v3",), "the cubes of the excitation (v(k) / rms v)^3", "a saturated "
                      "actuator or another input nonlinearity"))
    return _sargan(X0, U0, V0, iv, offset, wqr, level, tests)


def drift(X0: np.ndarray, U0: np.ndarray, offset: int, wqr: Any,
          level: float = LEVEL) -> str | None:
    """Why the window drifts (module docstring), or None: the Wald test of the trend d of the
    least-squares fit of ``x(k+1) = A x + B u + c + d k / N`` at ``level`` (chi-square with n
    degrees of freedom when d = 0 and the residuals are white; from the window factor, as
    :func:`ddpp_opt.evidence.offset_test` tests a constant alone). A model with ``offset=2`` has
    the trend already and is not tested; nor is a window shorter than 5 samples per parameter.
    Parameters as :func:`misfit` (``wqr`` None: built here)."""
    from .window_qr import WindowQR

    if int(offset) >= 2:
        return None
    wqr = WindowQR(X0, U0) if wqr is None else wqr
    stat, limit = _last_term(X0, U0, wqr, ("1", "t"), level)
    if not stat > limit:
        return None
    return (f"a trend d k / N in x(k+1) = A x + B u + c + d k / N is significant, Wald "
            f"statistic {stat:.3g} > {limit:.3g} for d = 0, chi2({X0.shape[0]}); a drifting sensor "
            f"bias, a disturbance that changes over the window, or slowly coloured measurement "
            f"noise")


def curvature(X0: np.ndarray, U0: np.ndarray, wqr: Any, level: float = LEVEL) -> str | None:
    """Why a drifting window's drift is not linear, or None: the Wald test of ``e`` in the
    least-squares fit of ``x(k+1) = A x + B u + c + d k / N + e (k / N)^2``, as :func:`drift`
    tests d (``wqr``: a factor with the column ``"t2"``, ``WindowQR.with_curve``). A sensor
    warming up exponentially leaves that curvature after the linear trend (docs/
    real-plants.md, session 13); so does slowly coloured measurement noise."""
    stat, limit = _last_term(X0, U0, wqr, ("1", "t", "t2"), level)
    if not stat > limit:
        return None
    return (f"the drift is not linear: a term e (k / N)^2 is significant, Wald statistic "
            f"{stat:.3g} > {limit:.3g} for e = 0, chi2({X0.shape[0]}); a bias that settles (a "
            f"sensor warming up) or slowly coloured measurement noise")


def offset_step(X0: np.ndarray, U0: np.ndarray, V0: np.ndarray | None, wqr: Any,
                terms: tuple[str, ...], level: float = LEVEL) -> tuple[str, int] | None:
    """``(why, kb)`` when the window's constant steps at sample kb, else None.

    The sup-Wald test (Andrews 1993) of a step ``c_s [k >= kb]`` added to the least-squares fit
    of ``x(k+1)`` on ``[x u terms]`` (``terms``: columns of ``wqr``, e.g. ``("1", "t")``, so
    that a linear drift is not taken for a step), over the candidates kb of ``wqr.grid``:
    ``W(kb) = e^T Sigma^-1 e / ||s~||^2`` with e the sum of the residuals from kb on and
    ``s~`` the step's part orthogonal to the regressors, both from the sums the factor kept
    (:attr:`WindowQR.tails`), so no pass over the data; the limit is chi2(n) at ``level`` over
    the candidates (Bonferroni). When it fires, kb is moved to the sample that maximises W
    between the neighbouring candidates (one pass over the rows from there). A load that
    changes or a sensor that jumps mid-window gives such a step, which no constant or trend
    accounts for: on 19 plants under a load step of 3e-2 - 1e-1 of the rms or a sensor jump of
    0.3 (docs/real-plants.md, session 14) 14 bad gains were ``optimal``. Slowly coloured
    measurement noise fires it too. Windows shorter than 5 samples per parameter are not
    tested. A candidate within one sample of a step the factor has (:attr:`WindowQR.step_at`)
    has no part of its own and is skipped; the residual covariance gets a floor relative to
    each channel's variance (:data:`STEP_SIGMA_FLOOR`)."""
    from scipy.special import chdtri

    from .evidence import fit_ls, residual_parts

    n, m, N = X0.shape[0], U0.shape[0], U0.shape[1]
    grid, q = wqr.grid, n + m + len(terms)
    if not grid.size or N < 5 * (q + 1):
        return None
    with np.errstate(all="ignore"):
        try:
            fit = fit_ls(X0, U0, terms, wqr)
            Si = np.linalg.inv(floored(fit.sigma, wqr.xmax))  # a lone step: rank-1 Sigma
        except np.linalg.LinAlgError:
            return None
        M, cols = wqr.stack(*residual_parts(fit, terms)), wqr.cols("x", "u", *terms)
        known = np.array(wqr.step_at, dtype=float)

        def wald(E: np.ndarray, P: np.ndarray, kb: np.ndarray) -> np.ndarray:
            ss = (N - kb) - np.sum((P @ fit.ginv) * P, axis=1)
            # a step already in the model (or next to one) has no part of its own
            ok = (ss > 1e-9 * (N - kb)) & (np.min(np.abs(kb[:, None] - known), axis=1,
                                                  initial=np.inf) > 1)
            return np.where(ok, np.maximum(np.sum((E @ Si) * E, axis=1), 0.0)
                            / np.where(ok, ss, 1.0), 0.0)

        W = wald(wqr.tails @ M, wqr.tails[:, cols], grid)
    limit = float(chdtri(n, level / grid.size))
    j = int(np.argmax(W))
    if not W[j] > limit:
        return None
    # between the neighbouring candidates; beyond the trimmed range from its first or last
    # (a step just outside it would be put at the grid's end, a sample or more off)
    lo = int(grid[j - 1]) if j > 0 else 2
    hi = int(grid[j + 1]) if j + 1 < grid.size else N - 2
    D = wqr.design(X0, U0, V0)[lo - 1:]  # rows k = lo ... N-1
    sums = np.cumsum(np.hstack([D @ M, D[:, cols]])[::-1], axis=0)[::-1][: hi - lo + 1]
    with np.errstate(all="ignore"):
        Wk = wald(sums[:, :n], sums[:, n:], np.arange(lo, hi + 1))
    kb = lo + int(np.argmax(Wk))
    if not Wk.max() > limit:  # the sums from the rows disagree with the factor's: rounding
        return None
    return (f"the constant steps at k = {kb} of the window's {N}: sup-Wald statistic "
            f"{float(Wk.max()):.3g} > {limit:.3g} for no step (chi2({n}) over {grid.size} "
            f"candidates); a load that changes, a sensor that jumps (the samples on one side of "
            f"it, start= or length= of place(), have none), or slowly coloured measurement "
            f"noise"), kb


STEP_SIGMA_FLOOR = 1e-10
"""Relative floor of the residual covariance in :func:`offset_step` (times each channel's own
variance, so that it does not depend on the channels' units): noiseless data whose only
residual is the step have a rank-1 covariance."""


def floored(sigma: np.ndarray, xmax: np.ndarray) -> np.ndarray:
    """A residual covariance with the rounding floor of each channel
    (:func:`ddpp_opt.evidence.rounding_floor`) and the relative floor
    :data:`STEP_SIGMA_FLOOR` of its own variance: unit-free and positive definite where the
    residual is a few unmodelled steps (rank < n on noiseless data)."""
    from .evidence import rounding_floor

    S = sigma + np.diag(rounding_floor(xmax))
    return S + np.diag(STEP_SIGMA_FLOOR * np.diag(S))


MAX_STEPS = 3
""":func:`steps_in` looks for at most this many steps of the constant, one after the other."""


def steps_in(X0: np.ndarray, U0: np.ndarray, V0: np.ndarray | None, wqr: Any,
             offset: int | tuple[str, ...]) -> tuple[int | tuple[str, ...], Any, list[str]]:
    """``(offset, wqr, notes)``: the model terms with the steps of the constant
    :func:`offset_step` finds, one after the other on top of the ones before (and of the
    constant and the trend: a drift is not a step), up to :data:`MAX_STEPS`; the window factor
    with their columns (:meth:`WindowQR.with_step`); what the tests found. With no step: the
    arguments as given, no notes. A model with a step has the constant too."""
    from .evidence import terms_of

    notes: list[str] = []
    for i in range(1, MAX_STEPS + 1):
        terms = terms_of(offset)
        step = offset_step(X0, U0, V0, wqr, tuple(dict.fromkeys(("1", "t") + terms)))
        if step is None:
            break
        offset = tuple(dict.fromkeys(terms + ("1", f"s{i}")))
        wqr = wqr.with_step(X0, U0, V0, step[1])
        notes.append(step[0])
    return offset, wqr, notes


def iv_confirmed(X0: np.ndarray, U0: np.ndarray, V0: np.ndarray | None, wqr: Any,
                 terms: tuple[str, ...], level: float = LEVEL) -> tuple[int, ...]:
    """The numbers i of the steps ``"s<i>"`` among ``terms`` whose coefficient in the
    instrumental-variable fit with all of ``terms`` (:func:`ddpp_opt.evidence.fit_iv`, on the
    factor with their columns) is significant: Wald statistic above the chi2(n) limit at
    ``level``. ``offset="auto"`` fits only these, as :func:`auto_offset` fits a trend only
    when the IV test confirms it: under strong measurement noise on slow plants the
    least-squares model's bias trips the least-squares step test (the unseen battery's
    quadruple tank and aircraft pitch at meas 3e-2, 10 seeds: fitting those steps took ls, tls,
    two-step and iv from 0.1 to 0.2-0.5, docs/real-plants.md, session 15)."""
    from scipy.special import chdtri

    from .evidence import fit_iv, rounding_floor

    n, q = X0.shape[0], X0.shape[0] + U0.shape[0]
    with np.errstate(all="ignore"):
        iv = fit_iv(X0, U0, V0, terms, wqr=wqr)
        if iv is None or not iv.s:
            return ()
        limit = float(chdtri(n, level))
        try:
            Si = np.linalg.inv(iv.sigma + np.diag(rounding_floor(wqr.xmax)))
        except np.linalg.LinAlgError:
            return ()
        return tuple(int(t[1:]) for i, t in enumerate(terms) if t in iv.s and float(
            iv.s[t] @ Si @ iv.s[t]) / iv.ginv[q + i, q + i] > limit)


def _last_term(X0: np.ndarray, U0: np.ndarray, wqr: Any, terms: tuple[str, ...],
               level: float) -> tuple[float, float]:
    """The Wald statistic of the last of ``terms`` in the least-squares fit of ``x(k+1)`` on
    ``[x u terms]`` and its chi2(n) limit at ``level`` (NaN for a window shorter than 5 samples
    per parameter or singular). From the window factor: the row of the last term in the R
    factor of ``[x u terms | y]`` holds ``||t~||`` and ``t~^T y~ / ||t~||`` (t~, y~ the parts
    orthogonal to the regressors before it), so its coefficient is ``R_ty / R_tt`` with
    variance ``Sigma / R_tt^2``. Sigma gets the rounding floor and the relative floor of
    :func:`offset_step` per channel (:data:`STEP_SIGMA_FLOOR`): on noiseless data whose
    residual is a few unmodelled steps Sigma has rank < n, and the statistic depended on the
    channels' units (NaN in one set of units, 410 in another; session 16)."""
    from scipy.special import chdtri


    n, m = X0.shape[0], U0.shape[0]
    q = n + m + len(terms)
    limit = float(chdtri(n, level))
    if U0.shape[1] < 5 * q:
        return np.nan, limit
    R = wqr.r("x", "u", *terms, "y")
    Ryy, r = R[q:, q:], R[q - 1, q:]
    with np.errstate(all="ignore"):
        try:
            S = floored(Ryy.T @ Ryy / (U0.shape[1] - q), wqr.xmax)
            return float(r @ np.linalg.solve(S, r)), limit
        except np.linalg.LinAlgError:
            return np.nan, limit


def auto_offset(X0: np.ndarray, U0: np.ndarray, V0: np.ndarray | None = None,
                wqr: Any = None) -> tuple[int, str, str | None]:
    """The offset level ``offset="auto"`` fits, why, and the result of :func:`drift`.

    The level is 2 (``c + d k / N``) when the window drifts: :func:`drift` fires and the same
    Wald test on the instrumental-variable fit with the trend (:func:`ddpp_opt.evidence.fit_iv`
    with ``offset=2``; instruments v, x(k-1), u(k-1), 1, k / N) confirms it; else 1 when the
    constant is significant (:func:`ddpp_opt.evidence.offset_test`), else 0. The IV test is
    consistent under measurement noise, the least-squares one is not: on noisy windows of slow
    or integrating plants the LS model's bias correlates with time (the stress-short battery,
    planar quadrotor at meas 3e-2: 5 of 10 windows fired, none under IV, and fitting the trend
    there took every method's median pole error from 0.14-0.33 to 0.66-0.71). On the sensor
    battery (docs/real-plants.md, session 13) fitting the confirmed trend took the median true
    pole error of every method 3-60x down under a drifting bias and changed it by 0.9-1.1x
    under coloured measurement noise, which trips both tests.
    """
    from scipy.special import chdtri

    from .evidence import fit_iv, offset_test, rounding_floor

    n = X0.shape[0]
    has_c, stat = offset_test(X0, U0, wqr=wqr)
    text = (f"auto: Wald statistic {stat:.3g} for c = 0 (chi2, n = {n}, level 1e-3): "
            f"{'fitted' if has_c else 'not fitted'}")
    why = drift(X0, U0, 1, wqr)
    if why is None:
        return int(has_c), text, None
    stat_iv, limit = np.nan, float(chdtri(n, LEVEL))
    with np.errstate(all="ignore"):
        iv = fit_iv(X0, U0, V0, 2, wqr=wqr)
        if iv is not None and iv.d is not None:
            S = iv.sigma + np.diag(rounding_floor(np.max(np.abs(X0), axis=1)))
            with contextlib.suppress(np.linalg.LinAlgError):
                stat_iv = float(iv.d @ np.linalg.solve(S, iv.d) / iv.ginv[-1, -1])
    if stat_iv > limit:
        return 2, (f"auto: {why}; the instrumental-variable fit confirms it (statistic "
                   f"{stat_iv:.3g} > {limit:.3g}): c + d k / N fitted"), why
    iv_says = ("the instrumental-variable fit is not determined" if np.isnan(stat_iv) else
               f"the instrumental-variable one does not (statistic {stat_iv:.3g} <= "
               f"{limit:.3g}; measurement noise on slow states?)")
    return int(has_c), (f"{text}; the least-squares trend test fires ({why}), {iv_says}: no "
                        f"trend fitted"), why


def _sargan(X0: np.ndarray, U0: np.ndarray, V0: np.ndarray | None, iv: Any,
            offset: int | tuple[str, ...], wqr: Any, level: float,
            tests: list[tuple[tuple[str, ...], str, str]]
            ) -> str | None:
    """The first of ``tests`` (extra instruments, what they are, what a failure means) that
    rejects the IV model (``iv`` for no extra instruments) at ``level``."""
    from scipy.special import chdtri

    from .evidence import fit_iv, terms_of

    n, m = X0.shape[0], U0.shape[0]
    if U0.shape[1] - 1 < MIN_SAMPLES * (n + 3 * m + len(terms_of(offset))):
        return None
    for extra, what, why in tests:
        fit = iv
        if extra:
            if wqr is None:
                continue
            try:
                with np.errstate(all="ignore"):
                    fit = fit_iv(X0, U0, V0, offset, wqr=wqr, extra=extra)
            except np.linalg.LinAlgError:
                fit = None
        if fit is None or fit.overid is None or fit.overid_dof < 1:
            continue
        limit = float(chdtri(fit.overid_dof, level / n))
        j = int(np.argmax(fit.overid))
        if fit.overid[j] > limit:  # (the second test includes the first one's instruments)
            return (f"the residual of state {j} is correlated with {what} (Sargan statistic "
                    f"{fit.overid[j]:.3g} > {limit:.3g}, chi2({fit.overid_dof})): {why}")
    return None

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
* **A RESET-type test** of the least-squares model: the Wald statistic of the coefficients of
  ``(u / rms u)^3`` added as regressors (a clipped input ``sat(u) = u - a u^3 + ...``).

A window shorter than :data:`MIN_SAMPLES` samples per parameter is not tested.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["LEVEL", "MIN_SAMPLES", "misfit"]

LEVEL = 1e-3
"""Significance level of each test over the n state channels (Bonferroni: ``LEVEL / n`` per
channel). Measured on the three batteries' windows (30 seeds, every condition but the
noiseless ones): see docs/real-plants.md, session 7."""

MIN_SAMPLES = 5
"""Each test needs at least this many samples per parameter of its regression."""


def misfit(X0: np.ndarray, U0: np.ndarray, iv: Any, offset: bool, wqr: Any,
           level: float = LEVEL) -> str | None:
    """Why the window does not fit ``x(k+1) = A x + B u (+ c)`` (module docstring), or None.

    Parameters
    ----------
    X0 : ndarray, shape (n, N + 1)
    U0 : ndarray, shape (m, N)
        The raw window, in the units of ``wqr``.
    iv : ModelFit or None
        The instrumental-variable fit of the window (:func:`ddpp_opt.evidence.fit_iv`).
    offset : bool
        The model has the constant c.
    wqr : WindowQR or None
        The window's factor (:class:`ddpp_opt.window_qr.WindowQR`).
    level : float
        Significance level over the n channels.

    Returns
    -------
    str or None
        The failed tests, with their statistics; None when both pass or cannot be run.
    """
    from scipy.special import chdtri

    n, m = X0.shape[0], U0.shape[0]
    N = U0.shape[1]
    q = n + m + int(offset)
    limit = float(chdtri(m, level / n))  # both statistics: chi-square, m degrees of freedom
    found = []
    if iv is not None and iv.overid is not None and N - 1 >= MIN_SAMPLES * (q + m):
        j = int(np.argmax(iv.overid))
        if iv.overid[j] > limit:
            found.append(
                f"the instruments v(k), x(k-1), u(k-1) are correlated with the residual of "
                f"state {j} (Sargan statistic {iv.overid[j]:.3g} > {limit:.3g}, chi2({m})): "
                f"an input applied late (a computation delay) or dynamics the model lacks")
    if wqr is not None and N >= MIN_SAMPLES * (q + m):
        R = wqr.r("x", "u", *(("1",) if offset else ()), "u3", "y")
        gain = np.sum(R[q: q + m, q + m:] ** 2, axis=0)  # RSS drop when (u / rms)^3 is added
        dof = N - q - m
        floor = dof * (1e3 * np.finfo(float).eps * np.max(np.abs(X0), axis=1)) ** 2
        wald = dof * gain / (np.sum(R[q + m:, q + m:] ** 2, axis=0) + floor)
        j = int(np.argmax(wald))
        if wald[j] > limit:
            found.append(
                f"the cubes of the recorded inputs explain the residual of state {j} (Wald "
                f"statistic {wald[j]:.3g} > {limit:.3g}, chi2({m})): a saturated actuator "
                f"or another input nonlinearity")
    return "; ".join(found) or None

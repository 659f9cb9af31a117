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
"""The tests need at least this many samples per instrument (``N - 1 >= 5 (n + 3m (+1))``)."""


def misfit(X0: np.ndarray, U0: np.ndarray, V0: np.ndarray | None, iv: Any, offset: bool,
           wqr: Any, level: float = LEVEL) -> str | None:
    """Why the window does not fit ``x(k+1) = A x + B u (+ c)`` (module docstring), or None.

    Parameters
    ----------
    X0 : ndarray, shape (n, N + 1)
    U0 : ndarray, shape (m, N)
    V0 : ndarray or None, shape (m, N)
        The raw window and the recorded excitation, in the units of ``wqr``.
    iv : ModelFit or None
        The instrumental-variable fit of the window (:func:`ddpp_opt.evidence.fit_iv`).
    offset : bool
        The model has the constant c.
    wqr : WindowQR or None
        The window's factor (:class:`ddpp_opt.window_qr.WindowQR`, with V0's columns).
    level : float
        Significance level over the n channels.

    Returns
    -------
    str or None
        The first failed test, with its statistic; None when both pass or cannot be run.
    """
    from scipy.special import chdtri

    from .evidence import fit_iv

    n, m = X0.shape[0], U0.shape[0]
    N = U0.shape[1]
    enough = N - 1 >= MIN_SAMPLES * (n + 3 * m + int(offset))
    fits = [(iv, "the instruments v(k), x(k-1), u(k-1)", "an input applied late (a "
             "computation delay) or dynamics the model lacks")]
    if enough and wqr is not None and V0 is not None and wqr.has_v:
        try:
            with np.errstate(all="ignore"):
                cubed = fit_iv(X0, U0, V0, offset, wqr=wqr, extra=("v3",))
        except np.linalg.LinAlgError:
            cubed = None
        fits.append((cubed, "the cubes of the excitation (v(k) / rms v)^3", "a saturated "
                     "actuator or another input nonlinearity"))
    for fit, what, why in fits:
        if not enough or fit is None or fit.overid is None or fit.overid_dof < 1:
            continue
        limit = float(chdtri(fit.overid_dof, level / n))
        j = int(np.argmax(fit.overid))
        if fit.overid[j] > limit:  # (the second test includes the first one's instruments)
            return (f"{what} are correlated with the residual of state {j} (Sargan statistic "
                    f"{fit.overid[j]:.3g} > {limit:.3g}, chi2({fit.overid_dof})): {why}")
    return None

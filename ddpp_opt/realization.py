"""Conditioning-aware realization of the reference model (issue 11).

Any controllable pair (A_d, B_d) with the prescribed poles (and the plant's controllability
indices) is a valid target for the identity (1.8): the placed poles do not depend on it. Its
error does: the regression's error is the plant's error multiplied through T, and with the
controllable canonical / block-companion form of :meth:`Target.from_poles` cond T is 1e3-1e5
whenever the sampling is fast or the plant lightly damped. Posed in the coordinates of a first
estimate ``(A0, B0)`` (the least-squares model of the window), the target

    ``A_d = A0 + B0 F0``, ``B_d = B0``  with F0 from ``scipy.signal.place_poles`` (F0 = -K)

has ``T ~ I`` for the true plant (T is exactly I if the estimate is exact) and, for m >= 2,
the robust eigenstructure that ``place_poles`` chooses (Kautsky-Nichols-Van Dooren for real
poles, Tits-Yang for complex ones, a few iterations: :data:`PLACE_ITER`).
When ``place_poles`` refuses (a pole repeated more than rank B times) or the result is not
accurate, the canonical form is moved into the estimate's coordinates instead:
``A_d = T0^-1 A_c T0``, ``B_d = T0^-1 B_c`` with T0 of the model-based identity, so again
``T ~ I``. One step only: iterating the refinement on noisy data was measured to diverge.
"""

from __future__ import annotations

import warnings

import numpy as np

from .errors import DDPPError
from .metrics import char_poly_error
from .target import Target

__all__ = ["REALIZATIONS", "refined_target"]

REALIZATIONS = ("refined", "canonical")
PLACE_ITER = 3
"""Iterations of ``place_poles`` for the refined target (KNV0 for real poles, YT otherwise).
Any gain that places the poles on the first estimate gives T ~ I; the iterations only make the
eigenvectors robust. Measured on random plants (n, m) = (20, 4), (10, 3), (6, 2): KNV0 with 3
iterations costs 7 / 2.2 / 2.1 ms and its eigenvector condition number is 1.3 / 1.03 / 1.7
times that of scipy's default (YT, 30 iterations: 790 / 166 / 7.5 ms)."""


def refined_target(A0: np.ndarray, B0: np.ndarray, poles: np.ndarray,
                   canonical: Target) -> tuple[Target, str]:
    """The reference model in the coordinates of the first estimate (module docstring).

    Parameters
    ----------
    A0, B0 : ndarray
        First estimate of the plant (internal units).
    poles : ndarray
        The prescribed poles (exact).
    canonical : Target
        :meth:`Target.from_poles` for these poles, the fallback.

    Returns
    -------
    (Target, str)
        The target and a short description of how it was built.
    """
    from scipy.signal import place_poles

    from .backends.numpy_ import model_identity

    n = A0.shape[0]
    if not (np.isfinite(A0).all() and np.isfinite(B0).all()):
        return canonical, "canonical (the first estimate is not finite)"
    scale = max(1.0, float(np.linalg.norm(A0, 2)))
    try:
        real = bool(np.all(np.asarray(poles).imag == 0))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "convergence not reached": the poles are placed
            K = place_poles(A0, B0, poles, method="KNV0" if real else "YT",
                            maxiter=PLACE_ITER).gain_matrix
        Ad = A0 - B0 @ K  # F0 = -K
        if char_poly_error(Ad, poles) <= 1e-9 * scale ** n:
            return (Target.with_poles(Ad, B0, poles),
                    "refined: A0 + B0 F0 of the least-squares model (place_poles)")
    except (ValueError, np.linalg.LinAlgError, DDPPError):
        pass
    try:
        T0 = canonical.layout.split(model_identity(A0, B0, canonical))[0]
        if np.linalg.cond(T0) < 1e10:
            Ad = np.linalg.solve(T0, canonical.Ad @ T0)
            Bd = np.linalg.solve(T0, canonical.Bd)
            return (Target.with_poles(Ad, Bd, poles, check=False),
                    "refined: the canonical form in the least-squares model's coordinates")
    except (np.linalg.LinAlgError, DDPPError):
        pass
    return canonical, "canonical (no usable first estimate)"

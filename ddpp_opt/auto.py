"""``method="auto"``: the formulation and its options chosen by the evidence in the data.

The choice follows the noise model the data show (issue 11, item 5; measured on the battery of
``formulations/real-plants.toml``, docs/real-plants.md):

1. **Offset**: as ``offset="auto"`` of :func:`ddpp_opt.place` (a Wald test on the constant of
   the least-squares model) unless given.
2. **Measurement noise**: with the instrumental-variable model of :mod:`ddpp_opt.evidence`
   (consistent under both noise kinds) the one-step residual is
   ``r(k) = w(k) + eps(k+1) - A eps(k)`` for process noise w and measurement noise eps, so its
   lag-1 covariance is ``C1 = E[r(k+1) r(k)^T] = -A Sigma_eps`` whatever w is. With
   ``Sigma_eps = diag(s)`` each column gives ``s_j = -a_j^T c_j / ||a_j||^2``, with standard
   error ``sqrt(sum_i a_ij^2 C0_ii C0_jj / N) / ||a_j||^2``. A channel whose estimate is above
   four standard errors carries measurement noise (three gave false detections under process
   noise on the battery: 2 of 55 seeds x channels sets).
3. **No measurement noise** found: ``two-step``, the least-squares model (the maximum-likelihood
   estimate under white process noise) and ``place_poles`` (the robust eigenstructure for
   m >= 2). **Measurement noise** found: ``eiv`` with ``noise_std`` = the estimated standard
   deviations (channels without significant noise get 5 % of the largest, not 0, so that a
   channel wrongly found exact is not forced to be exact). ``two-step`` is computed too, and
   returned instead when ``eiv`` gives no gain, when eiv's gain destabilizes the verdict's
   independent model and two-step's does not, or when, on the instrumental model, eiv's gain
   misses the poles by more than two-step's plus twice the model's 1-sigma band.

``Placement.info["auto"]`` records the decision, the estimated noise and the method used.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from . import evidence
from .errors import InvalidParameterError
from .scaling import Scaling

__all__ = ["measurement_noise", "place_auto"]

SIGNIFICANCE = 4.0
FLOOR = 0.05


def measurement_noise(X0: np.ndarray, U0: np.ndarray, iv: evidence.ModelFit | None,
                      offset: bool) -> tuple[np.ndarray, np.ndarray] | None:
    """Per-channel measurement-noise variance and its significance from a raw window and its
    instrumental-variable model (:func:`ddpp_opt.evidence.fit_iv`).

    Returns ``(s, z)``: the estimates ``s_j`` (variance, clipped at 0) and ``z_j = s_j / se_j``
    (module docstring), or None without a model.
    """
    if iv is None:
        return None
    Phi = np.vstack([X0[:, :-1], U0] + ([np.ones((1, U0.shape[1]))] if offset else []))
    theta = np.hstack([iv.A, iv.B] + ([iv.c[:, None]] if offset else []))
    r = X0[:, 1:] - theta @ Phi
    N = r.shape[1]
    C0 = r @ r.T / N
    C1 = r[:, 1:] @ r[:, :-1].T / (N - 1)
    a2 = np.sum(iv.A**2, axis=0)
    a2 = np.where(a2 > 0, a2, np.inf)
    s = -np.einsum("ij,ij->j", iv.A, C1) / a2
    se = np.sqrt(np.einsum("ij,i,j->j", iv.A**2, np.diag(C0), np.diag(C0)) / N) / a2
    z = np.where(se > 0, s / np.where(se > 0, se, 1.0), 0.0)
    return np.maximum(s, 0.0), z


def place_auto(traj: Any, target: Any, options: dict[str, Any], **common: Any) -> Any:
    """:func:`ddpp_opt.place` with ``method="auto"`` (see the module docstring)."""
    from .place import place

    if options:
        raise InvalidParameterError(
            f"options: method='auto' chooses its own options; got {sorted(options)}")
    X0, U0 = traj.window(common["start"], common["length"])
    offset = common["offset"]
    if isinstance(offset, str):
        if offset != "auto":
            raise InvalidParameterError(
                f"offset: expected True, False or 'auto', got {offset!r}")
        offset = bool(evidence.offset_test(X0, U0)[0]) if np.isfinite(X0).all() else False
    sc = Scaling.from_window(X0, U0, centre=bool(offset), common_input=False)
    V0 = None if traj.v is None else traj.v[:, int(common["start"]): int(common["start"])
                                            + U0.shape[1]] / sc.u_scale[:, None]
    with np.errstate(all="ignore"):
        models = (evidence.evidence_models(*sc.data(X0, U0), V0, bool(offset))
                  if np.isfinite(X0).all() else None)
        iv = None if models is None else models[1]
        est = measurement_noise(*sc.data(X0, U0), iv, bool(offset))
    kw = {**common, "offset": offset, "raise_on_failure": False}
    decision = "no significant measurement noise: two-step (least-squares model)"
    if est is not None and (est[1] > SIGNIFICANCE).any():
        s, z = est
        std = np.sqrt(s)
        std = np.where(z > SIGNIFICANCE, std, 0.0)
        std = np.maximum(std, FLOOR * std.max()) * sc.x_scale  # the user's units
        p = place(traj, target, method="eiv", noise_std=tuple(std), **kw)
        decision = (f"measurement noise found (z = {np.round(z, 1).tolist()}): eiv with "
                    f"noise_std = {np.array2string(std, precision=3)}")
        alt = place(traj, target, method="two-step", **kw)
        if not (p.ok or p.status.value == "suspect"):
            decision += f"; eiv failed ({p.status.value}: {p.message}), two-step instead"
            p = alt
        elif (p.verdict is not None and alt.verdict is not None
              and p.verdict.radius >= 1 > alt.verdict.radius):
            decision += ("; eiv's gain destabilizes the independent model, two-step's does not: "
                         "two-step instead")
            p = alt
        elif iv is not None and np.isfinite(alt.F).all():
            # both gains on the instrumental model (consistent under measurement noise; the
            # least-squares model is biased here): keep eiv unless it is clearly worse
            e1, b1 = evidence.closed_loop(iv, sc.gain_internal(p.F), p.target.poles)[:2]
            e2, b2 = evidence.closed_loop(iv, sc.gain_internal(alt.F), p.target.poles)[:2]
            if e1 - e2 > 2 * max(b1, b2):
                decision += (f"; on the IV model eiv's gain misses by {e1:.3g}, two-step's by "
                             f"{e2:.3g} (+-{max(b1, b2):.2g}): two-step instead")
                p = alt
    else:
        p = place(traj, target, method="two-step", **kw)
    p.info["auto"] = decision
    if common["raise_on_failure"]:
        p.raise_for_status()
    return p

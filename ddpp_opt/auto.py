"""``method="auto"``: the formulation and its options chosen by the evidence in the data.

The choice follows the noise model the data show (issue 11, item 5; measured on the battery of
``formulations/real-plants.toml``, docs/real-plants.md):

1. **Offset**: as ``offset="auto"`` of :func:`ddpp_opt.place` (a Wald test on the constant of
   the least-squares model, and the trend ``c + d k / N`` when the window drifts:
   :func:`ddpp_opt.structure.auto_offset`; the chosen formulation is then called with
   ``offset="auto"``, so that it also fits the confirmed steps of the constant) unless given.
2. **Measurement noise**: estimated per channel from the lag-1 covariance of the one-step
   residuals of the instrumental-variable model (:func:`ddpp_opt.evidence.noise_variance`;
   with the steps of the constant the window has, :func:`ddpp_opt.structure.steps_in`, whose
   residual would look like noise); a channel above :data:`ddpp_opt.evidence.NOISE_Z` standard
   errors carries measurement noise.
3. **No measurement noise** found (or a window shorter than
   :data:`ddpp_opt.evidence.MIN_NOISE_SAMPLES` samples per parameter, too short to estimate
   it): ``two-step``, the least-squares model (the maximum-likelihood estimate under white
   process noise) and ``place_poles`` (the robust eigenstructure for m >= 2).
4. **Measurement noise** found: ``eiv`` with ``noise_std`` = the estimated standard deviations
   (:func:`eiv_noise_std`: every channel its own estimate, at least 5 % of the largest
   significant one, so that no channel is forced to be exact; a channel whose noise the data
   cannot determine gets the largest significant level). ``two-step`` is computed too,
   and returned instead when ``eiv`` gives no gain, when eiv's gain destabilizes the
   verdict's independent model and two-step's does not, when eiv's estimated noise is not
   white (``info["not_white"]``, :func:`ddpp_opt.regression.eiv.not_white`: the lag-1
   autocorrelation of a channel beyond :data:`~ddpp_opt.regression.eiv.WHITE_Z` standard
   errors; process noise, which eiv's exact dynamics absorb as a drift of the corrected
   states; the values are kept as ``info["eiv_whiteness"]``), or when, on the bias-compensated
   model (:func:`ddpp_opt.evidence.fit_bc`; the IV one without it), eiv's gain misses the
   poles by more than two-step's plus twice the model's 1-sigma band.
5. **Measurement and process noise** (eiv's noise not white): ``two-step``, unless its gain
   misses the poles on the IV model (consistent under both kinds of noise) by more than
   :data:`IV_BIAS` times its band there, the bias of the LS model that long windows reveal:
   then ``iv``, if its placement is ok, or if both are ``suspect`` and iv's gain misses less
   on the verdict's independent model. When two-step fails here, ``iv`` (ok or suspect),
   else ``eiv``: never a failed placement when another has a gain.

Each placement tried records its warnings; only those of the one returned are re-issued.

``Placement.info["auto"]`` records the decision, the estimated noise and the method used.
"""

from __future__ import annotations

import sys
import warnings
from typing import Any

import numpy as np

from . import evidence
from .errors import InvalidParameterError
from .regression.eiv import WHITE_Z
from .scaling import Scaling
from .structure import auto_offset, steps_in
from .validate import OFFSET_LEVELS, as_offset
from .window_qr import WindowQR

__all__ = ["eiv_noise_std", "place_auto", "undetermined"]

FLOOR = 0.05
"""Smallest noise level auto hands to eiv for a channel, relative to the largest significant
one (:func:`eiv_noise_std`)."""
MARGIN = 2.0
"""eiv is replaced by two-step when its gain misses the poles on the consistent model by more than
two-step's plus this many 1-sigma bands (0 made auto worse than 2x eiv-with-the-true-noise in
7-13 cells of the batteries, 1 and 2 gave the same results)."""


IV_BIAS = 0.5
"""With measurement and process noise (eiv's noise not white), ``iv`` replaces ``two-step`` when
two-step's gain misses the poles on the IV model by more than this many of its 1-sigma bands
there: the bias of the LS model, which stays as the window grows while IV's band shrinks.
Measured (docs/real-plants.md, session 9): on six unseen plants with meas 3e-3 + proc 1e-3 at
N = 240-3000, cells above 1.25x the best of four 12 -> 4 of 30 (above 2x 3 -> 0), paired
geometric mean 0.84; on the mixed battery and the unseen mixtures (N = 240-1000) 5 -> 4 of
84, 0.99; thresholds 0.75 and 1 switched too late (7-8 of 30 left)."""


UNDETERMINED_SE = 2.0
"""A channel's noise is undetermined when it is not significant but the largest significant
estimate lies within this many of its standard errors of its estimate (:func:`eiv_noise_std`)."""


def eiv_noise_std(s: np.ndarray, z: np.ndarray, se: np.ndarray | None = None) -> np.ndarray:
    """The ``noise_std`` auto hands to eiv from the estimated variances ``s``, their z-values
    and standard errors ``se`` (:func:`ddpp_opt.evidence.noise_variance`, internal units).

    Every channel keeps its own estimate, raised to at least :data:`FLOOR` times the largest
    significant one (z above :data:`ddpp_opt.evidence.NOISE_Z`; the largest one when none is),
    so that no channel is treated as exact. (Setting the insignificant channels to the floor
    instead made eiv treat channels with z = 3-4 and a real noise 5-20x the floor as nearly
    exact: docs/stress-battery.md, failure 1.) A channel whose noise the data cannot determine
    (not significant, yet the largest significant ``s`` within ``UNDETERMINED_SE se`` of its
    estimate: its residuals carry little of its noise, e.g. a state that hardly drives the
    others) gets that largest level, up or down, instead of its unreliable estimate
    (the hold-out battery of session 11, docs/real-plants.md: a channel with z = 0 and a true
    noise 16x the estimate made auto's gain 1.76x the best of four).
    """
    s = np.maximum(np.asarray(s, float), 0.0)
    std = np.sqrt(s)
    big = np.where(np.asarray(z) > evidence.NOISE_Z, std, 0.0).max()
    std = np.maximum(std, FLOOR * (big if big > 0 else std.max()))
    return np.where(undetermined(s, z, se), big, std)


def undetermined(s: np.ndarray, z: np.ndarray, se: np.ndarray | None) -> np.ndarray:
    """The channels :func:`eiv_noise_std` gives the largest significant level (all False
    without ``se`` or without a significant channel)."""
    s, sig = np.maximum(np.asarray(s, float), 0.0), np.asarray(z) > evidence.NOISE_Z
    if se is None or not sig.any():
        return np.zeros(s.shape, bool)
    big, half = s[sig].max(), UNDETERMINED_SE * np.asarray(se)
    return ~sig & (s - half <= big) & (big <= s + half)


def place_auto(traj: Any, target: Any, options: dict[str, Any], **common: Any) -> Any:
    """:func:`ddpp_opt.place` with ``method="auto"`` (see the module docstring)."""
    from .place import place

    if options:
        raise InvalidParameterError(
            f"options: method='auto' chooses its own options; got {sorted(options)}")
    X0, U0 = traj.window(common["start"], common["length"])
    offset, how = as_offset("offset", common["offset"]), None
    if offset == "auto":  # as place() decides it: the constant, or the trend of a drift
        V0 = None if traj.v is None else traj.v[:, int(common["start"]): int(common["start"])
                                                + U0.shape[1]]
        level, how = (auto_offset(X0, U0, V0, WindowQR(X0, U0, V0))[:2]
                      if np.isfinite(X0).all() else (0, "auto: not tested (non-finite states)"))
        offset = (False, True, "trend")[level]
    level = OFFSET_LEVELS[offset]
    sc = Scaling.from_window(X0, U0, centre=bool(offset), common_input=False)
    V0 = None if traj.v is None else traj.v[:, int(common["start"]): int(common["start"])
                                            + U0.shape[1]] / sc.u_scale[:, None]
    with np.errstate(all="ignore"):
        Xs, Us = sc.data(X0, U0)
        wqr = WindowQR(Xs, Us, V0) if np.isfinite(X0).all() else None  # one QR for both
        terms: Any = level  # with the steps of the constant the window has (as the verdict)
        if wqr is not None:
            terms, wqr, _ = steps_in(Xs, Us, V0, wqr, level)
        models = (evidence.evidence_models(Xs, Us, V0, terms, wqr=wqr)
                  if wqr is not None else None)
        iv = None if models is None else models[1]
        ref = None if models is None else (models[2] or models[1])  # bias-compensated, or IV
        est = evidence.noise_variance(Xs, Us, iv, terms, wqr)
    # "auto" stays "auto": place() then also fits the steps of the constant it finds
    kw = {**common, "offset": "auto" if how is not None else offset, "raise_on_failure": False}
    decision = "no significant measurement noise: two-step (least-squares model)"
    q = traj.n + traj.m + len(evidence.terms_of(terms))
    if U0.shape[1] < evidence.MIN_NOISE_SAMPLES * q:
        est = None  # too few samples for the lag-1 noise estimate (and for eiv's noise level)
        decision = (f"window too short to estimate the measurement noise (N = {U0.shape[1]} < "
                    f"{evidence.MIN_NOISE_SAMPLES} x {q}): two-step (least-squares model)")
    if est is not None and (est[1] > evidence.NOISE_Z).any():
        p, decision = _with_measurement_noise(traj, target, kw, est, sc, iv, ref)
    else:
        p = place(traj, target, method="two-step", **kw)
    p.info["auto"] = decision
    if how is not None:
        p.info.setdefault("offset", how)
    if common["raise_on_failure"]:
        p.raise_for_status()
    return p


def _with_measurement_noise(traj: Any, target: Any, kw: dict[str, Any],
                            est: tuple[np.ndarray, np.ndarray, np.ndarray], sc: Scaling,
                            iv: evidence.ModelFit | None, ref: evidence.ModelFit | None
                            ) -> tuple[Any, str]:
    """Items 4-5 of the module docstring: eiv at the estimated noise level, or two-step or
    iv instead, with the decision. Only the returned placement's warnings are re-issued;
    eiv's, when it is not the answer, are named in the decision."""
    from .place import place

    s, z, se = est
    std = eiv_noise_std(s, z, se) * sc.x_scale  # the user's units
    warned: dict[int, list[warnings.WarningMessage]] = {}

    def attempt(method: str, **extra: Any) -> Any:
        """place() with its warnings recorded (re-issued for the placement returned)."""
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always")
            q = place(traj, target, method=method, **kw, **extra)
        warned[id(q)] = rec
        return q

    p = eiv = attempt("eiv", noise_std=tuple(std))
    und = np.flatnonzero(undetermined(s, z, se)).tolist()
    decision = (f"measurement noise found (z = {np.round(z, 1).tolist()}): eiv with "
                f"noise_std = {np.array2string(std, formatter={'float': '{:.3g}'.format})}"
                + (f" (channels {und} undetermined: the largest significant level)" if und
                   else ""))
    alt = attempt("two-step")
    white = np.asarray(p.info.get("whiteness", ()))
    bad = np.asarray(p.info.get("not_white", ()), bool)
    if not (p.ok or p.status.value == "suspect"):
        decision += f"; eiv failed ({p.status.value}: {p.message}), two-step instead"
        p = alt
    elif bad.any():
        p, more = _not_white(attempt, eiv, alt, iv, sc, white, bad)
        decision += more
    elif (p.verdict is not None and alt.verdict is not None
          and p.verdict.radius >= 1 > alt.verdict.radius):
        decision += ("; eiv's gain destabilizes the independent model, two-step's does not: "
                     "two-step instead")
        p = alt
    elif ref is not None and np.isfinite(alt.F).all():
        # both gains on a model that is consistent under measurement noise (the
        # bias-compensated LS, else the IV one; the plain LS model is biased here): keep eiv
        # unless it is clearly worse
        e1, b1 = evidence.closed_loop(ref, sc.gain_internal(p.F), p.target.poles)[:2]
        e2, b2 = evidence.closed_loop(ref, sc.gain_internal(alt.F), p.target.poles)[:2]
        if e1 - e2 > MARGIN * max(b1, b2):
            decision += (f"; on the {ref.method.upper()} model eiv's gain misses by "
                         f"{e1:.3g}, two-step's by {e2:.3g} (+-{max(b1, b2):.2g}): "
                         "two-step instead")
            p = alt
    if p is not eiv and warned[id(eiv)]:
        decision += (" (eiv warned: " + "; ".join(sorted({str(w.message)
                                                           for w in warned[id(eiv)]})) + ")")
    _reissue(warned[id(p)])
    return p, decision


def _not_white(attempt: Any, eiv: Any, alt: Any, iv: evidence.ModelFit | None, sc: Scaling,
               white: np.ndarray, bad: np.ndarray) -> tuple[Any, str]:
    """eiv's estimated noise is not white (process noise): two-step, or iv when two-step's
    gain shows the LS bias on the IV model or two-step failed; eiv only when both fail.
    Returns ``(placement, the decision's next clause)``."""
    if not (alt.ok or alt.status.value == "suspect"):
        # no least-squares answer: iv is consistent under both noises
        text = (f"; eiv's estimated noise is not white, but two-step failed "
                f"({alt.status.value}: {alt.message})")
        ivp = attempt("iv") if iv is not None else None
        if ivp is not None and (ivp.ok or ivp.status.value == "suspect"):
            ivp.info["eiv_whiteness"] = white
            return ivp, text + ": iv instead"
        return eiv, text + ": eiv kept" + ("" if ivp is None else f" (iv {ivp.status.value} too)")
    text = (f"; eiv's estimated noise is not white (lag-1 autocorrelation "
            f"{np.max(np.abs(white[bad])):.3g} standard errors > {WHITE_Z:g}: "
            "process noise?): two-step instead")
    alt.info["eiv_whiteness"] = white
    if iv is None:
        return alt, text
    # measurement and process noise: the LS model of two-step is biased by the first, the IV
    # model is not; its bias shows on the IV model once the window is long enough for IV's
    # band to shrink below it
    e, b = evidence.closed_loop(iv, sc.gain_internal(alt.F), alt.target.poles)[:2]
    if not e > IV_BIAS * b:
        return alt, text
    ivp = attempt("iv")
    why = (f"on the IV model two-step's gain misses by {e:.3g} > {IV_BIAS:g} x its band "
           f"{b:.2g} (the LS bias)")
    if ivp.ok or (ivp.status.value == alt.status.value == "suspect"
                  and _verdict_error(ivp) < _verdict_error(alt)):
        # both suspect: iv only when the independent verdict also favours it
        ivp.info["eiv_whiteness"] = white
        return ivp, f"{text}; {why}: iv instead"
    return alt, f"{text}; {why}, but iv is {ivp.status.value}: two-step kept"


def _verdict_error(p: Any) -> float:
    """The pole error of p's gain on the verdict's independent model (inf without one)."""
    return np.inf if p.verdict is None else float(p.verdict.pole_error)


def _reissue(caught: list[warnings.WarningMessage]) -> None:
    """Issue recorded warnings again as if from where they were raised: the same module and
    its registry, so the user's filters and the once-per-location default apply as usual."""
    if not caught:
        return
    mods = {getattr(mod, "__file__", None): mod for mod in list(sys.modules.values())}
    for w in caught:
        mod = mods.get(w.filename)
        warnings.warn_explicit(
            w.message, w.category, w.filename, w.lineno,
            module=None if mod is None else mod.__name__,
            registry=None if mod is None else vars(mod).setdefault("__warningregistry__", {}))

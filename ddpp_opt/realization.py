"""Conditioning-aware realization of the reference model (issue 11).

Any controllable pair (A_d, B_d) with the prescribed poles (and the plant's controllability
indices) is a valid target for the identity (1.8): the placed poles do not depend on it. Its
error does: the regression's error is the plant's error multiplied through T, and with the
controllable canonical / block-companion form of :meth:`Target.from_poles` cond T is 1e3-1e5
whenever the sampling is fast or the plant lightly damped. Posed in the coordinates of a first
estimate ``(A0, B0)`` (the least-squares model of the window), the target

    ``A_d = A0 + B0 F0``, ``B_d = B0``  with F0 from :func:`robust_gain`

has ``T ~ I`` for the true plant (T is exactly I if the estimate is exact) and, for m >= 2,
a robust eigenstructure: for real poles the Kautsky-Nichols-Van Dooren method 0 of
:func:`robust_gain` (:data:`PLACE_ITER` sweeps; the eigenvector conditioning of
``scipy.signal.place_poles`` at a fraction of its cost), for complex ones ``place_poles``'
Tits-Yang method (:data:`PLACE_ITER` iterations; it conditions complex eigenvectors better than
method 0: 3.9 against 12.3 on the battery's scipy-real plant). With the first estimate's
covariance (the LS fit of the window), :func:`least_sensitive_gain` then replaces that gain by
one whose predicted pole-error band is clearly smaller, with eigenvectors almost as well
conditioned: the sensitivity that matters is to the model's actual error, not to an isotropic
one. When that fails (a pole repeated more than rank B times, an uncontrollable estimate) or the
result is not accurate, the canonical form is moved into the estimate's coordinates instead:
``A_d = T0^-1 A_c T0``, ``B_d = T0^-1 B_c`` with T0 of the model-based identity, so again
``T ~ I``. One step only: iterating the refinement on noisy data was measured to diverge.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .errors import DDPPError
from .metrics import char_poly_error
from .target import Target

__all__ = ["PLACE_TOL", "REALIZATIONS", "SENSITIVE_BAND_MIN", "SENSITIVE_COND", "SENSITIVE_GAIN",
           "accurate_gain", "least_sensitive_gain", "refined_target", "robust_gain"]

REALIZATIONS = ("refined", "canonical")
PLACE_ITER = 3
"""Sweeps of :func:`robust_gain` (real poles) and iterations of ``place_poles``' Tits-Yang method
(complex poles) for the refined target. Any gain that places the poles on the
first estimate gives T ~ I; the sweeps only make the eigenvectors robust. Measured on random
plants (tests/test_trust.py compares with ``place_poles``): the eigenvector condition numbers
of 3 sweeps are within 1.0-1.4x of ``place_poles`` (KNV0 / YT, 3 iterations), at 2-3 ms for
(n, m) = (20, 4) against 5-8 ms, and 0.5-1 ms against 2-10 ms for n <= 10."""
PBH_TOL = 1e-9
"""Controllability tolerance (relative to ``||[A0 B0]||``) of the first estimate, as
:func:`ddpp_opt.validate.check_controllable`, applied to :func:`robust_gain`'s lower bound of
the PBH value (stricter by at most sqrt(n))."""


_LAST_BASES: list[Any] = [None]
"""The last ``(key, bases)`` of :func:`_null_bases`: the refined target asks for the same bases
twice (:func:`robust_gain`, then its weighted sweeps in :func:`least_sensitive_gain`)."""


def _null_bases(A: np.ndarray, B: np.ndarray, lam: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each ``lam_i``: an orthonormal basis ``Q_i`` (n x m) of the state parts of
    ``null([A - lam_i I, B])``, the map ``G_i`` with ``[Q_i c; G_i c]`` in that null space,
    and a lower bound of the smallest singular value of ``[A - lam_i I, B]`` (the PBH test).
    One batched complete QR of the transposed pencils (the last m columns of Q span the null
    space; the n x n block R of the factor has the pencil's singular values). The bound is
    ``1 / ||R^-1||_F``, within ``sqrt(n)`` of the singular value (an SVD of every R cost more
    than the rest of this function), the SVD itself for an exactly singular R. Q and G are
    real when every ``lam_i`` is. The last result is kept (read-only) for the same
    arguments."""
    key = tuple((a.shape, a.dtype.str, a.tobytes()) for a in (A, B, lam))
    last = _LAST_BASES[0]
    if last is not None and last[0] == key:
        return last[1]  # type: ignore[no-any-return]
    n, m = B.shape
    real = bool(np.all(lam.imag == 0))
    lam_ = lam.real if real else lam
    M = np.concatenate([A[None] - lam_[:, None, None] * np.eye(n)[None],
                        np.broadcast_to(B.astype(lam_.dtype), (lam.size, n, m))], axis=2)
    Qm, Rm = np.linalg.qr(M.conj().transpose(0, 2, 1), mode="complete")  # M^H = Q R
    try:
        smin = 1.0 / np.linalg.norm(np.linalg.inv(Rm[:, :n, :]), axis=(1, 2))
    except np.linalg.LinAlgError:  # an exactly uncontrollable pole
        smin = np.linalg.svd(Rm[:, :n, :], compute_uv=False)[:, -1]
    null = Qm[:, :, n:]  # (k, n + m, m)
    Q, R = np.linalg.qr(null[:, :n, :])
    G = null[:, n:, :] @ np.linalg.inv(R)
    out = (Q, G, smin)  # real for real poles (robust_gain's real sweeps)
    for a in out:
        a.flags.writeable = False
    _LAST_BASES[0] = (key, out)
    return out


def robust_gain(A: np.ndarray, B: np.ndarray, poles: np.ndarray, sweeps: int = PLACE_ITER,
                weight: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """A gain F with ``eig(A + B F)`` = poles and well-conditioned eigenvectors.

    The method 0 of Kautsky, Nichols and Van Dooren ("Robust pole assignment in linear state
    feedback", Int. J. Control 41, 1985): each closed-loop eigenvector ``v_i`` lies in the
    m-dimensional space ``S_i = {v : [A - lambda_i I, B] [v; w] = 0}``; a sweep replaces every
    ``v_i`` by the unit vector of ``S_i`` closest to the normal of the other eigenvectors (row
    i of ``V^-1``, kept up to date by Sherman-Morrison), which lowers ``cond(V)``. Conjugate
    poles get conjugate vectors and real poles real ones, so ``F = W V^-1`` is real (sign
    convention ``u = F x``, ``F = -K`` of ``scipy.signal.place_poles``). Repeated poles (at most
    m times each) start from different basis vectors of their common ``S_i``; a start whose
    vectors are linearly dependent (a structured pair) is replaced by a generic one
    (:func:`_start`). With ``weight``
    (the metric ``G^-1`` of ``[x; u]``, (n + m) x (n + m)) each sweep minimises the predicted
    variance of pole i instead (:func:`least_sensitive_gain`).

    Returns
    -------
    (F, smin)
        The gain, and a lower bound (within sqrt(n), :func:`_null_bases`) of the smallest
        PBH singular value of ``[A - lambda_i I, B]`` over the poles, relative to
        ``||[A B]||`` (0 for a pole at an uncontrollable mode).

    Raises
    ------
    numpy.linalg.LinAlgError
        V singular (a pole repeated more than m times, or an uncontrollable pair).
    """
    n, m = B.shape
    p = np.asarray(poles, complex)
    real, cpx = p[p.imag == 0].real, p[p.imag > 0]
    nr = real.size
    lam = np.concatenate([real, np.ravel(np.column_stack([cpx, cpx.conj()]))]).astype(complex)
    parts = [_null_bases(A, B, real)] if nr else []
    if cpx.size:
        Qc, Gc, sc = _null_bases(A, B, cpx)
        parts.append((np.stack([Qc, Qc.conj()], 1).reshape(-1, n, m),
                      np.stack([Gc, Gc.conj()], 1).reshape(-1, m, m), np.repeat(sc, 2)))
    # real poles only: real bases, the same sweeps in real arithmetic (4x fewer flops)
    Q, G, smin = (np.concatenate(a) for a in zip(*parts))
    lead = list(range(nr)) + list(range(nr, n, 2))  # real poles, first of each pair
    keys = list(zip(np.round(lam.real, 9).tolist(), np.round(lam.imag, 9).tolist()))
    sweeps = sweeps if m > 1 else 0  # m = 1: each S_i is a line, nothing to choose
    for generic in (False, True):  # a start that spans too little: structured pairs
        C = _start(keys, lead, nr, m, Q.dtype, generic)
        V = np.einsum("inm,im->ni", Q, C)
        if generic or not sweeps or np.linalg.matrix_rank(V) == n:
            break
    QH = np.ascontiguousarray(Q.conj().transpose(0, 2, 1))  # c = Q_i^H y
    if weight is not None:
        M = np.concatenate([Q, G], axis=1)  # [v_i; F v_i] = M_i c_i
        QH = np.linalg.solve(M.conj().transpose(0, 2, 1) @ weight @ M, QH)  # P_i^-1 Q_i^H
    for _ in range(sweeps):
        Y = np.linalg.inv(V)
        for i in lead:
            c = QH[i] @ (Y[i].conj() if i >= nr else Y[i].real)  # real poles: real vectors
            norm = math.sqrt(np.vdot(c, c).real)
            if not norm > 0:
                continue
            C[i] = c / norm
            new = [(i, Q[i] @ C[i])]
            if i >= nr:
                C[i + 1] = C[i].conj()
                new.append((i + 1, new[0][1].conj()))
            for j, v in new:  # V[:, j] <- v, and V^-1 by Sherman-Morrison
                Yd = Y @ (v - V[:, j])
                Y -= np.multiply.outer(Yd / (1.0 + Yd[j]), Y[j])
                V[:, j] = v
    W = np.einsum("imk,ik->mi", G, C)
    scale = max(1.0, float(np.linalg.norm(np.hstack([A, B]), 2)))
    F = np.real(W @ np.linalg.inv(V))
    if generic and not char_poly_error(A + B @ F, p) <= GENERIC_PLACED * scale ** n:
        # exactly singular from the first start, numerically not from the generic one: a pole
        # repeated more than m times or an uncontrollable pair, which no gain places
        raise np.linalg.LinAlgError("robust_gain: the poles cannot be placed on this pair (a "
                                    "pole repeated more than rank B times, or uncontrollable)")
    return F, float(smin.min()) / scale


GENERIC_PLACED = 1e-9
"""The generic start of :func:`robust_gain` (taken only when the first one is rank-deficient,
``numpy.linalg.matrix_rank``; 0.04 ms at n = 20, m >= 2) must place
the poles to this relative characteristic-polynomial error (times ``||[A B]||^n``, as
:func:`refined_target`'s check), else it raises as the first start did."""


def _start(keys: list[tuple[float, float]], lead: list[int], nr: int, m: int, dtype: Any,
           generic: bool) -> np.ndarray:
    """The initial coordinates C (n x m) of :func:`robust_gain`'s eigenvectors ``v_i = Q_i
    c_i``: the first basis vector of each ``S_i``, the next ones for a repeated pole; with
    ``generic`` unit rows of a fixed Gaussian draw (seed 0) instead. The first choice can span
    too little on structured pairs: a plant of decoupled single-input parts (diagonal A, each
    state driven by one input) gave a singular V, the basis vectors of every ``S_i`` lying in
    those parts (docs/real-plants.md, session 15); a generic start mixes them."""
    n = len(keys)
    if generic:
        C = np.random.default_rng(0).standard_normal((n, m)).astype(dtype)
        C /= np.linalg.norm(C, axis=1, keepdims=True)
    else:
        C = np.zeros((n, m), dtype)
        count: dict[tuple[float, float], int] = {}
        for i in lead:
            C[i, count.get(keys[i], 0) % m] = 1.0  # repeated poles: different basis vectors
            count[keys[i]] = count.get(keys[i], 0) + 1
    for i in lead:
        if i >= nr:
            C[i + 1] = C[i]  # Q[i + 1] = conj(Q[i]): the conjugate vector
    return C


def _tits_yang(A: np.ndarray, B: np.ndarray, poles: np.ndarray) -> np.ndarray:
    """``F = -K`` of ``scipy.signal.place_poles`` (Tits-Yang, :data:`PLACE_ITER` iterations)."""
    import warnings

    from scipy.signal import place_poles

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "convergence not reached": the poles are placed
        return -place_poles(A, B, poles, method="YT", maxiter=PLACE_ITER).gain_matrix


SENSITIVE_COND = 1.4
""":func:`least_sensitive_gain` takes the covariance-weighted gain only when the condition number
of its eigenvectors is at most this times the robust gain's. The robust gain is within
1.0-1.4x of ``place_poles``' on the batteries and the random plants of tests/test_trust.py
(but up to 3.7x on 3 % of 300 random real-pole problems, session-7 review), so the weighted
one is within 2x there; measured on the batteries' switched gains: at most 1.5x."""


SENSITIVE_BAND_MIN = 1e-8
"""Below this predicted band (noiseless data, where rounding, e.g. of the channels' units, would
pick the gain) :func:`least_sensitive_gain` keeps the robust gain."""
SENSITIVE_GAIN = 0.8
""":func:`least_sensitive_gain` switches only when the weighted gain's predicted band is below
this times the robust gain's. Measured on 720 windows of 12 multi-input battery plants x 4
conditions (gains placed on the LS model in normalized units, true pole errors): at 0.9 it
switched 247 times, 42 of them for the worse by more than 1.2x, geometric mean of all paired
ratios 0.905; at 0.8 162 times, 16 worse, 0.903; at 0.7 108, 5, 0.916."""


def least_sensitive_gain(fit: Any, poles: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, bool]:
    """``F`` (a robust gain placing ``poles`` on the fitted model), or the gain of
    :func:`robust_gain` with the sweeps weighted by the fit's regressor covariance, when that
    one has a predicted first-order pole-error band on the fit
    (:func:`ddpp_opt.evidence.closed_loop`) below :data:`SENSITIVE_GAIN` times F's (and F's
    above :data:`SENSITIVE_BAND_MIN`) and eigenvectors no worse conditioned than
    :data:`SENSITIVE_COND` times F's. Returns ``(gain, weighted)``; m = 1 returns F (the gain is
    unique).

    Why: the error of the true closed-loop pole i is, to first order, ``w_i^H [dA dB] z_i``
    (``z_i = [v_i; F v_i]``), with variance ``(w_i^H Sigma w_i) (z_i^H G^-1 z_i)`` for a model
    error of covariance ``Sigma kron G^-1``. With the other eigenvectors fixed, ``w_i`` is the
    normal y of their span scaled by ``1 / (y^H v_i)``, so the best ``v_i = Q_i c`` of the
    admissible space minimises ``c^H P_i c / |y^H Q_i c|^2`` with ``P_i = M_i^H G^-1 M_i``,
    ``M_i = [Q_i; G_i]``: ``c = P_i^-1 Q_i^H y``, the sweep of Kautsky-Nichols-Van Dooren with
    ``P_i = I`` replaced. The eigenvector condition number alone ignores that some directions
    of ``[x; u]`` are estimated much worse than others (poorly excited) and that large gains
    amplify the error of B. Measured on the three batteries (30 seeds, every method, against
    the robust eigenstructure on the same data; docs/real-plants.md, session 7): paired
    geometric means of the true pole error 0.92-0.96, medians 0.3-0.65x on scipy-mc-6x5.
    """
    from .evidence import closed_loop

    A, B = fit.A, fit.B
    n, m = B.shape
    if m == 1:
        return F, False
    try:
        eig = np.linalg.eig(A + B @ F)
        band = closed_loop(fit, F, poles, eig)[1]
        if not band > SENSITIVE_BAND_MIN:
            return F, False
        Fw = robust_gain(A, B, poles, weight=fit.ginv[: n + m, : n + m])[0]
        if not np.isfinite(Fw).all():
            return F, False
        eig_w = np.linalg.eig(A + B @ Fw)
        if not char_poly_error(eig_w[0], poles) <= 1e-9:
            return F, False
        band_w = closed_loop(fit, Fw, poles, eig_w)[1]
        cond, cond_w = np.linalg.cond(eig[1]), np.linalg.cond(eig_w[1])
    except (ValueError, np.linalg.LinAlgError):
        return F, False
    if band_w < SENSITIVE_GAIN * band and cond_w <= SENSITIVE_COND * cond:
        return Fw, True
    return F, False


PLACE_TOL = 1e-11
""":func:`accurate_gain` looks for another gain only when the given one misses a pole on the
model by more than this (and more than the model's band)."""


def accurate_gain(fit: Any, poles: np.ndarray, F: np.ndarray, name: str = "the gain"
                  ) -> tuple[np.ndarray, str]:
    """``F`` (a gain placing ``poles`` on the fitted model, e.g. ``scipy.signal.place_poles``'),
    or :func:`robust_gain`'s when F misses a pole on the model itself by more than the model's
    1-sigma band (:func:`ddpp_opt.evidence.closed_loop`) and :data:`PLACE_TOL`, and the robust
    gain's predicted pole error on the model (its miss plus 3 bands, the verdict's bound) is
    smaller than F's. Returns ``(gain, note)``, the note (naming F as ``name``) empty when F
    is kept.

    Why: the placement's own rounding must be negligible against what the data leave
    uncertain. On noiseless data of a 10 x 3 plant of decoupled single-input parts
    (docs/real-plants.md, session 15) place_poles' gains missed the poles of the exact model by
    2e-10 - 3e-8, the robust gain by 1e-14 (with eigenvectors conditioned 2.1x worse, which
    on noiseless data costs nothing); m = 1 keeps F (the gain is unique)."""
    from .evidence import closed_loop

    A, B = fit.A, fit.B
    if B.shape[1] == 1 or not np.isfinite(F).all():
        return F, ""
    try:
        eig = np.linalg.eig(A + B @ F)
        err, band = closed_loop(fit, F, poles, eig)[:2]
        if not err > max(band, PLACE_TOL):
            return F, ""
        Fr = robust_gain(A, B, poles)[0]
        eig_r = np.linalg.eig(A + B @ Fr)
        err_r, band_r = closed_loop(fit, Fr, poles, eig_r)[:2]
        better = err_r + 3.0 * band_r < err + 3.0 * band
    except (ValueError, np.linalg.LinAlgError):
        return F, ""
    if not better:
        return F, ""
    return Fr, (f"{name} missed a pole of the fitted model by {err:.1e}, more than its 1-sigma "
                f"band {band:.1e}: the library's robust gain instead")


def refined_target(A0: np.ndarray, B0: np.ndarray, poles: np.ndarray,
                   canonical: Target, fit: Any = None) -> tuple[Target, str]:
    """The reference model in the coordinates of the first estimate (module docstring).

    Parameters
    ----------
    A0, B0 : ndarray
        First estimate of the plant (internal units).
    poles : ndarray
        The prescribed poles (exact).
    canonical : Target
        :meth:`Target.from_poles` for these poles, the fallback.
    fit : ModelFit, optional
        The model (A0, B0) with its covariance (:func:`ddpp_opt.evidence.fit_ls`): for m >= 2
        the eigenstructure is then :func:`least_sensitive_gain`'s.

    Returns
    -------
    (Target, str)
        The target and a short description of how it was built.
    """
    from .backends.numpy_ import model_identity

    n = A0.shape[0]
    if not (np.isfinite(A0).all() and np.isfinite(B0).all()):
        return canonical, "canonical (the first estimate is not finite)"
    scale = max(1.0, float(np.linalg.norm(A0, 2)))
    try:
        if np.all(np.asarray(poles).imag == 0):
            F0, smin = robust_gain(A0, B0, poles)
            how = "robust_gain"
        else:
            F0, smin, how = _tits_yang(A0, B0, poles), np.inf, "place_poles YT"
        if fit is not None:
            F0, weighted = least_sensitive_gain(fit, poles, F0)
            how += ", covariance-weighted" if weighted else ""
        Ad = A0 + B0 @ F0
        full_rank = np.linalg.matrix_rank(B0) == B0.shape[1]
        if full_rank and smin > PBH_TOL and char_poly_error(Ad, poles) <= 1e-9 * scale ** n:
            # controllable: [Ad - s I, B0] = [A0 - s I, B0] [[I, 0], [F0, I]] (robust_gain's
            # PBH value), or checked by the Target
            return (Target.with_poles(Ad, B0, poles, check=not how.startswith("robust_gain"),
                                      free=True),
                    f"refined: A0 + B0 F0 of the least-squares model ({how})")
    except (ValueError, np.linalg.LinAlgError, DDPPError):
        pass
    try:
        T0 = canonical.layout.split(model_identity(A0, B0, canonical))[0]
        if np.linalg.cond(T0) < 1e10:
            Ad = np.linalg.solve(T0, canonical.Ad @ T0)
            Bd = np.linalg.solve(T0, canonical.Bd)
            return (Target.with_poles(Ad, Bd, poles, check=False, free=True),
                    "refined: the canonical form in the least-squares model's coordinates")
    except (np.linalg.LinAlgError, DDPPError):
        pass
    return canonical, "canonical (no usable first estimate)"

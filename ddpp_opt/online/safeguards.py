"""Safeguards of the online estimator, each a small part with its own state and ``reset()``.

:class:`ConditionGuard` holds on singular or ill-conditioned windows (the solvers' verdict).
:class:`InnovationGate` rejects a sample whose one-step prediction error is far beyond its
running RMS (``outlier``: a sensor burst). :class:`HistoryModel` is a least-squares fit of
``[A B]`` (with the offset ``[c A B]``) over a long, exponentially weighted history: the
independent reference of :class:`StabilityCheck` (``check="history"``) and the predictor of the
gate and of dropped samples. The model identified from the same window cannot serve as that
check, since ``eig(A + B F) = eig(A_d)`` holds for it by construction (1.19).
:class:`AutoOffset` decides ``offset="auto"`` by :func:`ddpp_opt.evidence.offset_test`.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import lapack

from .. import evidence

__all__ = ["AutoOffset", "ConditionGuard", "HistoryModel", "InnovationGate", "StabilityCheck",
           "spectral_radius2"]

_EPS = np.finfo(float).eps
_TINY = np.finfo(float).tiny
_GATE_LAMBDA = 0.99  # memory of the innovation gate's running scale (about 100 samples)
_GATE_MIN = 25  # accepted samples before the gate acts
_GATE_PATIENCE = 100  # outliers in a row after which the gate restarts
_HIST_EARLY = 100  # samples folded one at a time into the history model, ...
_HIST_BATCH = 10  # ... then in batches of this many (the reference model is that old at most)


def spectral_radius2(M: np.ndarray) -> float:
    """Squared spectral radius (2.21) of a small matrix (or of its transpose)."""
    wr, wi = lapack.dgeev(M, compute_vl=0, compute_vr=0)[:2]
    return max(a * a + b * b for a, b in zip(wr.tolist(), wi.tolist()))


class ConditionGuard:
    """The hold on singular and ill-conditioned windows: ``singular`` for a reciprocal condition
    estimate below ``p eps`` (the floating-point reading of ``rank(X) == n N`` in Algorithm 1,
    (4.1)), ``ill_conditioned`` for ``cond > cond_max`` (stateless)."""

    def __init__(self, p: int, cond_max: float) -> None:
        self.cond_max = cond_max
        self._tiny = p * _EPS

    def reset(self) -> None:
        """Stateless."""

    def verdict(self, rcond: float) -> str:
        """``"singular"``, ``"ill_conditioned"`` or ``""`` for a reciprocal condition estimate."""
        if not rcond > self._tiny:
            return "singular"
        return "ill_conditioned" if rcond * self.cond_max < 1.0 else ""


class InnovationGate:
    """Is the one-step prediction error ``e = x(k) - x_hat(k)`` beyond ``gate`` running RMS
    values in some channel (exponentially weighted over the accepted samples, with a clipped,
    robust update)? After 100 outliers in a row the gate restarts (the plant changed). Plain
    floats: faster than numpy calls for a few channels."""

    def __init__(self, n: int, gate: float) -> None:
        self.n, self.gate = n, gate
        self._g2 = gate * gate
        self.reset()

    def reset(self) -> None:
        """Forget the running scale."""
        self._s2 = [0.0] * self.n  # running mean square prediction error per channel
        self._count = 0
        self._run = 0  # outliers in a row

    def outlier(self, xk: np.ndarray, x_hat: np.ndarray) -> bool:
        """True for an outlier (not to be used for identification); else fold ``e`` in."""
        e2 = [v * v for v in (xk - x_hat).tolist()]
        s2, g2 = self._s2, self._g2
        restart = self._count == 0 or self._run >= _GATE_PATIENCE
        if not restart and self._count >= _GATE_MIN:
            for a, s, x in zip(e2, s2, xk.tolist()):
                if a > g2 * s + 1e-16 * x * x:  # (floor: rounding errors of exact data)
                    self._run += 1
                    return True
        if restart:
            self._s2 = [a + _TINY for a in e2]
            self._count = 0
        else:
            lam = _GATE_LAMBDA
            self._s2 = [lam * s + (1.0 - lam) * min(a, g2 * s) + _TINY for a, s in zip(e2, s2)]
        self._count += 1
        self._run = 0
        return False


class HistoryModel:
    """Exponentially weighted least-squares fit ``theta = [(c) A B]^T`` of the transitions.

    ``R_h <- qr([lambda_h^(b/2) R_h; weighted rows])``, one sample at a time for the first 100
    samples, then in batches of 10 (one QR per batch); :attr:`theta` is refreshed after each
    fold (None before ``n + m (+ 1)`` samples or for a numerically singular fit).
    """

    def __init__(self, n: int, m: int, o: int, lam: float) -> None:
        self.n, self.m, self.o = n, m, o
        b, q = _HIST_BATCH, 2 * n + m + o  # rows [1, z] with the offset: an affine model
        self._q = q
        self._stack = np.zeros((q + b, q))  # [lambda_h^(b/2) R_h; weighted new rows]
        self._mask = {1: math.sqrt(lam) * np.triu(np.ones((q, q))),
                      b: math.sqrt(lam ** b) * np.triu(np.ones((q, q)))}
        self._weight = np.sqrt(lam ** np.arange(b - 1, -1, -1.0))[:, None]  # by age
        self._triu = np.triu(np.ones((q, q)))
        self.reset()

    def reset(self) -> None:
        """Forget the history."""
        self._count = 0
        self._pos = 0
        self._R: np.ndarray | None = None
        self.theta: np.ndarray | None = None  # last [(c) A_ref B_ref]^T
        self._stack[:] = 0.0

    def add(self, z: np.ndarray) -> None:
        """Fold a transition in (the fit is refreshed when a batch is complete)."""
        q, o = self._q, self.o
        S = self._stack
        S[q + self._pos, :o] = 1.0
        S[q + self._pos, o:] = z
        self._pos += 1
        self._count += 1
        b = 1 if self._count <= _HIST_EARLY else _HIST_BATCH
        if self._pos < b:
            return
        S[q: q + b] *= self._weight[-b:]
        if self._R is not None:
            np.multiply(self._R[:q], self._mask[b], out=S[:q])
        self._R = lapack.dgeqrf(S[: q + b])[0]
        self._pos = 0
        self.theta = self._fit()

    def _fit(self) -> np.ndarray | None:
        n, m = self.n, self.m
        r = n + m + self.o  # with the offset: [c A B]^T, the constant first
        if self._count < r:
            return None
        assert self._R is not None  # rows were added
        R11 = self._R[:r, :r]
        if not lapack.dtrcon(R11, norm="1")[0] > r * _EPS:
            return None
        Ri = np.multiply(lapack.dtrtri(R11)[0], self._triu[:r, :r])
        return Ri @ self._R[:r, r: self._q]  # least squares [(c) A B]^T

    def predict(self, z: np.ndarray) -> np.ndarray | None:
        """``x_hat = A x(k-1) + B u(k-1) (+ c)`` from ``z[:n+m]``, None without a fit."""
        theta = self.theta
        if theta is None:
            return None
        o = self.o
        return z[: self.n + self.m] @ theta[o:] + (theta[0] if o else 0.0)


class StabilityCheck:
    """The independent check of a new gain: accept F when ``rho(A_ref + B_ref F) < rho_max``
    (2.21), or when it is better than the gain in use (so that a poor reference model or a
    tight ``rho_max`` cannot freeze an unstable initial gain such as F(0) = 0).

    The reference ``[A_ref B_ref]^T`` comes from a :class:`HistoryModel` (``check="history"``)
    or is the previously accepted model (``check="previous"``, ``history=None``).
    """

    def __init__(self, n: int, rho_max: float, history: HistoryModel | None = None) -> None:
        self.n, self.history = n, history
        self._rho2_max = rho_max ** 2

    def reset(self) -> None:
        """Stateless (the history model is reset by its owner)."""

    def stable(self, F: np.ndarray, F_now: np.ndarray, A: np.ndarray, B: np.ndarray,
               has_model: bool) -> bool:
        """Accept the new gain F (``F_now``, ``A``, ``B``: the gain and model in use)?"""
        if self.history is not None:
            theta = self.history.theta
            if theta is None:
                return True
            theta = theta[self.history.o:]  # (drop the constant of the affine model)
        elif has_model:
            theta = np.vstack([A.T, B.T])
        else:
            return True
        n = self.n
        rho2 = spectral_radius2(theta[:n] + F.T @ theta[n:])  # (A + B F)^T = A^T + F^T B^T
        return rho2 < self._rho2_max or rho2 < spectral_radius2(theta[:n] + F_now.T @ theta[n:])


class AutoOffset:
    """``offset="auto"``: keep the last consecutive transitions and decide whether to fit the
    constant by :func:`ddpp_opt.evidence.offset_test` on them, first after ``W0`` transitions,
    then every ``W`` (the memory of the estimator)."""

    def __init__(self, n: int, m: int, W0: int, W: int) -> None:
        self.n, self.m, self.W0, self.W = n, m, W0, W
        self._raw = np.zeros((W, 2 * n + m))
        self.reset()

    def reset(self) -> None:
        """Undecided again; the constant not fitted."""
        self._count = 0  # consecutive finite transitions seen
        self.use_c = False
        self.note = "auto: undecided"

    def interrupt(self) -> None:
        """A non-finite sample: the Wald test needs consecutive samples."""
        self._count = 0

    def update(self, z: np.ndarray, k: int) -> bool:
        """Store ``z``; True when the decision changed (the solver restarts its warm start)."""
        n, m = self.n, self.m
        W0, W = self.W0, self.W
        self._raw[self._count % W] = z
        self._count += 1
        t = self._count
        if t != W0 and t % W:
            return False
        rows = self._raw[:t] if t < W else np.roll(self._raw, -(t % W), axis=0)
        X0 = np.vstack([rows[:, :n], rows[-1:, n + m:]]).T  # x(j) ... x(j + N)
        use, stat = evidence.offset_test(X0, rows[:, n: n + m].T)
        self.note = (f"auto (k = {k}, last {rows.shape[0]} samples): Wald statistic "
                     f"{stat:.3g} for c = 0: {'fitted' if use else 'not fitted'}")
        changed = use != self.use_c
        self.use_c = use
        return changed

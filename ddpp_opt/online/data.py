"""Data accumulators of the online estimator: the window of transitions and its factor.

A transition ``z_j = [x(j); u(j); x(j+1)]`` contributes the n rows ``z_j^T L_i`` (i = 1 ... n)
to ``[X U]`` of (1.17)-(1.18), with fixed matrices ``L_i`` (:class:`RowMap`, built once from
``(A_d, B_d)`` and :func:`ddpp_opt.identity.selection_matrices`). So ``[X U] = Z L`` for the
window's rows Z (rows permuted), and the R factor of ``[X U]`` follows from the
``(2n+m) x (2n+m)`` R factor of the window: ``R = qr(qr(Z) L)``.

Each accumulator is one small stateful part with ``reset()``, ``add(z)`` and ``ready(use_c)``,
and hands the solver its system: :class:`SquareWindow` the square ``[X U]`` of Algorithm 1
(4.2), :class:`SlidingWindow` and :class:`Forgetting` the R factor of ``[X U]`` (3.7)-(3.8).
Their ``Centred*`` counterparts serve the offset: they keep ``[1, z_j]`` instead: with ``[1, Z]
= Q R_a``, ``R_a[1:, 1:]`` is the factor of the (weighted) centred Z and ``R_a[0, 1:] / R_a[0,
0]`` the (weighted) mean :attr:`zbar` (Frisch-Waugh-Lovell, see :mod:`ddpp_opt.online`).
:class:`Prefilter` is the moving average (3.11) in front of any of them.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.linalg import lapack

from ..identity import selection_matrices
from ..target import Target

__all__ = ["CentredForgetting", "CentredSlidingWindow", "CentredSquareWindow", "Forgetting",
           "Prefilter", "RowMap", "SlidingWindow", "SquareWindow"]


class RowMap:
    """``L = [L_1 ... L_n]`` of shape ``(2n+m, n (p+1))``: row ``(i, j)`` of ``[X U]``
    (1.17)-(1.18) is ``z_j^T L_i`` for ``z_j = [x(j); u(j); x(j+1)]``.

    ``(Z L).reshape(-1, p + 1)`` holds the rows of ``[X U]`` for the samples (rows) of Z,
    ordered ``(j, i)`` instead of the ``(i, j)`` of the Kronecker form (a row permutation, which
    changes no solution and no condition number). ``rows`` writes into a preallocated block.
    """

    def __init__(self, target: Target, max_rows: int) -> None:
        n, m = target.n, target.m
        p = target.layout.p0
        S1, S2 = selection_matrices(np.asarray(target.Ad), np.asarray(target.Bd))  # (1.13)
        L = np.zeros((n, 2 * n + m, p + 1))
        for i in range(n):
            for a in range(n + m):
                for b in range(n):
                    L[i, b, a * n + b] = S2[i, a]  # X0 P2 = x(j)
                    L[i, n + m + b, a * n + b] = S1[i, a]  # X0 P1 = x(j+1)
            L[i, n: n + m, p] = target.Bd[i]  # U = (B_d kron U0^T) vec I_m
        self.L = L.transpose(1, 0, 2).reshape(2 * n + m, n * (p + 1)).copy()
        self.p = p
        self._out = np.zeros((max(1, max_rows), n * (p + 1)))

    def rows(self, Z: np.ndarray) -> np.ndarray:
        """The rows ``Z L`` of ``[X U]``, shape ``(n r, p + 1)`` for the r rows of Z."""
        return np.matmul(Z, self.L, out=self._out[: Z.shape[0]]).reshape(-1, self.p + 1)

    def factor(self, Z: np.ndarray) -> np.ndarray:
        """The R factor of ``[X U] = Z L`` (upper triangle of ``dgeqrf``; below it is junk)."""
        return lapack.dgeqrf(self.rows(Z))[0]


class Prefilter:
    """Moving average (3.11) of the last M transitions (a linear combination of transitions
    satisfies the identity (1.15) as well)."""

    def __init__(self, q: int, M: int) -> None:
        self.M = M
        self._buf = np.zeros((M, q))
        self._w = np.full(M, 1.0 / M)
        self.reset()

    def reset(self) -> None:
        """Forget the stored transitions."""
        self._count = 0

    def update(self, z: np.ndarray) -> np.ndarray | None:
        """Store ``z``; the mean of the last M transitions, or None while fewer were seen."""
        self._buf[self._count % self.M] = z
        self._count += 1
        return None if self._count < self.M else self._w @ self._buf


class _Accumulator:
    """Common state: the row map, the transition count and the mean of the last solve."""

    square = False  # whether :meth:`system` returns the square [X U] (else its R factor)
    o = 0  # 1: the rows carry a leading one (the offset; centred solves)

    def __init__(self, target: Target, rows: RowMap) -> None:
        self.n, self.m = target.n, target.m
        self.q, self.p = 2 * target.n + target.m, rows.p
        self.map = rows
        self.count = 0
        self.zbar = np.zeros(self.q)

    def reset(self) -> None:
        """Forget all data."""
        self.count = 0
        self.zbar = np.zeros(self.q)

    def ready(self, use_c: bool) -> bool:
        """True when the data determine the identity (n + m transitions, one more with the
        constant fitted)."""
        return self.count >= self.n + self.m + int(use_c)


class _Centred(_Accumulator):
    """Accumulators with the offset: they keep ``[1, z_j]`` and centre each solve."""

    o = 1

    def __init__(self, target: Target, rows: RowMap, *args: Any) -> None:
        super().__init__(target, rows, *args)
        self._triu_a = np.triu(np.ones((self.q + 1, self.q + 1)))
        self._Rab = np.zeros((self.q + 1, self.q + 1))  # R_a of the current solve

    def _centre(self, Ra: np.ndarray, use_c: bool) -> np.ndarray:
        """From the factor ``R_a`` of ``[1, Z]``: set :attr:`zbar`, return the factor of the
        centred Z (``use_c``) or of Z (the whole ``R_a[:, 1:]``)."""
        Ra = np.multiply(Ra, self._triu_a[: Ra.shape[0]], out=self._Rab[: Ra.shape[0]])
        self.zbar = Ra[0, 1:] / Ra[0, 0]
        return Ra[1:, 1:] if use_c else Ra[:, 1:]


class _Ring(_Accumulator):
    """A ring buffer of the last N rows ``z_j`` (``[1, z_j]`` with the offset), any order."""

    def __init__(self, target: Target, rows: RowMap, N: int) -> None:
        super().__init__(target, rows)
        self.N = N
        self.ring = np.zeros((N, self.q + self.o))
        self._pos = 0

    def reset(self) -> None:
        """Forget all data."""
        super().reset()
        self._pos = 0
        self.ring[:] = 0.0

    def add(self, z: np.ndarray) -> None:
        """Store one transition (overwriting the oldest)."""
        if self.o:
            self.ring[self._pos, 0] = 1.0
            self.ring[self._pos, 1:] = z
        else:
            self.ring[self._pos] = z
        self._pos = (self._pos + 1) % self.N
        self.count += 1


class SquareWindow(_Ring):
    """Algorithm 1's square window: the last ``N = n + m`` transitions, so that X of (1.17) is
    square; :meth:`system` is ``[X U]`` (rows permuted)."""

    square = True

    def __init__(self, target: Target, rows: RowMap) -> None:
        super().__init__(target, rows, target.n + target.m + self.o)

    def system(self, use_c: bool) -> np.ndarray:
        """The square ``[X U]``, ``p x (p + 1)``."""
        return self.map.rows(self.ring)


class CentredSquareWindow(_Centred, SquareWindow):
    """Algorithm 1's square window with the offset: ``N = n + m + 1`` transitions, whose
    centred rows (the last n + m rows of the factor of ``[1, Z]``) give the square system;
    while ``offset="auto"`` has not fitted the constant, the newest n + m transitions."""

    def system(self, use_c: bool) -> np.ndarray:
        """The square ``[X U]``, ``p x (p + 1)``."""
        if use_c:  # the last n + m rows of the factor of [1, Z] span the centred rows
            return self.map.rows(self._centre(lapack.dgeqrf(self.ring)[0], True))
        N = self.N  # offset "auto", not fitted: Algorithm 1 on the newest n + m transitions
        keep = (np.arange(min(self.count, N)) + (self._pos if self.count >= N else 0)) % N
        return self.map.rows(self.ring[keep[-(self.n + self.m):], 1:])


class SlidingWindow(_Ring):
    """A sliding window of the last N transitions; :meth:`system` is the R factor of
    ``[X U]``, through the factor of the window when it has more than ``2n + m`` rows."""

    def __init__(self, target: Target, rows: RowMap, N: int) -> None:
        super().__init__(target, rows, N)
        self._triu = np.triu(np.ones((self.q, self.q)))
        self._Rz = np.zeros((self.q, self.q))

    def system(self, use_c: bool) -> np.ndarray:
        """The R factor of ``[X U]`` (upper triangle of ``dgeqrf``)."""
        Z = self.ring[: min(self.count, self.N)]
        if Z.shape[0] > self.q:  # compress the window to its R factor first
            r = self.q
            Z = np.multiply(lapack.dgeqrf(Z)[0][:r], self._triu[:r], out=self._Rz[:r])
        return self.map.factor(Z)  # same R as [X U]


class CentredSlidingWindow(_Centred, SlidingWindow):
    """A sliding window with the offset: :meth:`system` is the R factor of the centred
    ``[X U]`` (of ``[X U]`` while ``offset="auto"`` has not fitted the constant)."""

    def system(self, use_c: bool) -> np.ndarray:
        """The R factor of ``[X U]`` (upper triangle of ``dgeqrf``)."""
        Z = self.ring[: min(self.count, self.N)]
        return self.map.factor(self._centre(lapack.dgeqrf(Z)[0][: self.q + 1], use_c))


class Forgetting(_Accumulator):
    """Exponential forgetting with factor lambda: the R factor of the weighted ``[X U]`` updated
    by one QR of ``[sqrt(lambda) R; z^T L]`` per transition (weights ``lambda^(k-j)``)."""

    def __init__(self, target: Target, rows: RowMap, lam: float) -> None:
        super().__init__(target, rows)
        self.lam = lam
        p = self.p
        self._stack = np.zeros((p + 1 + self.n, p + 1))  # [sqrt(lambda) R; new rows]
        self._rows_z = self._stack[p + 1:].reshape(-1)  # a view
        self._mask = math.sqrt(lam) * np.triu(np.ones((p + 1, p + 1)))
        self._L = rows.L
        self.reset()

    def reset(self) -> None:
        """Forget all data."""
        super().reset()
        self._R: np.ndarray | None = None  # R factor of [X U]
        self._stack[:] = 0.0

    def add(self, z: np.ndarray) -> None:
        """Fold one transition into the factor: its rows of ``[X U]`` appended to
        ``sqrt(lambda) R``; the QR restores the triangle."""
        S = self._stack
        if self._R is not None:
            np.multiply(self._R[: self.p + 1], self._mask, out=S[: self.p + 1])
        np.dot(z, self._L, out=self._rows_z)  # the n new rows of [X U]
        self._R = lapack.dgeqrf(S)[0]
        self.count += 1

    def system(self, use_c: bool) -> np.ndarray:
        """The R factor of the weighted ``[X U]``."""
        assert self._R is not None  # set by add
        return self._R


class CentredForgetting(_Centred):
    """Exponential forgetting with the offset: the factor ``R_a`` of the weighted ``[1, Z]``
    updated by one QR of ``[sqrt(lambda) R_a; 1, z^T]`` per transition; :meth:`system` maps
    the factor of the weighted centred Z (exponentially weighted means) to that of ``[X U]``."""

    def __init__(self, target: Target, rows: RowMap, lam: float) -> None:
        super().__init__(target, rows)
        self.lam = lam
        q = self.q
        self._stack = np.zeros((q + 2, q + 1))  # [sqrt(lambda) R_a; 1, z]
        self._mask = math.sqrt(lam) * np.triu(np.ones((q + 1, q + 1)))
        self.reset()

    def reset(self) -> None:
        """Forget all data."""
        super().reset()
        self._Ra: np.ndarray | None = None  # R factor of [1, z]
        self._stack[:] = 0.0

    def add(self, z: np.ndarray) -> None:
        """Fold one transition in: ``R_a <- qr([sqrt(lambda) R_a; 1, z])``."""
        S, q = self._stack, self.q
        if self._Ra is not None:
            np.multiply(self._Ra[: q + 1], self._mask, out=S[: q + 1])
        S[q + 1, 0] = 1.0
        S[q + 1, 1:] = z
        self._Ra = lapack.dgeqrf(S)[0]
        self.count += 1

    def system(self, use_c: bool) -> np.ndarray:
        """The R factor of the weighted (centred, with ``use_c``) ``[X U]``."""
        assert self._Ra is not None  # set by add
        return self.map.factor(self._centre(self._Ra[: self.q + 1], use_c))

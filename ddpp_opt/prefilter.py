"""FIR prefilter Phi of (3.11), applied to the data blocks as in (3.12)-(3.13) and (3.20)-(3.21)."""

from __future__ import annotations

import numpy as np

from .validate import as_int

__all__ = ["apply_prefilter", "fir_matrix"]


def fir_matrix(N: int, M: int) -> np.ndarray:
    """The moving-average matrix Phi of (3.11), shape ``N x (N - M + 1)``.

    Column ``j`` holds ``1/M`` in rows ``j ... j + M - 1``, so ``Y @ Phi`` averages ``M``
    consecutive samples of every row of ``Y``: an M-th order FIR filter.

    Raises
    ------
    InvalidParameterError
        ``N < 1`` or ``M`` outside ``[1, N]``.
    """
    N = as_int("N", N, lo=1)
    M = as_int("prefilter", M, lo=1, hi=N)
    Phi = np.zeros((N, N - M + 1))
    for j in range(N - M + 1):
        Phi[j : j + M, j] = 1.0 / M
    return Phi


def apply_prefilter(Y: np.ndarray, M: int) -> np.ndarray:
    """Return ``Y @ Phi`` for the Phi of (3.11) without forming Phi (a running mean).

    Parameters
    ----------
    Y : ndarray, shape (r, N)
        A data block (rows are channels, columns samples).
    M : int
        Filter order, ``1 <= M <= N``.
    """
    N = Y.shape[1]
    M = as_int("prefilter", M, lo=1, hi=N)
    c = np.cumsum(np.pad(Y, ((0, 0), (1, 0))), axis=1)
    return (c[:, M:] - c[:, :-M]) / M

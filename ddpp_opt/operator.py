"""The identity (1.17)-(1.18) without forming the ``n N x p`` matrix X: the residual
``U - [X C] eta`` and its adjoint from the data blocks (O(n^2 N) per product), and the Gram
matrix of ``[X C U]`` from the n x n data Gram blocks."""

from __future__ import annotations

import numpy as np

from .identity import coupling_bases, selection_matrices
from .target import Target

__all__ = ["gradient", "gram_parts", "residual_matrix", "structured_gram"]


def residual_matrix(eta: np.ndarray, blocks: tuple[np.ndarray, np.ndarray, np.ndarray],
                    target: Target) -> np.ndarray:
    """``U - [X C] eta`` of (1.17)-(1.18) as an n x N matrix (rows i of the row blocks, in the
    row order of :func:`~ddpp_opt.identity.kron_system`), without forming X.

    With ``eta = [vec_r(H); vec_r(Z)]``, H of shape (n + m, n), (1.17) reads
    ``X vec_r(H) = vec_r(S1 H Y1 + S2 H Y0)`` and the input-coupling columns
    ``C vec_r(Z) = -vec_r(B_d L Z S^T U0)`` (:func:`~ddpp_opt.identity.coupling_columns`).
    """
    Y1, Y0, U0 = blocks
    n, m = target.n, target.m
    S1, S2 = selection_matrices(target.Ad, target.Bd)
    H = eta[: (n + m) * n].reshape(n + m, n)
    E = target.Bd @ U0 - H[:n] @ Y1 - (S2 @ H) @ Y0
    L, Sc = coupling_bases(target)
    if L.shape[1] * Sc.shape[1]:
        Z = eta[(n + m) * n:].reshape(L.shape[1], Sc.shape[1])
        E += (target.Bd @ L) @ Z @ (Sc.T @ U0)
    return E


def gradient(E: np.ndarray, blocks: tuple[np.ndarray, np.ndarray, np.ndarray],
             target: Target) -> np.ndarray:
    """``[X C]^T vec_r(E)`` for an n x N matrix E (the adjoint of :func:`residual_matrix`'s
    operator): ``vec_r(S1^T E Y1^T + S2^T E Y0^T)`` and ``-vec_r(L^T B_d^T E U0^T S)``."""
    Y1, Y0, U0 = blocks
    n = target.n
    S1, S2 = selection_matrices(target.Ad, target.Bd)
    g = S2.T @ (E @ Y0.T)
    g[:n] += E @ Y1.T
    L, Sc = coupling_bases(target)
    if not L.shape[1] * Sc.shape[1]:
        return g.ravel()
    gz = -((target.Bd @ L).T @ E @ (U0.T @ Sc))
    return np.concatenate([g.ravel(), gz.ravel()])


def structured_gram(Y1: np.ndarray, Y0: np.ndarray, U0: np.ndarray, target: Target
                    ) -> np.ndarray:
    """``[X C U]^T [X C U]`` from the n x n data Gram blocks, without forming X (1.17).

    With ``S1 = [I 0]``, ``S2 = [-A_d B_d]`` (1.13) and ``G_ab = Y_a Y_b^T``:
    ``X^T X = S1^T S1 kron G11 + S1^T S2 kron G10 + S2^T S1 kron G01 + S2^T S2 kron G00``,
    ``X^T U = vec_r(S1^T B_d (Y1 U0^T)^T + S2^T B_d (Y0 U0^T)^T)``,
    ``U^T U = trace(B_d U0 U0^T B_d^T)``, and likewise for the input-coupling columns C.
    Cost O(N (2n + m)^2) + O(p^2); the normal-equations path squares the condition number.
    The parts, with ``[X C]^T [X C]`` in its own contiguous array (for an in-place Cholesky):
    :func:`gram_parts`.
    """
    K, g, gamma = gram_parts(Y1, Y0, U0, target)
    p = K.shape[0]
    out = np.empty((p + 1, p + 1))
    out[:p, :p], out[:p, p], out[p, :p], out[p, p] = K, g, g, gamma
    return out


def gram_parts(Y1: np.ndarray, Y0: np.ndarray, U0: np.ndarray, target: Target
               ) -> tuple[np.ndarray, np.ndarray, float]:
    """``([X C]^T [X C], [X C]^T U, U^T U)`` of :func:`structured_gram`; the first is a new
    C-contiguous array, symmetric up to rounding, so its (Fortran-ordered) transpose can be
    factored in place."""
    from scipy.linalg import blas

    n, m = target.n, target.m
    Bd = target.Bd
    W = np.vstack([Y1, Y0, U0])
    Z = blas.dsyrk(1.0, W)  # upper triangle of W W^T (SciPy's BLAS: see _r_factor)
    Z = np.triu(Z) + np.triu(Z, 1).T
    Y, H, Guu = Z[: 2 * n, : 2 * n], Z[: 2 * n, 2 * n:], Z[2 * n:, 2 * n:]
    G = Y.reshape(2, n, 2, n).transpose(0, 2, 1, 3)  # G[s, t] = Y_s Y_t^T (1 = Y1, 0 = Y0)
    S = np.stack(selection_matrices(target.Ad, Bd))
    L, Sc = coupling_bases(target)
    p0, d = (n + m) * n, L.shape[1] * Sc.shape[1]
    K, g = np.empty((p0 + d, p0 + d)), np.empty(p0 + d)
    # X^T X = sum_st (S_s^T S_t) kron G_st: for each (j, a) the (k, b) row block is
    # (S^T S)[j, k, st] @ G[st, a, b], one batched product written into the (j, a, k, b) view
    # of the block (einsum's path took 1.8 ms against 0.14 at n = 20, m = 4)
    SS = np.einsum("sij,tik->jkst", S, S).reshape(n + m, n + m, 4)
    np.matmul(SS[:, None], G.reshape(4, n, n).transpose(1, 0, 2)[None],
              out=K[:p0, :p0].reshape(n + m, n, n + m, n))
    SB = np.einsum("sij,ik->sjk", S, Bd)  # S_s^T B_d
    g[:p0] = np.einsum("sjk,sak->ja", SB, H.reshape(2, n, m)).ravel()
    gamma = float(np.trace(Bd @ Guu @ Bd.T))
    if d:
        BL = Bd @ L
        SBL = np.einsum("sij,ik->sjk", S, BL)
        HS = H.reshape(2, n, m) @ Sc
        K[:p0, p0:] = -np.einsum("sjc,sae->jace", SBL, HS).reshape(p0, d)
        K[p0:, p0:] = np.kron(BL.T @ BL, Sc.T @ Guu @ Sc)
        g[p0:] = -(BL.T @ Bd @ Guu @ Sc).ravel()
        K[p0:, :p0] = K[:p0, p0:].T
    return K, g, gamma

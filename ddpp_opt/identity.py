"""The pole-placement identity (1.8)-(1.19) as a linear regression problem.

From the window ``X0 = [x0(i) ... x0(i+N)]``, ``U0 = [u0(i) ... u0(i+N-1)]`` (1.9)-(1.10) write
``Y1 = X0 P1`` (the shifted states) and ``Y0 = X0 P2`` (1.11). The identity (1.8),
``T Y1 = A_d T Y0 + B_d U0 - B_d F Y0``, is linear in ``eta = [t_1 ... t_n f_1 ... f_m]^T``
(1.16) (the rows of T and F stacked): ``X eta = U`` with X and U of (1.17)-(1.18).

Multi-input extension (beyond the dissertation, which treats m = 1). The identity forces
``T B = B_d`` and ``T (A + B F) T^-1 = A_d``. When the controllability indices are unequal
(``n = q m + r`` with ``0 < r < m``, e.g. n = 3, m = 2) the pairs reachable from (A_d, B_d) by
such (T, F) form a set of codimension ``d = r (m - r)``: the subspace of inputs with the shorter
chains is an invariant, so a generic plant has *no* exact solution for any fixed B_d. The
library therefore lets the reference input be ``B_d W`` with ``W = I + L Z S^T`` (S spans the
target's short-chain inputs, L its complement, Z is r x (m - r)): ``d`` extra unknowns appended to
eta (:func:`coupling_columns`). Then ``T B = B_d W``, ``F = W^-1 F~`` and eig(A + B F) = eig(A_d)
still hold, and for m = 1 or equal indices nothing changes. The exact solutions then form an
affine family of dimension ``d`` (the stabilizer of the pair under this group,
:func:`family_dim`); every member with nonsingular T places the poles exactly and yields the same
(A, B), but their conditioning differs, so the formulations pick the member with the
best-conditioned T (:func:`best_member`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, TypeVar

import numpy as np
import scipy.optimize

from .errors import DimensionError, RankDeficientError
from .prefilter import apply_prefilter
from .target import Target, coupling_bases, family_dim
from .terms import centred, step_names, term_rows
from .validate import as_int, check_choice, offset_level
from .window_qr import _r_factor

__all__ = [
    "IdentityProblem",
    "best_member",
    "coupling_bases",
    "coupling_columns",
    "data_rank",
    "family_dim",
    "kron_system",
    "selection_matrices",
    "recover",
    "compress",
    "STRUCTURES",
]

STRUCTURES = ("auto", "dense", "compressed", "normal")
"""How :attr:`IdentityProblem.R` is computed (see there)."""
AUTO_COMPRESS_ENTRIES = 100_000
"""``structure="auto"`` compresses above this many entries of the explicit ``[X U]``. Measured
(docs/benchmarks.md): the compressed QR is faster from about 10^4 entries and 3-30x faster from
10^5 (n = 8, m = 2, N = 1000: 0.33 against 8.9 ms), but on ill-conditioned noiseless data it
loses up to one digit against the dense QR (pole error 1.1e-8 against 1.2e-9 on a random
n = 8, m = 2 plant), so below 10^5 entries, where the dense QR costs at most about 1.5 ms, the
dense one is kept."""
NORMAL_RCOND_MIN = 1e-5
"""``structure="normal"`` falls back to the compressed QR when the Cholesky factor's reciprocal
condition estimate (LAPACK ``dtrcon``) is below this."""
COMPRESS_CHUNK = 4096
_V = TypeVar("_V")


def selection_matrices(Ad: np.ndarray, Bd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``S1 = [I_n 0]`` and ``S2 = [-A_d B_d]`` of (1.13), each n x (n + m).

    The identity (1.8) reads ``(S1 kron Y1^T + S2 kron Y0^T) eta = U`` (1.17); the one
    construction of S1 and S2 that :func:`kron_system`, the operators of
    :mod:`ddpp_opt.operator` and the online estimator's row maps share.
    """
    n, m = Bd.shape
    return np.hstack([np.eye(n), np.zeros((n, m))]), np.hstack([-Ad, Bd])


def kron_system(
    Y1: np.ndarray, Y0: np.ndarray, U0: np.ndarray, Ad: np.ndarray, Bd: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Build the regression matrix (1.17) and vector (1.18) exactly as printed.

    ``X = S1 kron (X0 P1)^T + S2 kron (X0 P2)^T`` with ``S1 = [I_n 0]``, ``S2 = [-A_d B_d]``
    (1.13), and ``U = (B_d kron U0^T) vec(I_m)``.

    Parameters
    ----------
    Y1, Y0 : ndarray, shape (n, N)
        ``X0 P1`` and ``X0 P2`` (possibly prefiltered, (3.13)).
    U0 : ndarray, shape (m, N)
    Ad, Bd : ndarray
        The reference model.

    Returns
    -------
    X : ndarray, shape (n N, (n + m) n)
    U : ndarray, shape (n N,)
    """
    m = Bd.shape[1]
    S1, S2 = selection_matrices(Ad, Bd)
    X = np.kron(S1, Y1.T) + np.kron(S2, Y0.T)
    U = np.kron(Bd, U0.T) @ np.eye(m).reshape(-1, order="F")
    return X, U


def coupling_columns(U0: np.ndarray, target: Target) -> np.ndarray:
    """Columns of the input-coupling unknowns ``Z`` (one per entry, row-major), nN x d.

    The identity with reference input ``B_d W`` and ``W = I + L Z S^T`` reads
    ``X eta - vec(B_d L Z S^T U0) = U``; the column of ``Z[a, b]`` is
    ``-vec(B_d L[:, a] (S[:, b]^T U0))`` in the row order of (1.17).
    """
    L, S = coupling_bases(target)
    cols = [-np.outer(target.Bd @ L[:, a], np.einsum("i,ik->k", S[:, b], U0)).ravel()
            for a in range(L.shape[1]) for b in range(S.shape[1])]
    return np.column_stack(cols) if cols else np.zeros((target.n * U0.shape[1], 0))


def recover(eta: np.ndarray, target: Target) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                      np.ndarray, np.ndarray]:
    """Split eta into T, F (1.14), (1.16) and recover the model (1.19).

    ``A = T^-1 (A_d T - B_d F~)``, ``B = T^-1 B_d W``, ``F = W^-1 F~`` where ``W = I`` unless
    eta carries input-coupling unknowns (multi-input, unequal indices; see the module
    docstring). Solved with ``numpy.linalg.solve``; the caller checks ``cond(T)`` first.

    Returns
    -------
    T, F, A, B, W : ndarray
    """
    n, m = target.n, target.m
    T, Ft, Z = target.layout.split(eta)
    L, S = coupling_bases(target)
    LZS = L @ Z @ S.T
    W = np.eye(m) + LZS
    F = Ft - LZS @ Ft  # W^-1 = I - L Z S^T because S^T L = 0
    AB = np.linalg.solve(T, np.hstack([target.Ad @ T - target.Bd @ Ft, target.Bd @ W]))
    return T, F, AB[:, :n], AB[:, n:], W


def compress(Y1: np.ndarray, Y0: np.ndarray, U0: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Replace the N samples by r = 2n + m pseudo-samples with the same Gram matrix.

    With the thin QR ``[Y1; Y0; U0]^T = Q R_w``, every row block of ``[X U]`` (1.17)-(1.18) is
    ``Q`` times the same block built from ``R_w^T``, so ``[X U] = (I_n kron Q) [X~ U~]``:
    ``[X U]`` and ``[X~ U~]`` share their R factor, singular values and right singular vectors,
    i.e. every LS / TLS / ridge solution, while ``X~`` has ``n r`` rows instead of ``n N``.
    The rows of the stacked blocks are scaled to unit norm for the QR (and scaled back), which
    keeps channels of very different magnitude accurate; the QR runs over chunks of
    ``COMPRESS_CHUNK`` samples (each chunk stacked under the previous R), so the cost is
    O(N r^2) with cache-sized working memory.
    """
    n = Y1.shape[0]
    W = np.vstack([Y1, Y0, U0])
    norms = np.linalg.norm(W, axis=1)
    d = np.where(norms > 0, norms, 1.0)[:, None]
    R: np.ndarray = np.zeros((0, W.shape[0]))
    for k in range(0, W.shape[1], COMPRESS_CHUNK):  # streaming (TSQR-like): O(N r^2), cache-sized
        R = _r_factor(np.vstack([R, (W[:, k: k + COMPRESS_CHUNK] / d).T]))
    Wc = R.T * d
    return Wc[:n], Wc[n: 2 * n], Wc[2 * n:]


def _system_matrix(Y1: np.ndarray, Y0: np.ndarray, U0: np.ndarray, target: Target
                   ) -> np.ndarray:
    """``[X C U]`` (1.17)-(1.18) with the coupling columns, written into one Fortran array.

    The Kronecker blocks ``S1[i, j] Y1^T + S2[i, j] Y0^T`` are filled by one ``einsum`` into a
    view of the result, so no full-size temporaries are made (issue 7: memory).
    """
    n, m = target.n, target.m
    N = Y1.shape[1]
    C = coupling_columns(U0, target)
    p0, d = (n + m) * n, C.shape[1]
    M = np.empty((n * N, p0 + d + 1), order="F")
    S = np.stack(selection_matrices(target.Ad, target.Bd))
    # row i N + k, column j n + a: a view [k, i, a, j] of the first p0 (contiguous) columns
    view = M[:, :p0].reshape((N, n, n, n + m), order="F")
    np.einsum("sij,sak->kiaj", S, np.stack([Y1, Y0]), out=view)
    M[:, p0: p0 + d] = C
    # (1.18), state-major; einsum, not a BLAS call: see _r_factor on the two thread pools
    M[:, -1] = np.einsum("ij,jk->ik", target.Bd, U0).ravel()
    return M


def _r_by(mode: str, blocks: tuple[np.ndarray, np.ndarray, np.ndarray], target: Target,
          p: int) -> np.ndarray:
    """The ``(p+1) x (p+1)`` R factor of ``[X U]`` by ``mode`` ("dense", "compressed",
    "normal"; see :attr:`IdentityProblem.structure`) from ``(Y1, Y0, U0)`` (for "compressed"
    already compressed)."""
    Y1, Y0, U0 = blocks
    if mode == "normal":
        from scipy.linalg import lapack

        from .operator import gram_parts

        K, g, gamma = gram_parts(Y1, Y0, U0, target)
        # Cholesky of X^T X only: [X U] itself is singular for noiseless data
        R11, info = lapack.dpotrf(K.T, lower=0, clean=1, overwrite_a=1)
        rcond = lapack.dtrcon(R11, norm="1", uplo="U", diag="N")[0] if info == 0 else 0.0
        # the Gram matrix squares cond(X): above cond 1e5 (1e10 squared) the normal
        # equations lose more than 6 digits (issue 11: 2e-2 in pole error at cond_X 2.5e6),
        # so the exact compressed QR is used instead
        if info == 0 and rcond >= NORMAL_RCOND_MIN:
            r12, _ = lapack.dtrtrs(R11, g, lower=0, trans=1)
            R = np.zeros((p + 1, p + 1))
            R[:p, :p], R[:p, p] = R11, r12
            R[p, p] = np.sqrt(max(gamma - r12 @ r12, 0.0))
            return R
        mode = "compressed"  # not numerically positive definite, or too ill-conditioned
        blocks = compress(Y1, Y0, U0)
    R = _r_factor(_system_matrix(*blocks, target))
    if R.shape[0] < p + 1:
        R = np.vstack([R, np.zeros((p + 1 - R.shape[0], p + 1))])
    return R


def _log_cond(T: np.ndarray) -> float:
    s = np.linalg.svd(T, compute_uv=False)
    return float(np.log(s[0]) - np.log(s[-1])) if s[-1] > 0 else np.inf


def best_member(eta0: np.ndarray, basis: np.ndarray, n: int) -> np.ndarray:
    """Pick ``eta = eta0 + basis @ z`` with the best-conditioned ``T`` (minimum ``cond(T)``).

    A small smooth minimisation over ``z`` (BFGS on ``log cond(T)``) from ``z = 0`` and a few
    fixed starting points (deterministic); used only when the family dimension is positive.
    """
    d = basis.shape[1]
    if d == 0:
        return eta0

    def f(z: np.ndarray) -> float:
        with np.errstate(all="ignore"):
            val = _log_cond((eta0 + basis @ z)[: n * n].reshape(n, n))
        return val if np.isfinite(val) else 1e6

    scale = max(1.0, float(np.linalg.norm(eta0)))
    starts = [np.zeros(d)] + [scale * s for s in np.random.default_rng(0).standard_normal((4, d))]
    best = min((scipy.optimize.minimize(f, z0, method="BFGS",
                                                   options={"gtol": 1e-10}) for z0 in starts),
               key=lambda r: r.fun)
    return eta0 + basis @ best.x


def data_rank(Y0: np.ndarray, U0: np.ndarray, rtol: float = 1e-10,
              R: np.ndarray | None = None, scale: np.ndarray | None = None) -> int:
    """Numerical rank of ``[X0 P2; U0]`` for the rank test (4.1) (rows scaled to unit norm).

    ``R``: the R factor of ``[X0 P2; U0]^T`` if the caller has it (its singular values are
    those of the matrix). ``scale``: the rows' norms before centring (:func:`centred`), to
    scale by instead: a row that centring leaves at the rounding level (a constant input with
    the offset, an input on a line with the trend) then does not count."""
    if R is None:
        W = np.vstack([Y0, U0])
        w = np.linalg.norm(W, axis=1) if scale is None else scale
        W = W / np.where(w > 0, w, 1.0)[:, None]
        if W.shape[1] > W.shape[0]:  # the singular values of its R factor: 3x faster, N >> n
            W = _r_factor(np.asfortranarray(W.T)).T
        R, scale = W.T, None if scale is None else np.ones(W.shape[0])
    # the row norms of [X0 P2; U0] (1 when scaled above), or the given ones
    norms = np.linalg.norm(R, axis=0) if scale is None else scale
    sv = np.linalg.svd(R / np.where(norms > 0, norms, 1.0), compute_uv=False)
    return int(np.sum(sv > rtol * max(sv[0], np.finfo(float).tiny)))


def _prepared(X0: np.ndarray, U0: np.ndarray, target: Target, prefilter: int | None,
              offset: int, wqr: Any, steps: tuple[int, ...] = ()
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
    """``(Y1, Y0, U0, memo)`` of :meth:`IdentityProblem.from_window`: the shapes checked, the
    prefilter applied, centred for the offset (:func:`centred`), and the rank test (4.1)
    passed (its result in the memo; from the window's factor ``wqr`` when given and there is
    no prefilter)."""
    n, m = target.n, target.m
    if X0.shape[0] != n or U0.shape[0] != m:
        raise DimensionError(
            f"target: data have n = {X0.shape[0]}, m = {U0.shape[0]} but the reference "
            f"model has n = {n}, m = {m}")
    N = U0.shape[1]
    if X0.shape[1] != N + 1:
        raise DimensionError(f"X0: expected {N + 1} columns for {N} inputs, got {X0.shape}")
    q = offset + len(steps)
    if N < n + m + q:
        terms = f" + {q} (the offset's terms)" if q else ""
        raise RankDeficientError(
            f"length: the window needs at least n + m{terms} = {n + m + q} samples for "
            f"the rank test (4.1), got N = {N}")
    Y1, Y0, Uf = X0[:, 1:], X0[:, :-1], U0
    rows = term_rows(N, offset, steps) if steps else None
    if prefilter is not None:
        M = as_int("prefilter", prefilter, lo=1, hi=N - n - m + 1 - q)
        Y1, Y0, Uf = (apply_prefilter(a, M) for a in (Y1, Y0, Uf))
        rows = None if rows is None else apply_prefilter(rows, M)  # a step is not kept by it
    raw = np.linalg.norm(np.vstack([Y0, Uf]), axis=1) if offset else None
    Y1, Y0, Uf = centred((Y1, Y0, Uf), offset, rows)
    R = None
    if wqr is not None and prefilter is None and tuple(wqr.step_at) == tuple(steps):
        names = (*("1", "t")[:offset], *step_names(len(steps)))
        R = wqr.r(*names, "x", "u")[q:, q:]
    rank = data_rank(Y0, Uf, R=R, scale=raw)
    memo: dict[str, Any] = {"rank": ((Y0, Uf), rank)}
    if rank < n + m:
        what = ("", " (centred for the offset)", " (centred on a line for the trend; a channel "
                "on a line cannot be told from it)")[offset]
        raise RankDeficientError(
            f"window: rank [X0 P2; U0]{what} = {rank}, the rank test (4.1) needs "
            f"n + m = {n + m}; the data are not exciting enough (add excitation v or use a "
            f"longer window)")
    return Y1, Y0, Uf, memo


class _Memo:
    """Results shared between a problem and its copies (``dataclasses.replace`` passes the
    ``memo`` dict on), each stored with the objects it was computed from."""

    memo: dict[str, Any]

    def _shared(self, name: str, deps: tuple[Any, ...], compute: Callable[[], _V]) -> _V:
        hit = self.memo.get(name)
        if hit is not None and len(hit[0]) == len(deps) and all(
                a is b for a, b in zip(hit[0], deps)):
            return hit[1]  # type: ignore[no-any-return]
        value = compute()
        self.memo[name] = (deps, value)
        return value

    def _peek(self, prefix: str, deps: tuple[Any, ...]) -> Any:
        """The first result whose name starts with ``prefix``, computed from these very
        ``deps`` (compared by identity), or None: nothing is computed."""
        for name, (have, value) in self.memo.items():
            if name.startswith(prefix) and len(have) == len(deps) and all(
                    a is b for a, b in zip(have, deps)):
                return value
        return None


@dataclass(frozen=True, eq=False)
class IdentityProblem(_Memo):
    """The identity (1.8) for one data window, ready for a regression formulation (build it
    with :meth:`from_window`; ``X`` and ``U`` (1.17)-(1.18) are formed on first use).

    Attributes
    ----------
    Y1, Y0 : ndarray, shape (n, N')
        ``X0 P1`` and ``X0 P2``, prefiltered by (3.13) when ``prefilter`` is set
        (``N' = N - M + 1``).
    U0 : ndarray, shape (m, N')
        The inputs, prefiltered likewise.
    target : Target
    prefilter : int or None
        FIR order M of (3.11).
    structure : {"auto", "dense", "compressed", "normal"}
        How :attr:`R` is computed: ``"dense"`` QR of the explicit ``[X U]``; ``"compressed"`` QR
        after :func:`compress` (exact, O(N (2n+m)^2)); ``"normal"`` Cholesky of the Gram
        matrix of :func:`~ddpp_opt.operator.gram_parts` (fastest, squares the condition
        number; falls back to ``"compressed"`` if the Gram matrix is not numerically positive
        definite);
        ``"auto"`` compresses when the explicit ``[X U]`` would hold more than
        :data:`AUTO_COMPRESS_ENTRIES` entries and ``N > 2 (2n + m)``, and uses the dense path
        otherwise.
    raw : tuple of ndarray
        The unfiltered ``(X0, U0)`` window (for formulations with their own noise model).
    offset : int
        The data were centred for 0: nothing, 1: a constant c, 2: ``c + d k / N``
        (:meth:`from_window`); ``eiv`` fits those terms to ``raw`` itself.
    steps : tuple of int
        And steps of the constant ``c_i [k >= kb_i]`` at these samples (:func:`term_rows`).
    V0 : ndarray or None, shape (m, N)
        The unfiltered excitation ``v(i) ... v(i+N-1)`` of (1.2) when the trajectory records
        it (instruments for ``iv``).
    """

    Y1: np.ndarray
    Y0: np.ndarray
    U0: np.ndarray
    target: Target
    prefilter: int | None = None
    raw: tuple[np.ndarray, np.ndarray] | None = None
    V0: np.ndarray | None = None
    structure: str = "auto"
    offset: int = 0
    steps: tuple[int, ...] = ()
    memo: dict[str, Any] = field(default_factory=dict, repr=False)
    """Results shared with the copies made by ``dataclasses.replace`` (which passes this dict
    on): the R factor per resolved structure and the rank, each stored with the arrays (and
    target) it was computed from and reused only when those are the same objects."""

    @classmethod
    def from_window(cls, X0: np.ndarray, U0: np.ndarray, target: Target,
                    prefilter: int | None = None, V0: np.ndarray | None = None,
                    structure: str = "auto", offset: bool | int | str = False,
                    window_qr: Any = None, steps: Sequence[int] = ()) -> IdentityProblem:
        """Set up the identity from ``X0`` (n x (N+1)) and ``U0`` (m x N), (1.9)-(1.13).

        With ``offset=True`` the plant is affine, ``x(k+1) = A x(k) + B u(k) + c``: the
        identity gains the n unknowns ``g = T c`` (a constant column per row block of (1.17)),
        which are eliminated exactly by centering every row of ``Y1``, ``Y0`` and ``U0`` (after
        the prefilter, which maps a constant to a constant): the Frisch-Waugh projection onto
        the complement of the constant, the same for LS, TLS, ridge and the model fits
        (``offset="trend"``, 2: ``+ c + d k / N``, centred on each row's line, :func:`centred`).
        ``window_qr``: the :class:`~ddpp_opt.window_qr.WindowQR` of ``(X0, U0, V0)``, if the
        caller has one; it is shared with the problem (rank test, compressed data, the fits).
        ``steps``: samples of steps of the constant, centred out too (:func:`term_rows`).

        Raises
        ------
        DimensionError
            Shapes inconsistent with each other or with the target.
        InvalidParameterError
            Prefilter order outside ``[1, N - n - m + 1]`` (fewer filtered columns than the
            ``n + m`` the rank test (4.1) needs).
        RankDeficientError
            Fewer than ``n + m`` (+ offset terms) samples, or ``rank [X0 P2; U0] < n + m`` (4.1).
        """
        level = offset_level(offset)
        steps = tuple(int(kb) for kb in steps)
        level = max(level, int(bool(steps)))  # a step of the constant comes with the constant
        Y1, Y0, Uf, memo = _prepared(X0, U0, target, prefilter, level, window_qr, steps)
        if window_qr is not None:
            memo["window_qr"] = ((X0, U0, V0), window_qr)
        if V0 is not None and V0.shape != U0.shape:
            raise DimensionError(f"V0: expected shape {U0.shape} like U0, got {V0.shape}")
        check_choice("structure", structure, STRUCTURES)
        return cls(Y1, Y0, Uf, target, prefilter, (X0, U0), V0, structure, level, steps,
                   memo)

    @property
    def n(self) -> int:
        """Number of states."""
        return self.target.n

    @property
    def m(self) -> int:
        """Number of inputs."""
        return self.target.m

    @property
    def N(self) -> int:
        """Number of (filtered) columns."""
        return self.Y0.shape[1]

    @property
    def p(self) -> int:
        """Number of unknowns: ``(n + m) n`` plus the input-coupling entries, if any."""
        L, S = coupling_bases(self.target)
        return (self.n + self.m) * self.n + L.shape[1] * S.shape[1]

    @cached_property
    def XU(self) -> tuple[np.ndarray, np.ndarray]:
        """``(X, U)`` of (1.17)-(1.18), with the input-coupling columns appended when the
        target has unequal controllability indices (see the module docstring)."""
        M = _system_matrix(self.Y1, self.Y0, self.U0, self.target)
        return M[:, :-1], M[:, -1]

    @cached_property
    def R(self) -> np.ndarray:
        """Upper-triangular ``(p+1) x (p+1)`` factor of the thin QR of ``[X U]``.

        Every formulation that only needs ``[X U]^T [X U]`` (LS, TLS, ridge, ...) works on R:
        ``||X eta - U||^2 = ||R[:p, :p] eta - R[:p, p]||^2 + R[p, p]^2`` and ``[X U]`` and R
        share their singular values and right singular vectors. When X has fewer rows than
        columns, R is padded with zero rows. ``structure`` selects how it is computed
        (:meth:`r_factor`).
        """
        return self.r_factor()

    def r_factor(self, structure: str | None = None) -> np.ndarray:
        """The R factor of ``[X U]`` computed as ``structure`` says (default: this problem's
        :attr:`structure`; see there), computed once per resolved structure and shared with
        the copies of this problem. Solvers pick their factorization here instead of copying
        the problem with another ``structure``.

        Raises
        ------
        InvalidParameterError
            ``structure`` is not one of :data:`STRUCTURES`.
        """
        mode = self.resolved(structure)
        # another structure resolving to the same mode (e.g. "compressed" of an "auto"
        # problem) shares the factor: no second QR
        return self._shared(f"R/{mode}", (self.Y1, self.Y0, self.U0, self.target),
                            lambda: _r_by(mode, self.compressed() if mode == "compressed" else
                                          (self.Y1, self.Y0, self.U0), self.target, self.p))

    def resolved(self, structure: str | None = None) -> str:
        """``structure`` (default: this problem's) with ``"auto"`` resolved to ``"dense"`` or
        ``"compressed"`` by the size of the problem (see :attr:`structure`)."""
        mode = self.structure if structure is None else check_choice(
            "structure", structure, STRUCTURES)
        if mode == "auto":
            big = self.n * self.N * (self.p + 1) > AUTO_COMPRESS_ENTRIES
            mode = "compressed" if big and self.N > 2 * (2 * self.n + self.m) else "dense"
        return mode

    def compressed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:func:`compress` of ``(Y1, Y0, U0)``, computed once (shared with the copies); from
        the raw window's :class:`~ddpp_opt.window_qr.WindowQR` when a caller has shared one
        (``memo["window_qr"]``) and there is no prefilter (no new QR)."""

        wqr = None if self.prefilter is not None else self.window_qr()
        return self._shared("compressed", (self.Y1, self.Y0, self.U0), lambda: (
            wqr.compressed(self.offset) if wqr is not None and wqr.step_at == self.steps
            else compress(self.Y1, self.Y0, self.U0)))

    def window_qr(self) -> Any:
        """The :class:`~ddpp_opt.window_qr.WindowQR` of :attr:`raw` (and V0) that a caller
        shared as ``memo["window_qr"] = ((X0, U0, V0), wqr)``, else None."""
        return None if self.raw is None else self._peek("window_qr", (*self.raw, self.V0))

    def _known(self, prefix: str) -> Any:
        """A result (name starting with ``prefix``) already shared for these data and target."""
        return self._peek(prefix, (self.Y1, self.Y0, self.U0, self.target))

    @cached_property
    def singular_values(self) -> np.ndarray:
        """Singular values of ``R[:p, :p]``, i.e. of X (1.17), descending (SciPy's LAPACK,
        no singular vectors: a third of the cost of a full SVD)."""
        from scipy.linalg import svdvals

        return np.asarray(svdvals(self.R[: self.p, : self.p]))

    @cached_property
    def cond_X(self) -> float:
        """Condition number of X off the solution family, an O(p^2) estimate.

        Without a solution family (d = 0) the LAPACK ``dtrcon`` estimate of the 1-norm
        condition number of ``R[:p, :p]`` (X and R share their 2-norm condition number;
        ``cond_1`` and ``cond_2`` of a p x p matrix differ by at most a factor p, the estimate
        of ``||R^-1||_1`` is a lower bound, usually within a factor 3); with d > 0 the exact
        :attr:`cond_X_exact`. Use :attr:`cond_X_exact` for the exact value (a full SVD of R).
        """
        if self.family_dim > 0:
            return self.cond_X_exact
        R, gram = self._known("R/"), self._known("gram")
        if R is None and gram is not None:
            rcond = gram.rcond  # the refined normal equations' Cholesky factor is R (signs)
        else:
            if R is None and self.prefilter is None and self.window_qr() is not None:
                R = self.r_factor("compressed")  # no solver factored [X U] (eiv, two-step):
                # from the shared window factor, a QR of n (2n + m) rows, not n N
            rcond = self.r11_rcond_of(self.R if R is None else R)[1]
        return float(1.0 / rcond) if rcond > 0 else np.inf

    def r11_rcond_of(self, R: np.ndarray) -> tuple[np.ndarray, float]:
        """``(R[:p, :p]`` in Fortran order, its ``dtrcon`` estimate ``)`` for an R factor of
        this problem (:meth:`r_factor`): computed once per factor (shared with the copies of
        this problem) for :attr:`cond_X` and
        :func:`~ddpp_opt.backends.numpy_.solve_triangular_ls`."""
        from scipy.linalg import lapack

        def compute() -> tuple[np.ndarray, float]:
            R11 = np.asfortranarray(R[: self.p, : self.p])
            rcond, info = lapack.dtrcon(R11, norm="1", uplo="U", diag="N")
            return R11, float(rcond) if info == 0 else 0.0

        return self._shared("rcond", (R,), compute)

    @cached_property
    def cond_X_exact(self) -> float:
        """``sigma_1 / sigma_{p-d}`` of X: its conditioning off the solution family (from
        :attr:`singular_values`)."""
        s = self.singular_values
        small = s[self.p - self.family_dim - 1]
        return float(s[0] / small) if small > 0 else np.inf

    @cached_property
    def family_dim(self) -> int:
        """Dimension of the exact-solution family (see :func:`family_dim`)."""
        return family_dim(self.target)

    @cached_property
    def rank(self) -> int:
        """``rank [X0 P2; U0]`` of the (filtered) window, (4.1) (from :meth:`from_window`'s
        rank test when it built this problem or the one it was copied from)."""
        return self._shared("rank", (self.Y0, self.U0), lambda: data_rank(self.Y0, self.U0))

    def residual(self, eta: np.ndarray) -> float:
        """``||X eta - U||_2``: from an R factor a solver computed, else from the (compressed,
        if they are at hand) data by :func:`ddpp_opt.operator.residual_matrix`."""
        R, p = self._known("R/"), self.p
        if R is not None:
            return float(np.hypot(np.linalg.norm(R[:p, :p] @ eta - R[:p, p]), R[p, p]))
        from .operator import residual_matrix

        blocks = self._peek("compressed", (self.Y1, self.Y0, self.U0))
        blocks = (self.Y1, self.Y0, self.U0) if blocks is None else blocks
        return float(np.linalg.norm(residual_matrix(eta, blocks, self.target)))

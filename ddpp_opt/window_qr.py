"""One QR of a raw window for every least-squares fit made from it (issue 13).

``place()`` fits several regressions to the same window: the offset test (LS with a constant),
the verdict's LS and instrumental-variable models (:mod:`ddpp_opt.evidence`) and structure
tests (:mod:`ddpp_opt.structure`), the realization's first estimate and the compressed data of
the structured solvers (:func:`ddpp_opt.identity.compress`). Each is a regression on columns of
one matrix: with ``D = [x(k) u(k) 1 x(k+1) x(k-1) u(k-1) (v(k) (v(k) / rms v)^3)]`` (rows
k = 1 ... N-1) and ``D = Q R``, any matrix ``D M`` (a column subset, a combination such as
the reconstructed excitation ``u - F0 x``, a rescaling) has the R factor of the small
``R M``. :class:`WindowQR` computes R once (LAPACK QR over chunks of rows) and hands out
those small factors; the first sample (k = 0, which has no lagged regressors) is added to
the regressions that use it.
"""

from __future__ import annotations

import functools

import numpy as np

from .terms import step_names

__all__ = ["WindowQR"]

CHUNK = 4096
"""Rows per QR chunk (each chunk stacked under the previous R): cache-sized working memory."""


def _r_factor(M: np.ndarray) -> np.ndarray:
    """Upper-triangular R of ``M = Q R`` (``min(M.shape)`` rows), in place when M is
    Fortran-ordered (no copy: issue 7's memory).

    Tall matrices (``rows >= 2 cols``) by LAPACK ``dgeqrt`` (compact WY; block 8 below 100
    columns, else 32: 2x faster on 1999 x 69, ``benchmarks/bench_front.py --qr``), the others
    by the blocked ``dgeqrf`` (faster there). The same R to 2e-16 relative.

    All factorizations of the structured paths go through SciPy's LAPACK: numpy and SciPy
    wheels load separate OpenBLAS copies, and alternating between their thread pools stalls
    both when ``OPENBLAS_NUM_THREADS`` > 1 (measured 5x slower on 2 cores, issue 7).
    """
    from scipy.linalg import lapack

    rows, cols = M.shape
    if not rows * cols:
        return np.zeros((min(rows, cols), cols))
    if not M.flags.writeable:  # LAPACK would overwrite it anyway (f2py ignores the flag)
        M = np.array(M, order="F")
    if rows >= 2 * cols:
        qr, _, info = lapack.dgeqrt(min(8 if cols < 100 else 32, cols), M, overwrite_a=True)
    else:
        # the workspace of block 32 (what the workspace query returns), without the query
        qr, _, _, info = lapack.dgeqrf(M, lwork=max(32 * cols, 1), overwrite_a=True)
    if info != 0:  # pragma: no cover - LAPACK argument error
        raise np.linalg.LinAlgError(f"QR failed with LAPACK info = {info}")
    k = min(rows, cols)
    R = qr[:k].copy() if rows > k else qr  # (a view would keep a tall M alive)
    R[_below(k, cols)] = 0.0  # np.triu, without building its mask each call (3x faster)
    return R


@functools.lru_cache(maxsize=64)
def _below(rows: int, cols: int) -> np.ndarray:
    """The mask of the entries below the diagonal of a rows x cols matrix (read-only: cached)."""
    mask = np.tri(rows, cols, -1, dtype=bool)
    mask.setflags(write=False)
    return mask


BREAK_TRIM = 0.15
"""The candidate steps of :func:`break_grid` lie in ``[BREAK_TRIM N, (1 - BREAK_TRIM) N]`` (the
usual trimming of a sup-Wald test: a step near an end is a few outlying samples)."""
BREAK_GRID = 40
"""At most this many candidate steps (:func:`break_grid`)."""


@functools.lru_cache(maxsize=64)
def break_grid(N: int) -> np.ndarray:
    """The candidate samples ``kb`` of a step in a window of N samples, at least 2 apart:
    :data:`BREAK_GRID` evenly spaced in the trimmed range (:data:`BREAK_TRIM`), within
    ``2 <= kb <= N - 2`` (the step and its lag both start inside the rows k = 1 ... N-1);
    empty for windows too short to have one. Cached per N (read-only)."""
    lo, hi = max(int(np.ceil(BREAK_TRIM * N)), 2), min(int((1 - BREAK_TRIM) * N), N - 2)
    grid = (np.zeros(0, dtype=int) if hi < lo else np.unique(
        np.linspace(lo, hi, min(BREAK_GRID, (hi - lo) // 2 + 1)).round()).astype(int))
    grid.setflags(write=False)  # cached
    return grid


def _tails(D: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Per candidate kb of ``grid``, the sum of the rows k >= kb of D (rows k = 1 ... N-1):
    ``D^T [k >= kb]``, the products with a step of every column (one pass over D)."""
    if not grid.size:
        return np.zeros((0, D.shape[1]))
    seg = np.add.reduceat(D, grid - 1, axis=0)  # rows kb_j ... kb_{j+1} - 1
    return np.cumsum(seg[::-1], axis=0)[::-1]


def r_factor(M: np.ndarray) -> np.ndarray:
    """The square (zero-padded) R factor of ``M = Q R`` (:func:`_r_factor`, Q never
    formed)."""
    R = _r_factor(np.asfortranarray(M))
    k = M.shape[1]
    return R if R.shape[0] == k else np.vstack([R, np.zeros((k - R.shape[0], k))])


def _design(X0: np.ndarray, U0: np.ndarray, V0: np.ndarray | None
            ) -> tuple[list[np.ndarray], np.ndarray]:
    """The first-sample blocks ``[x, u, 1, y]`` and the regression matrix D (rows k = 1 ...
    N-1, the columns of :class:`WindowQR` in order) of a window."""
    N = U0.shape[1]
    parts = [X0[:, :-1], U0, np.ones((1, N)), X0[:, 1:]]
    extra = []
    if V0 is not None:  # the excitation and its cubes (v / rms v)^3 (structure.py)
        rms = np.sqrt(np.mean(V0 * V0, axis=1, keepdims=True))
        cube = V0[:, 1:] / np.where(rms > 0, rms, 1.0)
        cube *= cube * cube  # not ** 3 (pow: 20x slower)
        extra = [V0[:, 1:], cube]
    # Fortran order: no copy in the QR. The columns are not scaled: Householder QR is
    # columnwise backward stable (Higham, Accuracy and Stability, 2nd ed., Thm 19.4), so
    # channels of any magnitude keep their relative accuracy
    t = np.arange(1, N)[None, :] / N  # (structure.py: a drift)
    D = np.vstack([a[:, 1:] for a in parts] + [X0[:, :N - 1], U0[:, :N - 1], t] + extra).T
    return parts, D


class WindowQR:
    """The R factor of a window's regression columns (module docstring).

    Parameters
    ----------
    X0 : ndarray, shape (n, N + 1)
    U0 : ndarray, shape (m, N)
    V0 : ndarray or None, shape (m, N)
        The recorded excitation, if any (instrument columns).

    Columns are named ``"x"``, ``"u"``, ``"1"``, ``"y"`` (x(k+1)), ``"xl"``, ``"ul"`` (x(k-1),
    u(k-1)), ``"t"`` (the time ``k / N``), ``"v"`` and ``"v3"`` ((v / rms v)^3 per input);
    :meth:`cols` gives their indices.
    ``xmax`` is ``max_k |x0_i(k)|`` per state over the window (the rounding floors of
    :mod:`ddpp_opt.evidence`).
    """

    def __init__(self, X0: np.ndarray, U0: np.ndarray, V0: np.ndarray | None = None) -> None:
        n, m = X0.shape[0], U0.shape[0]
        N = U0.shape[1]
        self.n, self.m, self.N = n, m, N
        mv = 0 if V0 is None else m
        sizes = {"x": n, "u": m, "1": 1, "y": n, "xl": n, "ul": m, "t": 1, "t2": 0, "v": mv,
                 "v3": mv}  # "t2": with_curve(); steps "s<i>", "s<i>l": with_step()
        self._at: dict[str, slice] = {}
        k = 0
        for name, size in sizes.items():
            self._at[name] = slice(k, k + size)
            k += size
        parts, D = _design(X0, U0, V0)
        # the first sample (k = 0) of the blocks it has (x, u, 1, y; t(0) = 0), zeros after
        self.row0 = np.zeros(k)
        self.row0[: 2 * n + m + 1] = np.concatenate([a[:, 0] for a in parts])
        self._cols: dict[tuple[str, ...], np.ndarray] = {}
        self._r: dict[tuple[str, ...], np.ndarray] = {}  # r() by names (read-only)
        self.xmax = np.max(np.abs(X0), axis=1)
        self.grid = break_grid(N)
        self.tails = _tails(D, self.grid)  # before the QR overwrites D
        self._extra = np.zeros((N - 1, 0))  # the columns _appended adds (unit-free)
        self.step_at: tuple[int, ...] = ()  # the samples of the steps with_step added
        if D.shape[0] <= CHUNK:
            R = r_factor(D)  # in place
        else:
            R = np.zeros((0, k))
            for i in range(0, D.shape[0], CHUNK):
                R = r_factor(np.vstack([R, D[i: i + CHUNK]]))
        self.R = R

    def with_curve(self, X0: np.ndarray, U0: np.ndarray, V0: np.ndarray | None = None
                   ) -> WindowQR:
        """This factor (of the same X0, U0, V0, in its units) with the column ``"t2"`` =
        ``(k / N)^2`` appended (a drift's curvature, :func:`ddpp_opt.structure.curvature`)."""
        return self._appended(X0, U0, V0, {"t2": (np.arange(1, self.N) / self.N) ** 2})

    def with_step(self, X0: np.ndarray, U0: np.ndarray, V0: np.ndarray | None, kb: int
                  ) -> WindowQR:
        """This factor with the columns ``"s<i>"`` = ``[k >= kb]`` (a
        step of the constant at sample kb, :func:`ddpp_opt.structure.offset_step`) and
        ``"s<i>l"`` = ``[k - 1 >= kb]`` (the same step one sample later: the lagged residual of
        :func:`ddpp_opt.evidence.noise_variance`) appended, i the number of steps before plus
        one (:attr:`step_at` gets kb); both are 0 at k = 0."""
        k, name = np.arange(1, self.N), f"s{len(self.step_at) + 1}"
        new = self._appended(X0, U0, V0, {name: (k >= kb).astype(float),
                                          name + "l": (k >= kb + 1).astype(float)})
        new.step_at = (*self.step_at, int(kb))
        return new

    def design(self, X0: np.ndarray, U0: np.ndarray, V0: np.ndarray | None = None
               ) -> np.ndarray:
        """The regression matrix D of this factor (rows k = 1 ... N-1, every column of R in
        order; Fortran order) from its window (X0, U0, V0 in its units): ``D = Q R``."""
        D = _design(X0, U0, V0)[1]
        return D if not self._extra.shape[1] else np.vstack([D.T, self._extra.T]).T

    def _appended(self, X0: np.ndarray, U0: np.ndarray, V0: np.ndarray | None,
                  new_cols: dict[str, np.ndarray]) -> WindowQR:
        """The factor with columns (rows k = 1 ... N-1, 0 at k = 0) appended by name: their
        part in the span of the window's columns D is ``R^-T D^T C``, the QR of the rest closes
        them, so no new QR of the window (a rank-deficient R is factored anew)."""
        from scipy.linalg import solve_triangular

        D = self.design(X0, U0, V0)
        C = np.column_stack(list(new_cols.values()))
        k, diag = self.R.shape[1], np.abs(np.diag(self.R))
        new = object.__new__(WindowQR)
        new.n, new.m, new.N, new.xmax, new.grid = self.n, self.m, self.N, self.xmax, self.grid
        new.step_at = self.step_at
        new._at, new._cols, new._r = dict(self._at), {}, {}
        for i, name in enumerate(new_cols):
            new._at[name] = slice(k + i, k + i + 1)
        new.row0 = np.append(self.row0, np.zeros(C.shape[1]))
        new._extra = np.hstack([self._extra, C])
        new.tails = np.hstack([self.tails, _tails(C, self.grid)])
        if self.R.shape[0] == k and diag.min() > 1e-10 * diag.max():
            r12 = solve_triangular(self.R, D.T @ C, trans="T")
            rest = C - D @ solve_triangular(self.R, r12)
            rr = np.linalg.norm(rest, axis=0)[:, None] if C.shape[1] == 1 else r_factor(rest)
            new.R = np.block([[self.R, r12], [np.zeros((C.shape[1], k)), rr]])
        else:
            new.R = r_factor(np.column_stack([D, C]))
        return new

    @property
    def has_v(self) -> bool:
        """The factor has the recorded excitation's columns."""
        return self._at["v"].stop > self._at["v"].start

    def cols(self, *names: str) -> np.ndarray:
        """The column indices of the named blocks, in the order given."""
        j = self._cols.get(names)
        if j is None:
            j = self._cols[names] = np.concatenate([np.arange(self._at[s].start,
                                                              self._at[s].stop) for s in names])
            j.setflags(write=False)  # cached
        return j

    def r(self, *names: str) -> np.ndarray:
        """R factor of the named first-sample blocks (``"x"``, ``"u"``, ``"1"``, ``"y"``,
        ``"t"``, ``"t2"``, the steps ``"s<i>"``) over all N samples (k = 0 ... N-1); computed
        once per names (read-only)."""
        if not all(n in ("x", "u", "1", "y", "t", "t2") or n[0] == "s" and n[-1] != "l"
                   for n in names):
            from .errors import InvalidParameterError

            raise InvalidParameterError(f"names: WindowQR.r has no first sample for {names}; "
                                        f"use r_of for the lagged and excitation blocks")
        R = self._r.get(names)
        if R is None:  # the offset, drift and step tests and the LS fits ask for the same ones
            j = self.cols(*names)
            R = self._r[names] = r_factor(np.vstack([self.R[:, j], self.row0[j]]))
            R.setflags(write=False)
        return R

    def stack(self, *parts: tuple[str, np.ndarray]) -> np.ndarray:
        """The matrix M with ``D M = sum_b D_b M_b`` for ``(name b, M_b)`` pairs (M_b: a row per
        column of block b, a column per combination): e.g. the residual ``y - A x - B u`` from
        ``("y", I), ("x", -A^T), ("u", -B^T)``."""
        M = np.zeros((self.R.shape[1], parts[0][1].shape[1]))
        for name, Mb in parts:
            M[self._at[name]] += Mb
        return M

    def r_of(self, *blocks: str | np.ndarray) -> np.ndarray:
        """R factor of ``[D b_1, D b_2, ...]`` over the samples k = 1 ... N-1, in the order
        given: a name is that block's columns, a matrix M (columns x combinations, e.g. from
        :meth:`stack`) the combinations ``D M``."""
        return r_factor(np.hstack([self.R[:, self._at[b]] if isinstance(b, str) else self.R @ b
                                   for b in blocks]))

    def scaled(self, x_scale: np.ndarray, u_scale: np.ndarray) -> WindowQR:
        """The factor of the window with the states divided by ``x_scale`` and the inputs (and
        the excitation) by ``u_scale``: the columns of R scaled, no new QR."""
        s = np.ones(self.R.shape[1])
        for name in ("x", "y", "xl"):
            s[self._at[name]] = x_scale
        for name in ("u", "ul") + (("v",) if self.has_v else ()):
            s[self._at[name]] = u_scale
        s[self._at["v3"]] = 1.0  # (v / rms)^3 does not depend on the units of v
        new = object.__new__(WindowQR)
        new.n, new.m, new.N, new._at, new._cols = self.n, self.m, self.N, self._at, self._cols
        new._r = {}
        new._extra, new.step_at = self._extra, self.step_at
        new.R, new.row0, new.tails, new.grid = self.R / s, self.row0 / s, self.tails / s, self.grid
        new.xmax = self.xmax / x_scale  # |x| / s is monotone in |x|: the same maxima
        return new

    def compressed(self, centre: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:func:`~ddpp_opt.identity.compress` of ``(x(k+1), x(k), u(k))``, centred for the
        offset level ``centre`` (1: the constant projected out, the trailing block of the
        factor with the constant first; 2: the constant and the time k / N) and for the steps
        this factor has (:meth:`with_step`)."""
        n = self.n
        names = (*("1", "t")[:int(centre)], *step_names(len(self.step_at)))
        c = len(names)
        R = self.r(*names, "y", "x", "u")[c:, c:]
        Wc = R.T
        return Wc[:n], Wc[n: 2 * n], Wc[2 * n:]

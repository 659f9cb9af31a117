"""The reference model (A_d, B_d) of (1.4) whose eigenvalues are the prescribed poles."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from .errors import DimensionError, InvalidParameterError, UnstablePoleWarning
from .validate import as_int, as_matrix, as_poles, check_controllable

__all__ = ["Layout", "Target", "block_sizes", "coupling_bases", "family_dim"]


def block_sizes(n: int, m: int) -> list[int]:
    """Controllability indices of a generic n-state, m-input pair (as equal as possible).

    A generic controllable pair has indices ``ceil(n/m)`` and ``floor(n/m)``, the larger ones
    first. The identity (1.8) has an exact solution only if (A_d, B_d) and the plant are
    feedback-equivalent, i.e. share these indices, so :meth:`Target.from_poles` uses them.
    """
    q, r = divmod(n, m)
    return [q + 1] * r + [q] * (m - r)


def _companion(poles: np.ndarray) -> np.ndarray:
    """Controllable canonical form: ones on the superdiagonal, last row ``-a_n ... -a_1``."""
    k = poles.size
    coeffs = np.real(np.poly(poles))  # [1, a_1, ..., a_k]
    C = np.eye(k, k, 1)
    C[-1, :] = -coeffs[:0:-1]
    return C


def _group(poles: np.ndarray, sizes: list[int]) -> list[list[complex]] | None:
    """Split a self-conjugate set into self-conjugate groups of the given sizes.

    Complex pairs go first into the blocks with the most room; repeated poles are spread over
    different blocks where possible. Returns ``None`` when no split exists (e.g. two complex
    pairs for block sizes (2, 1, 1)).
    """
    pairs = sorted((p for p in poles if p.imag > 0), key=lambda p: (-abs(p), p.real))
    reals = sorted((p.real for p in poles if p.imag == 0), key=lambda r: (-abs(r), r))
    groups: list[list[complex]] = [[] for _ in sizes]
    room = list(sizes)

    def place(items: list[complex], width: int) -> bool:
        for item in items:
            order = sorted(range(len(sizes)),
                           key=lambda b: (room[b] < width, item in groups[b], -room[b]))
            b = order[0]
            if room[b] < width:
                return False
            groups[b] += [item, np.conj(item)] if width == 2 else [item]
            room[b] -= width
        return True

    if not place(pairs, 2) or not place([complex(r) for r in reals], 1):
        return None
    return groups


@dataclass(frozen=True)
class Layout:
    """Layout of the unknown vector ``eta = [t_1 ... t_n f~_1 ... f~_m vec(Z)]`` (1.16).

    The rows of T (n x n) and of F~ (m x n) stacked, then the input-coupling unknowns Z
    (``d_rows x d_cols``, row-major; empty unless m >= 2 with unequal controllability indices,
    see :mod:`ddpp_opt.identity`). Owned by the target (:attr:`Target.layout`); every
    formulation, backend and the online estimator split and pack eta through it.

    Examples
    --------
    >>> lay = Layout(2, 1)
    >>> T, F, Z = lay.split(np.arange(6.0))
    >>> T.tolist(), F.tolist(), Z.shape
    ([[0.0, 1.0], [2.0, 3.0]], [[4.0, 5.0]], (0, 0))
    >>> lay.pack(T, F).tolist()
    [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    """

    n: int
    m: int
    d_rows: int = 0
    d_cols: int = 0

    @property
    def T(self) -> slice:
        """Slice of the entries of T (row-major)."""
        return slice(0, self.n * self.n)

    @property
    def F(self) -> slice:
        """Slice of the entries of F~ (row-major)."""
        return slice(self.n * self.n, (self.n + self.m) * self.n)

    @property
    def Z(self) -> slice:
        """Slice of the coupling unknowns Z (row-major)."""
        return slice((self.n + self.m) * self.n, self.size)

    @property
    def p0(self) -> int:
        """Number of unknowns of (1.16) without the coupling: ``(n + m) n``."""
        return (self.n + self.m) * self.n

    @property
    def size(self) -> int:
        """Length of eta."""
        return self.p0 + self.d_rows * self.d_cols

    def split(self, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(T, F~, Z)`` as views of ``eta`` (a missing coupling part reads as zeros)."""
        n = self.n
        Z = eta[self.Z] if eta.size == self.size else np.zeros(self.d_rows * self.d_cols)
        return (eta[self.T].reshape(n, n), eta[self.F].reshape(self.m, n),
                Z.reshape(self.d_rows, self.d_cols))

    def pack(self, T: np.ndarray, F: np.ndarray, Z: np.ndarray | None = None) -> np.ndarray:
        """Stack ``T``, ``F~`` (and ``Z``, zeros if omitted) into eta."""
        z = np.zeros(self.d_rows * self.d_cols) if Z is None else np.ravel(Z)
        return np.concatenate([np.ravel(T), np.ravel(F), z])


@dataclass(frozen=True, eq=False)
class Target:
    """Reference model ``x_d(k+1) = A_d x_d(k) + B_d v(k)`` (1.4) with ``eig(A_d)`` = poles.

    Parameters
    ----------
    Ad : array_like, shape (n, n)
    Bd : array_like, shape (n, m)
        A controllable pair; ``Bd`` of full column rank.

    Raises
    ------
    DimensionError
        Inconsistent shapes.
    UncontrollableError
        (Ad, Bd) not controllable.

    Warns
    -----
    UnstablePoleWarning
        An eigenvalue of ``Ad`` lies on or outside the unit circle.

    Attributes
    ----------
    free : bool
        The realization was chosen by the library (the refined target of
        :func:`ddpp_opt.place`, :func:`ddpp_opt.realization.refined_target`), not given: a
        formulation that turns a fitted model into a gain may then take any gain of the family
        that places the poles (``eiv`` for m >= 2). False for every Target you build.
    canonical : bool
        Built by :meth:`from_poles` (the dissertation's canonical realization): ``two-step``
        then places the poles with ``place_poles``' robust eigenstructure, the conventional
        baseline. Any other Target you build is a realization you chose, and ``two-step``
        keeps its eigenstructure (``T (A + B F) T^-1 = A_d``, ``T B = B_d``) when the fitted
        model admits it.
    """

    Ad: np.ndarray
    Bd: np.ndarray
    free: bool = field(default=False, init=False, repr=False, compare=False)
    canonical: bool = field(default=False, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._check()
        object.__setattr__(self, "_exact", None)
        self._warn_unstable()

    def _check(self) -> None:
        Ad = as_matrix("Ad", self.Ad)
        n = Ad.shape[0]
        if Ad.shape != (n, n):
            raise DimensionError(f"Ad: expected a square matrix, got shape {Ad.shape}")
        Bd = as_matrix("Bd", self.Bd, rows=n)
        if Bd.shape[1] > n:
            raise DimensionError(f"Bd: expected at most n = {n} columns, got shape {Bd.shape}")
        if np.linalg.matrix_rank(Bd) < Bd.shape[1]:
            raise InvalidParameterError(f"Bd: expected full column rank {Bd.shape[1]}")
        check_controllable("(Ad, Bd)", Ad, Bd)
        for a in (Ad, Bd):
            a.setflags(write=False)
        object.__setattr__(self, "Ad", Ad)
        object.__setattr__(self, "Bd", Bd)

    def _warn_unstable(self) -> None:
        outside = [p for p in self.poles if abs(p) >= 1.0 - 1e-12]
        if outside:
            warnings.warn(f"Ad: poles on or outside the unit circle: {outside}",
                          UnstablePoleWarning, stacklevel=4)

    @classmethod
    def with_poles(cls, Ad: Any, Bd: Any, poles: Any, *, check: bool = True,
                   free: bool = False, canonical: bool = False) -> Target:
        """A reference model whose poles are known exactly (not re-computed from ``Ad``).

        ``eig(Ad)`` of a companion matrix with repeated poles is split numerically (by about
        ``eps^(1/k)`` for multiplicity k); the exact set is what :func:`ddpp_opt.place`, the
        ``two-step`` baseline and the metrics must use. ``check=False`` skips the
        controllability test for pairs that are controllable by construction (companion
        forms: the PBH test, relative to coefficients that grow like ``|p|^n``, fails on them
        once ``|p| >~ 10``). ``free``, ``canonical``: see the class attributes.

        Raises
        ------
        DimensionError, InvalidParameterError, UncontrollableError
            As the constructor (the last only with ``check=True``).
        """
        p = as_poles("poles", poles)
        obj = cls.__new__(cls)
        object.__setattr__(obj, "Ad", Ad)
        object.__setattr__(obj, "Bd", Bd)
        if check:
            obj._check()
        else:
            object.__setattr__(obj, "Ad", np.array(Ad, dtype=float))
            object.__setattr__(obj, "Bd", np.array(Bd, dtype=float))
            for a in (obj.Ad, obj.Bd):
                a.setflags(write=False)
        if p.size != obj.Ad.shape[0]:
            raise DimensionError(f"poles: expected {obj.Ad.shape[0]} poles, got {p.size}")
        p.setflags(write=False)
        object.__setattr__(obj, "_exact", p)
        object.__setattr__(obj, "free", bool(free))
        object.__setattr__(obj, "canonical", bool(canonical))
        obj._warn_unstable()
        return obj

    @property
    def n(self) -> int:
        """Number of states."""
        return self.Ad.shape[0]

    @property
    def m(self) -> int:
        """Number of inputs."""
        return self.Bd.shape[1]

    @property
    def layout(self) -> Layout:
        """The :class:`Layout` of eta for this target (with its coupling unknowns)."""
        L, S = coupling_bases(self)
        return Layout(self.n, self.m, L.shape[1], S.shape[1])

    @property
    def poles(self) -> np.ndarray:
        """The prescribed poles: exact when the target was built from them
        (:meth:`from_poles`, :meth:`with_poles`), else the eigenvalues of ``Ad``."""
        exact = getattr(self, "_exact", None)
        return exact.copy() if exact is not None else np.linalg.eigvals(self.Ad)

    @classmethod
    def from_poles(cls, poles: Sequence[complex] | np.ndarray, m: int = 1) -> Target:
        """Build a reference model with the given poles for an ``m``-input plant.

        For ``m = 1`` this is the controllable canonical form (used in (4.3)): ``Ad`` has ones
        on the superdiagonal and the negated characteristic coefficients in its last row,
        ``Bd = e_n``. For ``m >= 2`` it is a block-diagonal controllable form: the poles are
        split into self-conjugate groups whose sizes are the generic controllability indices
        (:func:`block_sizes`), each group a companion block with its own input. If the poles
        cannot be split that way (complex pairs that do not fit), the blocks are chained into
        one companion matrix with the same input structure. Repeated poles of any multiplicity
        are allowed; repeats are spread over different blocks where possible.

        Parameters
        ----------
        poles : sequence of complex
            A self-conjugate set; its size is the number of states ``n``.
        m : int
            Number of inputs, ``1 <= m <= n``.

        Raises
        ------
        InvalidParameterError
            Poles not self-conjugate, ``m`` out of range, or no block form exists.
        """
        p = as_poles("poles", poles)
        n = p.size
        m = as_int("m", m, lo=1, hi=n)
        sizes = block_sizes(n, m)
        groups = _group(p, sizes)
        Ad = np.zeros((n, n))
        Bd = np.zeros((n, m))
        offsets = np.cumsum([0] + sizes)
        if groups is not None:
            for j, g in enumerate(groups):
                a, b = offsets[j], offsets[j + 1]
                Ad[a:b, a:b] = _companion(np.array(g))
                Bd[b - 1, j] = 1.0
            return cls.with_poles(Ad, Bd, p, check=False, canonical=True)
        return cls.with_poles(*_chained(p, sizes), p, check=False, canonical=True)

    def __repr__(self) -> str:
        return f"Target(n={self.n}, m={self.m}, poles={np.round(self.poles, 6).tolist()})"


def _chained(p: np.ndarray, sizes: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Brunovsky pair with the given indices whose chains are linked into one companion chain.

    The last row of every block but the last feeds the first state of the next block, and the
    last row of the last block holds the characteristic coefficients of all poles, so
    ``eig(Ad)`` = poles for any self-conjugate set; ``Ad = A0 + B0 G`` is a state feedback of
    the Brunovsky pair (A0, B0), hence (Ad, Bd) is controllable with the same indices.
    """
    n, m = sum(sizes), len(sizes)
    Ad = _companion(p)
    Bd = np.zeros((n, m))
    for j, end in enumerate(np.cumsum(sizes)):
        Bd[end - 1, j] = 1.0
    return Ad, Bd


def as_target(value: Any, m: int, n: int) -> Target:
    """Return ``value`` as a :class:`Target` for an ``n``-state, ``m``-input plant.

    ``value`` is a Target or a self-conjugate set of ``n`` poles.
    """
    if isinstance(value, Target):
        if (value.n, value.m) != (n, m):
            raise DimensionError(
                f"target: expected a reference model with n = {n}, m = {m} (from the data), "
                f"got n = {value.n}, m = {value.m}")
        return value
    poles = as_poles("poles", value, n=n)
    return _from_poles(np.ascontiguousarray(poles, complex).tobytes(), m)


@lru_cache(maxsize=16)
def _from_poles(key: bytes, m: int) -> Target:
    """:meth:`Target.from_poles`, cached on the poles' bytes: a study calls :func:`place` with
    the same poles for every window (a Target is immutable: frozen, read-only arrays)."""
    return Target.from_poles(np.frombuffer(key, complex), m)


def _target_key(target: Target) -> tuple[bytes, bytes, tuple[int, int]]:
    """Cache key of a target: its (read-only) arrays' bytes, so that equal targets built anew
    (every :func:`ddpp_opt.place` call builds its own) hit the caches below."""
    Ad, Bd = (np.ascontiguousarray(a, dtype=float) for a in (target.Ad, target.Bd))
    return Ad.tobytes(), Bd.tobytes(), Bd.shape


def _from_key(key: tuple[bytes, bytes, tuple[int, int]]) -> tuple[np.ndarray, np.ndarray]:
    n, m = key[2]
    return (np.frombuffer(key[0]).reshape(n, n), np.frombuffer(key[1]).reshape(n, m))


def coupling_bases(target: Target) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal bases ``(L, S)`` of the long- and short-chain input subspaces of the target.

    With generic controllability indices (``q + 1`` for r inputs, ``q`` for ``m - r``), S is
    ``{w : A_d^q B_d w in span(B_d, ..., A_d^(q-1) B_d)}`` (dimension ``m - r``) and L its
    orthogonal complement. Both are empty (``m x 0``) when all indices are equal or the indices
    are not of that generic two-level kind. Cached on the target's array bytes (read-only
    arrays: do not modify them in place).
    """
    n, m = target.n, target.m
    if divmod(n, m)[1] == 0:
        return np.zeros((m, 0)), np.zeros((m, 0))
    return _coupling_bases(_target_key(target))


@lru_cache(maxsize=64)
def _coupling_bases(key: tuple[bytes, bytes, tuple[int, int]]) -> tuple[np.ndarray, np.ndarray]:
    Ad, Bd = _from_key(key)
    n, m = Bd.shape
    q, r = divmod(n, m)
    empty = np.zeros((m, 0))
    if r == 0:
        return empty, empty
    K = np.hstack([np.linalg.matrix_power(Ad, j) @ Bd for j in range(q)])
    Qk = np.linalg.svd(K, full_matrices=False)[0][:, : q * m]
    R = np.linalg.matrix_power(Ad, q) @ Bd
    R = R - Qk @ (Qk.T @ R)
    _, sv, Vt = np.linalg.svd(R)
    sv = np.concatenate([sv, np.zeros(m - sv.size)])
    short = sv <= 1e-9 * max(1.0, float(np.linalg.norm(Ad, 2))) ** q
    if short.sum() != m - r:
        return empty, empty
    L, S = Vt[~short].T, Vt[short].T
    for a in (L, S):
        a.setflags(write=False)  # shared by every caller of the cache
    return L, S


def family_dim(target: Target) -> int:
    """Dimension of the exact-solution family of the identity for plants equivalent to
    ``target`` (with the input coupling of :func:`coupling_columns`).

    The nullity of ``(S, G, Z) -> (S B_d - B_d L Z S_c^T, S A_d - A_d S + B_d G)``: zero for
    m = 1 and for equal controllability indices, ``r (m - r)`` for the generic indices when
    ``n = q m + r``. Clearly generic pairs get that value from :func:`_generic_family_dim`
    (O(q n^2 m)); the others an SVD of size ``n (n + m)``; both cached on the target's array
    bytes, so equal targets built anew hit the cache.
    """
    return _family_dim(_target_key(target))


GENERIC_RTOL = 1e-3
"""A Krylov block counts as full rank for :func:`_generic_family_dim` when its smallest singular
value (after projection) is above this times ``max(1, ||A_d||) ||B_d||``; nearer pairs go to
the SVD. Measured: refined targets of the battery's scipy-car plant (integrator chains) have
blocks at 2e-6 - 6e-5 and an SVD nullity of 2 (a near-family that ``best_member`` uses), so 1e-6
changed their gains; random (20, 4) plants have blocks far above 1e-3."""


def _generic_family_dim(Ad: np.ndarray, Bd: np.ndarray) -> int | None:
    """``r (m - r)`` when (Ad, Bd) clearly has the generic controllability indices (``q + 1``
    for r inputs, ``q`` for ``m - r``, ``n = q m + r``), else None (undecided: the SVD of
    :func:`_family_dim` decides).

    Block Arnoldi on the Krylov space: each of the first q steps must add m directions, the
    last one the remaining r (the complement of the first q m has dimension r, so no more can
    come). O(q n^2 m) instead of the O((n (n + m))^3) SVD, which at n = 20, m = 4 took 30 ms
    for every new target (the refined target of every window is new).
    """
    n, m = Bd.shape
    q, r = divmod(n, m)
    tol = GENERIC_RTOL * max(1.0, float(np.linalg.norm(Ad, 2))) * float(np.linalg.norm(Bd, 2))
    basis = np.zeros((n, 0))
    block = Bd
    for j in range(q + (r > 0)):
        block = block - basis @ (basis.T @ block)
        U, sv, _ = np.linalg.svd(block, full_matrices=False)
        want = m if j < q else r
        if sv.size < want or not sv[want - 1] > tol:
            return None
        new = U[:, :want]
        basis = np.hstack([basis, new])
        block = Ad @ new
    return r * (m - r)


@lru_cache(maxsize=64)
def _family_dim(key: tuple[bytes, bytes, tuple[int, int]]) -> int:
    """The nullity of :func:`family_dim`: :func:`_generic_family_dim`, else by an SVD of size
    ``n (n + m)``."""
    Ad, Bd = _from_key(key)
    d = _generic_family_dim(Ad, Bd)
    if d is not None:
        return d
    n, m = Bd.shape
    L, Sc = _coupling_bases(key) if n % m else (np.zeros((m, 0)), np.zeros((m, 0)))
    eye = np.eye(n)
    # vec (row-major) of S Bd, S Ad - Ad S, Bd G, Bd L Z Sc^T as linear maps of the unknowns
    Zmap = -np.kron(Bd @ L, Sc)
    L_ = np.block([
        [np.kron(eye, Bd.T), np.zeros((n * m, m * n)), Zmap],
        [np.kron(eye, Ad.T) - np.kron(Ad, eye), np.kron(Bd, eye), np.zeros((n * n, Zmap.shape[1]))],
    ])
    sv = np.linalg.svd(L_, compute_uv=False)
    return int(L_.shape[1] - np.sum(sv > 1e-9 * sv[0]))

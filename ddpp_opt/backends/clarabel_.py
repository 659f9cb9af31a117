"""Clarabel called on the library's own conic data: the fast path of :mod:`.cvxpy_`.

The compressed problems of :mod:`.cvxpy_` have a fixed, small set of constraint kinds, so
their solver data can be written down directly instead of asking CVXPY to compile them.
Clarabel solves

.. math::

    \\min_x \\tfrac12 x^T P x + q^T x \\quad \\text{s.t.} \\quad A x + s = b,\\; s \\in K,

and the problem of a :class:`~ddpp_opt.backends.cvxpy_.Structure` is posed, as CVXPY poses
``sum_squares`` for a solver with a quadratic objective, in ``x = (y, r)`` with the residual
``r = A y - b`` as extra variables (no ``A^T A``, whose condition number is squared):

=====================  ==============================================  =====================
constraint             rows of ``A x + s = b``                         cone
=====================  ==============================================  =====================
``r = A y - b``        ``[A, -I] x + s = b``                           zero, ``rows``
``|E_F y| <= f_max``   ``[E_F; -E_F] y + s = f_max 1``                 nonnegative, ``2 m n``
``||E_F y|| <= c``     ``s = (c, E_F y)``                              second order, ``1 + m n``
``sigma_max(F) <= c``  ``s = svec([[c I_m, F], [F^T, c I_n]])``        PSD, ``m + n``
``M + M^T >= 2 eps I`` ``s = svec(M + M^T - 2 eps I)``                 PSD, ``n``
``sigma_max(M) <= t``  ``s = svec([[t I_n, M], [M^T, t I_n]])``        PSD, ``2 n``
=====================  ==============================================  =====================

with ``P = diag(0, 2 I)`` (so that ``x^T P x / 2 = ||r||^2``) and ``q = 0``; ``F`` and
``M`` are ``E_F y`` and ``G y + g`` reshaped row-major. ``svec`` is Clarabel's vectorization
of a symmetric matrix for ``PSDTriangleConeT``: the upper triangle by columns, the entries off
the diagonal times ``sqrt(2)`` (so that ``svec(S) . svec(T) = trace(S T)``).

Only the sizes, the cones and ``P`` are fixed per structure (:class:`ConicData`, cached by
:mod:`.cvxpy_`); ``A`` and ``b`` are filled for every solve from the Parameter values, by
index arrays built once. ``tests/test_cvxpy.py`` cross-checks the solutions against CVXPY's
``Problem.solve`` for every structure.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InvalidParameterError

if TYPE_CHECKING:
    from .cvxpy_ import Structure

__all__ = ["CVXPY_STATUS", "ConicData", "svec_index"]

CVXPY_STATUS: dict[str, str] = {
    "Solved": "optimal",
    "AlmostSolved": "optimal_inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible_inaccurate",
    "DualInfeasible": "unbounded",
    "AlmostDualInfeasible": "unbounded_inaccurate",
    "MaxIterations": "user_limit",
    "MaxTime": "user_limit",
    "NumericalError": "solver_error",
    "InsufficientProgress": "solver_error",
    "Unsolved": "solver_error",
}
"""Clarabel's status names onto CVXPY's status strings (as CVXPY's Clarabel interface maps
them), so that both paths report the same status and message."""


def svec_index(d: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column of each entry of Clarabel's ``svec`` of a d x d symmetric matrix.

    The upper triangle column by column: (0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2), ...

    >>> [tuple(map(int, rc)) for rc in zip(*svec_index(3))]
    [(0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2)]
    """
    cols, rows = np.tril_indices(d)
    return rows, cols


@dataclass(frozen=True)
class _Lmi:
    """``S(y) >= 0`` as rows of a PSD triangle cone.

    Each ``svec`` entry ``k`` of ``S`` is ``w_k (src[ia_k] + src[ib_k] + diag_k * bound)``,
    where ``src`` are the rows of the source map (``G``/``g`` or ``E_F``) with a zero row
    appended (index -1 picks it) and ``w_k`` is 1 on the diagonal, ``sqrt(2)`` off it.
    """

    source: str  # "G" (M = reshape(G y + g)) or "EF" (F = reshape(E_F y))
    bound: str  # the Parameter on the diagonal
    factor: float  # ... times this
    ia: np.ndarray
    ib: np.ndarray
    diag: np.ndarray
    weight: np.ndarray

    @property
    def dim(self) -> int:
        """The side d of the matrix (``ia`` has d (d + 1) / 2 entries)."""
        return int(round((np.sqrt(8 * self.ia.size + 1) - 1) / 2))


def _symmetric_part(n: int) -> _Lmi:
    """``M + M^T - 2 eps I`` with ``M = reshape(G y + g, (n, n))``."""
    r, c = svec_index(n)
    return _Lmi("G", "eps", -2.0, r * n + c, c * n + r, (r == c).astype(float),
                np.where(r == c, 1.0, np.sqrt(2.0)))


def _norm_block(p: int, q: int, source: str, bound: str) -> _Lmi:
    """``[[c I_p, X], [X^T, c I_q]]`` (``sigma_max(X) <= c``), X p x q row-major."""
    r, c = svec_index(p + q)
    corner = (r < p) & (c >= p)
    ia = np.where(corner, r * q + (c - p), -1)
    return _Lmi(source, bound, 1.0, ia, np.full_like(ia, -1), (r == c).astype(float),
                np.where(r == c, 1.0, np.sqrt(2.0)))


@dataclass
class ConicData:
    """Clarabel's problem data for one :class:`~ddpp_opt.backends.cvxpy_.Structure`.

    Built once per structure (sizes, cones, ``P`` and the index arrays of the LMIs);
    :meth:`problem_data` fills ``A`` and ``b`` for given Parameter values and :meth:`solve`
    calls ``clarabel.DefaultSolver``. ``settings`` are applied to ``clarabel.DefaultSettings``
    (``verbose`` is off).

    Raises
    ------
    InvalidParameterError
        A key of ``settings`` that is not a Clarabel setting, or a value of the wrong type.
    """

    structure: Structure
    settings: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        import clarabel
        import scipy.sparse as sp

        s = self.structure
        mn = s.m * s.n
        self.nx = s.cols + s.rows
        self.soc = bool(s.f_norm) and not (s.f_norm == "spectral" and s.m > 1)
        self.lmis: list[_Lmi] = []
        if s.f_norm and not self.soc:
            self.lmis.append(_norm_block(s.m, s.n, "EF", "f_norm_max"))
        if s.lmi:
            self.lmis.append(_symmetric_part(s.n))
            if s.t_max:
                self.lmis.append(_norm_block(s.n, s.n, "G", "t_max"))
        self.cones: list[Any] = [clarabel.ZeroConeT(s.rows)]
        if s.f_box:
            self.cones.append(clarabel.NonnegativeConeT(2 * mn))
        if self.soc:
            self.cones.append(clarabel.SecondOrderConeT(1 + mn))
        self.cones += [clarabel.PSDTriangleConeT(lmi.dim) for lmi in self.lmis]
        self.nrows = (s.rows + (2 * mn if s.f_box else 0) + (1 + mn if self.soc else 0)
                      + sum(lmi.ia.size for lmi in self.lmis))
        diag = np.arange(s.cols, self.nx)
        self.P = sp.csc_array((np.full(s.rows, 2.0), (diag, diag)), shape=(self.nx, self.nx))
        self.q = np.zeros(self.nx)
        self.clarabel_settings = clarabel.DefaultSettings()
        self.clarabel_settings.verbose = False
        for key, value in self.settings.items():
            try:
                setattr(self.clarabel_settings, key, value)
            except (AttributeError, TypeError) as exc:  # unknown setting / wrong type
                raise InvalidParameterError(
                    f"settings: {key}={value!r} is not a Clarabel setting ({exc})") from exc

    def problem_data(self, values: dict[str, Any]) -> tuple[Any, np.ndarray, Any, np.ndarray]:
        """``(P, q, A, b)`` for the given Parameter values (``P`` upper triangular, CSC)."""
        import scipy.sparse as sp

        s = self.structure
        A = np.zeros((self.nrows, self.nx))
        b = np.zeros(self.nrows)
        A[:s.rows, :s.cols] = values["A"]
        A[:s.rows, s.cols:] = -np.eye(s.rows)
        b[:s.rows] = values["b"]
        row = s.rows
        if s.f_box:
            EF = values["EF"]
            A[row:row + 2 * EF.shape[0], :s.cols] = np.vstack([EF, -EF])
            b[row:row + 2 * EF.shape[0]] = values["f_max"]
            row += 2 * EF.shape[0]
        if self.soc:
            b[row] = values["f_norm_max"]
            A[row + 1:row + 1 + s.m * s.n, :s.cols] = -values["EF"]
            row += 1 + s.m * s.n
        for lmi in self.lmis:
            lin = np.vstack([values[lmi.source], np.zeros(s.cols)])
            const = np.append(values["g"] if lmi.source == "G" else np.zeros(s.m * s.n), 0.0)
            w = lmi.weight
            A[row:row + w.size, :s.cols] = -w[:, None] * (lin[lmi.ia] + lin[lmi.ib])
            b[row:row + w.size] = w * (const[lmi.ia] + const[lmi.ib]
                                       + lmi.factor * float(values[lmi.bound]) * lmi.diag)
            row += w.size
        return self.P, self.q, sp.csc_array(A), b

    def solve(self, values: dict[str, Any]) -> tuple[Any, float]:
        """Clarabel's solution for the given values and the seconds spent building the data."""
        import clarabel

        t0 = time.perf_counter()
        P, q, A, b = self.problem_data(values)
        t1 = time.perf_counter()
        result = clarabel.DefaultSolver(P, q, A, b, self.cones, self.clarabel_settings).solve()
        return result, t1 - t0

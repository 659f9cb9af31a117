"""The dissertation's error measures (2.18)-(2.21), (3.36)-(3.39).

Norms are spectral (2-)norms: with them the printed matrices (3.31)-(3.32) reproduce Table
3.1's initial column (dA1 = 0.5317, dB1 = 0.0025). Eigenvalues are paired as the dissertation
does (both sets sorted like MATLAB ``sort``: by magnitude, ties by phase in (-pi, pi]) or, with
``pairing="optimal"``, by the one-to-one pairing that minimises the largest distance.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from .validate import as_float, as_int, as_matrix, as_poles, check_choice

__all__ = [
    "METRICS",
    "bottleneck",
    "eig_distance",
    "eig_error",
    "evaluate",
    "impulse_error",
    "matlab_sort",
    "model_error",
    "pole_error",
    "spectral_radius",
    "tracking_errors",
]

METRICS = ("dlambda_Ad", "dA", "dB", "dlambda_A", "dG")
"""Metric keys of :func:`evaluate`, in Table 3.1 order."""


def matlab_sort(values: Any, axis: int | None = None) -> np.ndarray:
    """Sort complex values like MATLAB ``sort``: by magnitude, ties by angle in (-pi, pi].

    Real values (including ``-0.0`` imaginary parts) get angle 0 or pi, as in MATLAB.
    ``axis=None`` sorts the flattened values; an axis sorts along it (e.g. ``-1`` for the
    eigenvalues of a stack of matrices, one row each).
    """
    v = np.asarray(values, dtype=complex)
    if axis is None:
        v, axis = v.ravel(), -1
    v = np.where(v.imag == 0, v.real + 0j, v)  # -0.0j would give angle -pi
    order = np.lexsort((np.angle(v), np.abs(v)), axis=axis)
    return np.take_along_axis(v, order, axis=axis)


def eig_distance(a: Any, b: Any, pairing: str = "sorted") -> float:
    """Largest distance between paired elements of two equally long sets of eigenvalues.

    ``pairing="sorted"`` pairs them after :func:`matlab_sort` (the dissertation's reading of
    (2.19), (3.36), (3.38)); ``"optimal"`` uses the bottleneck assignment (the pairing that
    minimises the largest distance, :func:`bottleneck`; inf for non-finite values), which is
    never larger.
    """
    check_choice("pairing", pairing, ("sorted", "optimal"))
    a = np.asarray(a, dtype=complex).ravel()
    b = np.asarray(b, dtype=complex).ravel()
    if a.size != b.size:
        from .errors import DimensionError

        raise DimensionError(f"eigenvalues: expected equal counts, got {a.size} and {b.size}")
    if pairing == "sorted":
        return float(np.max(np.abs(matlab_sort(a) - matlab_sort(b))))
    return bottleneck(a, b)


def bottleneck(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance of the pairing of two eigenvalue sets that minimises it (with fewer
    elements in ``a``: each matched to a distinct element of ``b``); inf when a value is not
    finite (the eigenvalues of a failed model)."""
    D = np.abs(np.asarray(a, complex)[:, None] - np.asarray(b, complex)[None, :])
    if not np.isfinite(D).all():
        return float("inf")
    # between the largest row (/ column, every point matched) minimum and the largest distance
    # of the min-sum matching; distinct nearest points attain the first; often the two agree
    low = float(D.min(axis=1).max())
    if np.unique(D.argmin(axis=1)).size == D.shape[0]:
        return low
    low = max(low, float(D.min(axis=0).max())) if D.shape[0] == D.shape[1] else low
    r, c = linear_sum_assignment(D)
    high = float(D[r, c].max())
    if high <= low:
        return high
    thr = np.unique(D[(D >= low) & (D <= high)])
    lo, hi = 0, thr.size - 1
    while lo < hi:  # smallest threshold that admits a perfect matching
        mid = (lo + hi) // 2
        r, c = linear_sum_assignment(D > thr[mid])
        if (D[r, c] > thr[mid]).any():
            lo = mid + 1
        else:
            hi = mid
    return float(thr[lo])


def model_error(estimate: Any, true: Any) -> float:
    """``||estimate - true||_2``, (2.18) and (3.37) (spectral norm)."""
    E = as_matrix("estimate", estimate)
    T = as_matrix("true", true, rows=E.shape[0], cols=E.shape[1])
    return float(np.linalg.norm(E - T, 2))


def pole_error(A: Any, B: Any, F: Any, poles: Any, pairing: str = "sorted") -> float:
    """``max_j |lambda_j(A + B F) - p_j|``, (2.19) and (3.36), with (A, B) the true plant."""
    A = as_matrix("A", A)
    B = as_matrix("B", B, rows=A.shape[0])
    F = as_matrix("F", F, rows=B.shape[1], cols=A.shape[0])
    p = as_poles("poles", poles, n=A.shape[0])
    return eig_distance(np.linalg.eigvals(A + B @ F), p, pairing)


def eig_error(A_true: Any, A_est: Any, pairing: str = "sorted") -> float:
    """``max_j |lambda_j(A) - lambda_j(A~)|``, (3.38)."""
    A = as_matrix("A_true", A_true)
    E = as_matrix("A_est", A_est, rows=A.shape[0], cols=A.shape[1])
    return eig_distance(np.linalg.eigvals(A), np.linalg.eigvals(E), pairing)


def char_poly_error(M: Any, poles: Any) -> float:
    """Relative error of the characteristic polynomial of M (a square matrix, or its
    eigenvalues as a 1-D array) against the one of ``poles``.

    ``max |coef(det(sI - M)) - coef(prod (s - p_i))| / max(1, max |coef|)``: symmetric functions
    of the eigenvalues, well conditioned even for repeated poles, where the eigenvalues
    themselves split by ``eps^(1/k)`` (the self-check of :func:`ddpp_opt.place`).
    """
    M = np.asarray(M)
    want = _poly(np.asarray(poles, dtype=complex)).real
    got = _poly(np.linalg.eigvals(M) if M.ndim == 2 else np.ravel(M)).real
    return float(np.max(np.abs(got - want)) / max(1.0, float(np.max(np.abs(want)))))


def _poly(roots: np.ndarray) -> np.ndarray:
    """``np.poly`` of a 1-D array of roots: the coefficients of ``prod (s - r_i)``, highest
    first, by the same recurrence ``c <- c - r_i [0, c]`` in place (np.poly convolves once per
    root and sorts the roots to test for conjugate pairs: 2x the time at n = 20)."""
    c = np.zeros(roots.size + 1, dtype=np.result_type(roots.dtype, float))
    c[0] = 1.0
    for i, z in enumerate(roots.tolist()):
        c[1: i + 2] -= z * c[: i + 1]
    return c


def spectral_radius(M: Any) -> float:
    """``rho(M) = max_j |lambda_j(M)|``, (2.21)."""
    return float(np.max(np.abs(np.linalg.eigvals(as_matrix("M", M)))))


def impulse_error(A_est: Any, B_est: Any, A: Any, B: Any, steps: int = 10,
                  h: float | None = None) -> float:
    """``sqrt(sum_{k=0}^{steps} ||x_est(k) - x(k)||^2)``, (3.39).

    Two readings of the impulse response of ``G(z) = (zI - A)^-1 B`` (C = I):

    * ``h = None``: ``x(k) = A^k B``, the state after a unit input impulse at ``k = -1``.
    * ``h`` given: MATLAB's ``impulse`` for a discrete system with sample time h, the response to
      a unit-*area* pulse: ``x(0) = 0``, ``x(k) = A^(k-1) B / h``. This is the reading that
      reproduces Table 3.1 (initial dG1 = 42.333 from the printed (3.31)-(3.32) with h = 0.1;
      ``h = None`` gives 8.2), see docs/readings.md.

    For several inputs the norm is the Frobenius norm of the ``n x m`` response.
    """
    A = as_matrix("A", A)
    B = as_matrix("B", B, rows=A.shape[0])
    Ae = as_matrix("A_est", A_est, rows=A.shape[0], cols=A.shape[1])
    Be = as_matrix("B_est", B_est, rows=B.shape[0], cols=B.shape[1])
    steps = as_int("steps", steps, lo=0)
    scale = 1.0 if h is None else 1.0 / as_float("h", h, lo=0.0, lo_open=True)
    total, x, xe = 0.0, B * scale, Be * scale
    for _ in range(steps + (0 if h is None else -1) + 1):
        total += float(np.sum((xe - x) ** 2))
        x, xe = A @ x, Ae @ xe
    return float(np.sqrt(total))


def evaluate(F: Any, A_est: Any, B_est: Any, A: Any, B: Any, poles: Any,
             pairing: str = "sorted", h: float | None = None) -> dict[str, float]:
    """All Table 3.1 metrics of an estimate (F, A_est, B_est) against the true (A, B).

    ``h`` selects the reading of dG (see :func:`impulse_error`); pass the sampling period to
    compare with the dissertation's tables.

    Returns
    -------
    dict
        ``dlambda_Ad`` (3.36), ``dA``, ``dB`` (3.37), ``dlambda_A`` (3.38), ``dG`` (3.39).
        Non-finite estimates give ``inf`` entries.
    """
    Ae, Be, Fm = (np.asarray(a, dtype=float) for a in (A_est, B_est, F))
    out = {"dlambda_Ad": np.inf, "dA": np.inf, "dB": np.inf, "dlambda_A": np.inf, "dG": np.inf}
    if np.isfinite(Fm).all():
        out["dlambda_Ad"] = pole_error(A, B, Fm, poles, pairing)
    if np.isfinite(Ae).all() and np.isfinite(Be).all():
        out["dA"] = model_error(Ae, A)
        out["dB"] = model_error(Be, B)
        out["dlambda_A"] = eig_error(A, Ae, pairing)
        with np.errstate(over="ignore", invalid="ignore"):
            g = impulse_error(Ae, Be, A, B, h=h)
        out["dG"] = g if np.isfinite(g) else np.inf
    return out


def _time_first(a: np.ndarray) -> np.ndarray:
    """A ``(..., K)`` stack as a contiguous ``(K, ...)`` one."""
    return np.ascontiguousarray(np.moveaxis(a, -1, 0))


def tracking_errors(run: Any, A: Any, B: Any, F0: Any, poles: Any) -> dict[str, np.ndarray]:
    """Per-step errors of Figs. 4.3 / 4.5 against the plant's linearization ``(A, B)``.

    Parameters
    ----------
    run : OnlineRun
        A run of :func:`ddpp_opt.simulate.run_online` (time the last axis of ``F``, ``A``,
        ``B``, ``x``).
    A, B : array_like
        The plant's linearization.
    F0 : array_like, shape (m, n)
        The ideal gain (:func:`ddpp_opt.regression.two_step.ideal_gain`).
    poles : sequence of complex

    Returns
    -------
    dict of str to ndarray, each of length ``run.steps``
        ``dA``, ``dB``: (2.18) ``||A(k) - A||_2``, ``||B(k) - B||_2``; ``dlambda``: (2.19)
        ``max_j |lambda_j(A + B F(k)) - p_j|`` (MATLAB-sorted pairing, as
        :func:`pole_error`); ``rho``: (2.21) ``rho(A + B F(k))``;
        ``F_err``: ``||F(k) - F0||_2``; ``x_norm``: ``||x(k)||_2`` of the true state.
    """
    A = as_matrix("A", A)
    n = A.shape[0]
    A = as_matrix("A", A, cols=n)
    B = as_matrix("B", B, rows=n)
    F0 = as_matrix("F0", F0, rows=B.shape[1], cols=n, allow_vector=B.shape[1] == 1)
    target = matlab_sort(as_poles("poles", poles, n=n))
    Fk = _time_first(run.F)
    lam = matlab_sort(np.linalg.eigvals(A[None] + B[None] @ Fk), axis=-1)
    return {
        "dA": np.linalg.norm(_time_first(run.A) - A[None], 2, axis=(1, 2)),
        "dB": np.linalg.norm(_time_first(run.B) - B[None], 2, axis=(1, 2)),
        "dlambda": np.abs(lam - target[None]).max(axis=1),
        "rho": np.abs(lam).max(axis=1),
        "F_err": np.linalg.norm(Fk - F0[None], 2, axis=(1, 2)),
        "x_norm": np.linalg.norm(run.x[:, : run.steps], axis=0),
    }

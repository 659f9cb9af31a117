"""Euler-Lagrange equations of motion, linearization and zero-order-hold discretization.

A mechanical model is written as energies and forces only: generalized coordinates ``q``,
velocities ``qdot``, kinetic energy ``T(q, qdot)``, potential energy ``V(q)`` and a generalized
force ``Q(q, qdot, u)`` (motor torque, back-EMF, friction), all CasADi ``SX`` expressions. The
equations of motion follow by symbolic differentiation of ``L = T - V``:

    M(q) qddot = Q(q, qdot, u) + b(q, qdot),
    M = d2L/dqdot2,   b = dL/dq - (d/dq dL/dqdot) qdot,

which is the Lagrange equation ``d/dt(dL/dqdot) - dL/dq = Q`` with
``d/dt(dL/dqdot) = M qddot + (d/dq dL/dqdot) qdot`` (Appendix A, e.g. (A.29)-(A.34)).
With ``x = [q; qdot]`` the state equation is ``xdot = f(x, u) = [qdot; M^-1 (Q + b)]``.

CasADi is imported here, never by ``import ddpp_opt``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg

from ..errors import DimensionError, InvalidParameterError, NonFiniteError
from ..validate import as_float, as_matrix, as_vector

__all__ = ["EquationsOfMotion", "c2d", "euler_lagrange", "linearize"]


@dataclass(frozen=True)
class EquationsOfMotion:
    """Equations of motion derived by :func:`euler_lagrange`.

    Attributes
    ----------
    f : casadi.Function
        ``xdot = f(x, u)`` with ``x = [q; qdot]`` (``2 n_q`` states, ``n_u`` inputs).
    mass : casadi.Function
        ``M(q)``, the ``n_q x n_q`` mass matrix ``d2L/dqdot2``.
    bias : casadi.Function
        ``b(q, qdot) = dL/dq - (d/dq dL/dqdot) qdot`` (gravity, Coriolis and centrifugal terms),
        so that ``M qddot = Q + b``.
    force : casadi.Function
        ``Q(q, qdot, u)``, the generalized force.
    energy : casadi.Function
        ``E(q, qdot) = T + V``, the total mechanical energy.
    n_q, n_u : int
        Number of generalized coordinates and of inputs.
    """

    f: Any
    mass: Any
    bias: Any
    force: Any
    energy: Any
    n_q: int
    n_u: int


def _column(name: str, value: Any, size: int | None = None, symbolic: bool = False) -> ca.SX:
    if not isinstance(value, ca.SX):
        raise InvalidParameterError(
            f"{name}: expected a casadi.SX expression, got {type(value).__name__}")
    if value.shape[1] != 1 or (size is not None and value.shape[0] != size):
        want = "a column" if size is None else f"shape ({size}, 1)"
        raise DimensionError(f"{name}: expected {want}, got shape {value.shape}")
    if symbolic and not all(value[i].is_symbolic() for i in range(value.shape[0])):
        raise InvalidParameterError(f"{name}: expected purely symbolic entries (casadi.SX.sym)")
    return value


def euler_lagrange(
    q: ca.SX, qdot: ca.SX, T: ca.SX, V: ca.SX, Q: ca.SX, u: ca.SX
) -> EquationsOfMotion:
    """Derive the equations of motion from energies and a generalized force.

    Parameters
    ----------
    q, qdot : casadi.SX, shape (n_q, 1)
        Symbolic generalized coordinates and velocities (``casadi.SX.sym``).
    T : casadi.SX, scalar
        Kinetic energy ``T(q, qdot)``.
    V : casadi.SX, scalar
        Potential energy ``V(q)``.
    Q : casadi.SX, shape (n_q, 1)
        Generalized force ``Q(q, qdot, u)`` (non-conservative: motor torque, back-EMF, friction).
    u : casadi.SX, shape (n_u, 1)
        Symbolic inputs.

    Returns
    -------
    EquationsOfMotion
        ``f``, ``mass``, ``bias``, ``force`` and ``energy`` as CasADi Functions.

    Raises
    ------
    InvalidParameterError
        An argument is not a CasADi SX expression, a coordinate is not a pure symbol, or the
        potential depends on ``qdot``.
    DimensionError
        Inconsistent sizes.
    """
    q = _column("q", q, symbolic=True)
    n = q.shape[0]
    qdot = _column("qdot", qdot, n, symbolic=True)
    u = _column("u", u, symbolic=True)
    for name, e in (("T", T), ("V", V)):
        if not isinstance(e, ca.SX):
            raise InvalidParameterError(
                f"{name}: expected a casadi.SX expression, got {type(e).__name__}")
        if e.shape != (1, 1):
            raise DimensionError(f"{name}: expected a scalar expression, got shape {e.shape}")
    if ca.depends_on(V, qdot):
        raise InvalidParameterError("V: the potential energy must not depend on qdot")
    Q = _column("Q", Q, n)
    L = T - V
    p = ca.gradient(L, qdot)                    # dL/dqdot
    M = ca.jacobian(p, qdot)                    # d2L/dqdot2
    b = ca.gradient(L, q) - ca.jacobian(p, q) @ qdot
    qddot = ca.solve(M, Q + b)
    x = ca.vertcat(q, qdot)
    xdot = ca.cse(ca.vertcat(qdot, qddot))  # common subexpressions: fewer operations per call
    return EquationsOfMotion(
        f=ca.Function("f", [x, u], [xdot], ["x", "u"], ["xdot"]),
        mass=ca.Function("M", [q], [M], ["q"], ["M"]),
        bias=ca.Function("b", [q, qdot], [b], ["q", "qdot"], ["b"]),
        force=ca.Function("Q", [q, qdot, u], [Q], ["q", "qdot", "u"], ["Q"]),
        energy=ca.Function("E", [q, qdot], [T + V], ["q", "qdot"], ["E"]),
        n_q=n,
        n_u=u.shape[0],
    )


def _sizes(f: Any) -> tuple[int, int]:
    if not isinstance(f, ca.Function) or f.n_in() != 2 or f.n_out() < 1:
        raise InvalidParameterError(
            f"f: expected a casadi.Function f(x, u) -> xdot, got {type(f).__name__}")
    n, m = f.size1_in(0), f.size1_in(1)
    if f.size1_out(0) != n or f.size2_out(0) != 1:
        raise DimensionError(f"f: expected an output of shape ({n}, 1), got {f.size_out(0)}")
    return n, m


def linearize(
    f: Any, x_eq: Any, u_eq: Any, *, tol: float = 1e-9
) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians ``Ac = df/dx``, ``Bc = df/du`` at an equilibrium (CasADi differentiation).

    Parameters
    ----------
    f : casadi.Function
        ``xdot = f(x, u)``.
    x_eq, u_eq : array_like
        The equilibrium ``(x*, u*)``.
    tol : float
        ``x*`` is accepted as an equilibrium when ``|f(x*, u*)|_inf <= tol``.

    Returns
    -------
    Ac : ndarray, shape (n, n)
    Bc : ndarray, shape (n, m)

    Raises
    ------
    InvalidParameterError
        ``f`` is not a CasADi Function or ``(x_eq, u_eq)`` is not an equilibrium.
    DimensionError
        ``x_eq`` or ``u_eq`` has the wrong length.
    """
    n, m = _sizes(f)
    x0 = as_vector("x_eq", x_eq, size=n)
    u0 = as_vector("u_eq", u_eq, size=m)
    tol = as_float("tol", tol, lo=0.0)
    x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
    xdot = f(x, u)
    jac = ca.Function("linearization", [x, u], [xdot, ca.jacobian(xdot, x), ca.jacobian(xdot, u)])
    f0, Ac, Bc = (np.array(v, dtype=float) for v in jac(x0, u0))
    if np.abs(f0).max(initial=0.0) > tol:
        raise InvalidParameterError(
            f"x_eq: (x_eq, u_eq) is not an equilibrium, |f(x_eq, u_eq)|_inf = "
            f"{np.abs(f0).max():.3g} > tol = {tol:.3g}")
    return Ac, Bc.reshape(n, m)


def c2d(Ac: Any, Bc: Any, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization: ``expm([[Ac, Bc], [0, 0]] h) = [[A, B], [0, I]]``.

    Parameters
    ----------
    Ac : array_like, shape (n, n)
    Bc : array_like, shape (n, m)
    h : float
        Sampling period (> 0).

    Returns
    -------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)

    Raises
    ------
    NonFiniteError
        The discretization overflows (an unstable mode over a very long period ``h``).
    """
    Ac = as_matrix("Ac", Ac)
    n = Ac.shape[0]
    Ac = as_matrix("Ac", Ac, cols=n)
    Bc = as_matrix("Bc", Bc, rows=n)
    h = as_float("h", h, lo=0.0, lo_open=True)
    m = Bc.shape[1]
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = Ac, Bc
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        E = scipy.linalg.expm(aug * h)
    if not np.isfinite(E).all():
        raise NonFiniteError(
            f"h: the zero-order hold overflows at h = {h:g} s (the exponential of the model's "
            f"fastest mode, {np.max(np.linalg.eigvals(Ac).real):.4g} 1/s, exceeds the float "
            "range); use a smaller sampling period")
    return E[:n, :n], E[:n, n:]

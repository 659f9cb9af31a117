"""Convex bounds on the gain F for the least-squares formulations (``ls``, ``ridge``).

Options (keyword-only, on :class:`~ddpp_opt.regression.LS` and
:class:`~ddpp_opt.regression.Ridge`, solved on the CVXPY backend):

``f_max``
    Elementwise actuator-style bound ``|F_ij| <= f_max``.
``f_norm_max`` with ``f_norm``
    Gain-size bound ``||F|| <= f_norm_max``; ``f_norm="spectral"`` (default) bounds the largest
    singular value, i.e. ``||F x||_2 <= f_norm_max ||x||_2`` for every state (an LMI when
    m > 1), ``f_norm="fro"`` the Frobenius norm (a second-order cone). For m = 1 both are the
    Euclidean norm of the row.

What "infeasible" means. The bounded regression itself is always feasible (``F = 0`` is inside
every bound), but a bounded gain that no longer satisfies the identity (1.15) does not place the
poles on the plant, only on the identified model: a silently wrong gain. So when a bound is
active (the unbounded solution violates it), the identity residual of the bounded solution is
compared with what the noise allows: ``r_b^2 <= r_u^2 + p s^2 F_{p, nN-p}(0.99) + (1e-7 ||U||)^2``
with ``r_u`` the residual of the same formulation without bounds, ``s^2 = r_ls^2 / (nN - p)``
the noise level of the LS fit (``r_ls = |R[p, p]|``) and ``F_{.,.}`` the F-distribution quantile
(the 99 % confidence region of least squares, treating the residuals as iid). Above that, the
bounds contradict the data and the placement has ``Status.INFEASIBLE`` (the bounded solution is
kept in ``info["eta_bounded"]``); below it, the bounds act as prior knowledge and the bounded
solution is returned. With noiseless data any bound that moves the gain by more than about
1e-7 (relative) is infeasible.

F bounds need the gain to be a linear function of the unknowns: with input-coupling unknowns
(multi-input, unequal controllability indices) ``F = W^-1 F~`` is not, and the solution is not
unique (family dimension d > 0), so bounds are rejected there.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..backends import cvxpy_
from ..errors import InvalidParameterError
from ..identity import IdentityProblem
from ..result import Status
from ..validate import as_float, check_choice
from .base import Formulation, Solution
from .kinds import Conic, Posed
from .registry import Kind, register_solver

__all__ = ["GainBounded", "BOUND_LEVEL", "solve_compressed", "solve_conic"]

BOUND_LEVEL = 0.99
"""Confidence level of the residual test for active gain bounds."""
BOUND_FLOOR = 1e-7
"""Relative residual increase always accepted (solver accuracy)."""
B_NORM = 100.0
"""``||b||`` of the problem handed to the solver, so that Clarabel's absolute tolerances (1e-8)
mean the same for any data scale. In a sweep of 792 bounded and LMI problems, inactive bounds
moved eta by at most 1e-9 with 100 (1e-6 with ``||b|| = 1``, the solver stopping early)."""


def solve_compressed(problem: IdentityProblem, structure: cvxpy_.Structure,
                     values: dict[str, Any], E: np.ndarray, e0: np.ndarray | float,
                     solver: str | None) -> tuple[np.ndarray | None, Solution]:
    """Solve a compressed problem on CVXPY and map ``y`` back to ``eta = E y + e0``.

    The problem is solved in ``y' = y / beta`` with ``beta = ||b|| / B_NORM`` (every term is
    linear in y, so b and the gain bounds are divided by beta and G is multiplied by it): the
    solver's absolute tolerances then mean the same whatever the scale of the data.

    Returns ``(eta, solution)``; ``eta`` is None unless the status is ok.
    """
    beta = float(np.linalg.norm(values["b"])) / B_NORM
    beta = beta if np.isfinite(beta) and beta > 0 else 1.0
    scaled = dict(values, b=values["b"] / beta)
    for key in ("f_max", "f_norm_max"):
        if key in scaled:
            scaled[key] = scaled[key] / beta
    if "G" in scaled:
        scaled["G"] = scaled["G"] * beta
    res = cvxpy_.solve_lsq(structure, scaled, solver)
    eta = None if res.y is None else E @ (beta * res.y) + e0
    return eta, Solution(eta, res.status, res.message, setup=res.setup, solve=res.solve,
                         info=res.info)


@register_solver(Kind.CONIC, "cvxpy")
def solve_conic(posed: Conic, options: Mapping[str, Any]) -> Solution:
    """The registered CVXPY solver of conic problems (:func:`solve_compressed`)."""
    return solve_compressed(posed.problem, posed.structure, posed.values, posed.E, posed.e0,
                            posed.solver)[1]


@dataclass(frozen=True, kw_only=True)
class GainBounded(Formulation):
    """Base of the formulations that accept convex bounds on F (see the module docstring).

    Parameters
    ----------
    f_max : float, optional
        ``|F_ij| <= f_max`` for every entry.
    f_norm_max : float, optional
        ``||F|| <= f_norm_max`` in the norm ``f_norm``.
    f_norm : {"spectral", "fro"}
        The norm of ``f_norm_max``.
    solver : str, optional
        CVXPY solver (``"CLARABEL"`` default, ``"SCS"``, ``"OSQP"``, ``"ECOS"`` when
        installed); only with ``backend="cvxpy"``.
    """

    f_max: float | None = None
    f_norm_max: float | None = None
    f_norm: str = "spectral"
    solver: str | None = None

    def __post_init__(self) -> None:
        for name in ("f_max", "f_norm_max"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, as_float(name, value, lo=0.0, lo_open=True))
        check_choice("f_norm", self.f_norm, ("spectral", "fro"))
        object.__setattr__(self, "solver", cvxpy_.check_solver(self.solver))

    def in_units(self, scaling: Any) -> GainBounded | None:
        """Gain bounds are in the user's units and not invariant under a diagonal change of
        units: no normalization with bounds."""
        return None if self.bounded else self

    @property
    def bounded(self) -> bool:
        """True when a gain bound is set."""
        return self.f_max is not None or self.f_norm_max is not None

    def required_backend(self) -> tuple[str, str] | None:
        """Bounds or ``solver`` need (and select) the CVXPY backend."""
        opts = [k for k in ("f_max", "f_norm_max", "solver") if getattr(self, k) is not None]
        return ("cvxpy", ", ".join(opts)) if opts else None

    def finish(self, problem: IdentityProblem, posed: Posed, sol: Solution) -> Solution:
        """The conic solution with the bound test (:meth:`_check_bounds`)."""
        if isinstance(posed, Conic):
            return self._check_bounds(problem, sol, posed.reference)
        return sol

    def _bound_structure(self, problem: IdentityProblem) -> dict[str, Any]:
        """Structure fields for the bounds; rejects bounds when F is not linear in eta."""
        if not self.bounded:
            return {}
        n, m = problem.n, problem.m
        if problem.family_dim > 0 or problem.p != (n + m) * n:
            raise InvalidParameterError(
                f"f_max/f_norm_max: gain bounds need a unique solution with F linear in the "
                f"unknowns; this target (n = {n}, m = {m}, unequal controllability indices) "
                f"has input-coupling unknowns (F = W^-1 F~) and a solution family of "
                f"dimension {problem.family_dim}")
        return {"f_box": self.f_max is not None,
                "f_norm": self.f_norm if self.f_norm_max is not None else ""}

    def _bound_values(self, problem: IdentityProblem, E: np.ndarray) -> dict[str, Any]:
        if not self.bounded:
            return {}
        values: dict[str, Any] = {"EF": E[problem.target.layout.F]}
        if self.f_max is not None:
            values["f_max"] = self.f_max
        if self.f_norm_max is not None:
            values["f_norm_max"] = self.f_norm_max
        return values

    def gain_norm(self, F: np.ndarray) -> float:
        """``||F||`` in the norm of ``f_norm``."""
        return float(np.linalg.norm(F, 2 if self.f_norm == "spectral" else "fro"))

    def within_bounds(self, F: np.ndarray, rtol: float = 1e-9) -> bool:
        """True when F meets every bound (with a relative slack ``rtol``)."""
        ok = True
        if self.f_max is not None:
            ok &= bool(np.abs(F).max() <= self.f_max * (1 + rtol))
        if self.f_norm_max is not None:
            ok &= self.gain_norm(F) <= self.f_norm_max * (1 + rtol)
        return ok

    def _check_bounds(self, problem: IdentityProblem, sol: Solution,
                      eta_ref: np.ndarray | None) -> Solution:
        """Turn an active bound that contradicts the data into ``Status.INFEASIBLE``.

        ``eta_ref`` is the same formulation's solution without bounds.
        """
        if not self.bounded or sol.eta is None or eta_ref is None:
            return sol
        p = problem.p
        if self.within_bounds(problem.target.layout.split(eta_ref)[1]):
            return sol  # the bounds are inactive
        import scipy.stats

        rows = problem.n * problem.N
        r_b, r_u = problem.residual(sol.eta), problem.residual(eta_ref)
        r_ls, U_norm = abs(problem.R[p, p]), float(np.linalg.norm(problem.R[:, p]))
        noise = r_ls**2 / (rows - p) * p * scipy.stats.f.ppf(BOUND_LEVEL, p, rows - p) \
            if rows > p else 0.0
        allowed = np.sqrt(r_u**2 + noise + (BOUND_FLOOR * U_norm) ** 2)
        info = dict(sol.info, residual_unbounded=r_u, residual_allowed=allowed)
        if r_b <= allowed:
            return replace(sol, message=sol.message + "; gain bounds active", info=info)
        info["eta_bounded"] = sol.eta
        return replace(
            sol, eta=None, status=Status.INFEASIBLE, info=info,
            message=f"the gain bounds contradict the data: no gain with {self._describe()} "
                    f"satisfies the identity (1.15) within its noise (residual {r_u:.3g} without "
                    f"bounds, {r_b:.3g} with, at most {allowed:.3g} allowed), so no such gain "
                    f"places the poles on this plant")

    def _describe(self) -> str:
        parts = []
        if self.f_max is not None:
            parts.append(f"|F_ij| <= {self.f_max:g}")
        if self.f_norm_max is not None:
            parts.append(f"||F||_{'2' if self.f_norm == 'spectral' else 'F'} <= "
                         f"{self.f_norm_max:g}")
        return " and ".join(parts)

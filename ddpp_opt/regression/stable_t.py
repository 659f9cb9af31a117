"""Least squares with an LMI that keeps T nonsingular: an SDP solved by Clarabel.

.. math::

    \\min_\\eta \\|X \\eta - U\\|^2 \\quad \\text{s.t.} \\quad
    M + M^T \\succeq 2 \\epsilon I, \\;\\; [\\sigma_{max}(M) \\le t_{max}], \\qquad
    M = L^{-1} T R^{-1}, \\; T_0 = L R

The set of nonsingular T is not convex, so a convex restriction must fix an orientation. A
plain ``T + T^T >= 2 eps I`` excludes the true T whenever its symmetric part is indefinite, as
it is for both Table 3.1 subsystems, so the restriction is taken relative to a reference
``T0`` from an initial model (the prior). ``sym(M) >= eps I`` implies ``sigma_min(M) >= eps``:
T is nonsingular with ``||T^-1|| <= ||T0^-1|| / eps``, and with ``t_max`` also
``cond(T) <= cond(T0) t_max / eps``. ``T = T0`` gives ``M = I``, and every T with
``||L^-1 (T - T0) R^-1||_2 < 1 - eps`` is feasible.

Why the balanced split ``T0 = L R`` with ``L = U S^(1/2)``, ``R = S^(1/2) V^T`` (SVD
``T0 = U S V^T``) rather than ``M = T0^-1 T``: the error of T0 is spread over both sides instead
of being amplified by ``T0^-1`` alone. With the initial model (3.32) the margin
``lambda_min(sym M)`` at the true T of (3.31) is 0.966 for subsystem 1 (0.385 with
``T0^-1 T``) and 0.998 for subsystem 2. With 10 % elementwise errors in (A, B) on the random
closed loops of tests/problems.py (n = 3..8, m = 1, 2) the true T stayed feasible in 70-95 % of
the cases (65-95 % with ``T0^-1 T``, 10-95 % with ``T T0^-1``); the excluded ones are mostly
plants whose T has cond in the hundreds or more, where a 10 % model says little about T.

Default prior (None): the two-step model of the same window, ``[A B] = X0 P1 [X0 P2; U0]^+``,
whose T0 is exact for noiseless data (tests: with noise 1e-3 the true T keeps a margin above
0.8 on the random closed loops of tests/problems.py with n <= 6, m <= 3). For d > 0
(multi-input, unequal indices) T0 is the best-conditioned member of the model's family, the LS
objective is restricted to the complement of the family (as in :class:`LS`) and the family
component is held at the best-conditioned member of the LS solution, so an inactive constraint
returns the ``ls`` solution (to the solver's accuracy) for every d.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np

from ..backends import cvxpy_
from ..backends.numpy_ import ls_split, model_identity, two_step_model
from ..identity import IdentityProblem
from ..result import Status
from ..validate import as_float
from .base import Formulation, Solution
from .kinds import Conic, Posed
from .registry import Kind, register_formulation
from .ridge import Prior, as_prior, prior_eta

__all__ = ["StableT", "balanced_factors", "t_margin"]


def balanced_factors(T0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(L^-1, R^-1)`` of the balanced split ``T0 = L R`` (``L = U S^½``, ``R = S^½ V^T``)."""
    U, S, Vt = np.linalg.svd(T0)
    r = 1.0 / np.sqrt(S)
    return r[:, None] * U.T, Vt.T * r


def t_margin(T: np.ndarray, T0: np.ndarray) -> float:
    """``lambda_min(sym(L^-1 T R^-1))``: the constraint holds iff this is ``>= eps``."""
    Li, Ri = balanced_factors(T0)
    M = Li @ T @ Ri
    return float(np.linalg.eigvalsh(M + M.T).min() / 2)


@register_formulation
@dataclass(frozen=True)
class StableT(Formulation):
    """LS (1.15) subject to ``sym(L^-1 T R^-1) >= eps I`` (see the module docstring).

    Parameters
    ----------
    eps : float
        Margin in ``(0, 1]`` (``T = T0`` has margin 1).
    prior : array_like or tuple, optional
        Where T0 comes from: ``eta_prior`` (its first n^2 entries, row-major T0), an initial
        model ``(A0, B0)`` or ``(A0, B0, F0)`` (T0 of the model-based identity, e.g. (3.32)
        with (3.35)); None uses the two-step model of the window.
    t_max : float, optional
        Also ``sigma_max(L^-1 T R^-1) <= t_max`` (bounds cond(T)); ``t_max < eps`` is
        infeasible.
    solver : str, optional
        An SDP-capable CVXPY solver (``"CLARABEL"`` default, ``"SCS"``).

    Notes
    -----
    The solution is returned when the solver reports optimal; ``info["t_margin"]`` is the
    constraint's margin at the solution and ``info["t0"]`` the reference. An inactive
    constraint reproduces ``ls`` to the solver's tolerance (Clarabel defaults
    ``tol_gap_abs = tol_gap_rel = tol_feas = 1e-8``; the tests ask for 1e-6 relative in eta and
    see 1e-9 or better).
    """

    name: ClassVar[str] = "stable_t"
    poses: ClassVar[Mapping[str, Kind]] = {"cvxpy": Kind.CONIC}

    eps: float = 1e-2
    prior: Prior | None = None
    t_max: float | None = None
    solver: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "eps", as_float("eps", self.eps, lo=0.0, hi=1.0, lo_open=True))
        if self.t_max is not None:
            # at most 1e8: beyond, the cone data overflow Clarabel (a Rust panic at 1e300)
            object.__setattr__(self, "t_max", as_float("t_max", self.t_max, lo=0.0, hi=1e8,
                                                       lo_open=True))
        object.__setattr__(self, "prior", as_prior(self.prior))
        object.__setattr__(self, "solver", cvxpy_.check_solver(self.solver))

    def in_units(self, scaling: Any) -> StableT | None:
        """The prior model in the internal units (an eta prior cannot be mapped: None)."""
        if self.prior is None:
            return self
        if self.prior.model is None:
            return None
        A0, B0 = scaling.model_internal(self.prior.A0, self.prior.B0)
        F0 = None if self.prior.F0 is None else scaling.gain_internal(self.prior.F0)
        return replace(self, prior=as_prior((A0, B0) if F0 is None else (A0, B0, F0)))

    def fixed_target(self) -> bool:
        """An eta prior lives in the given reference model's coordinates."""
        return self.prior is not None and self.prior.model is None

    def reference(self, problem: IdentityProblem) -> np.ndarray:
        """T0 for ``problem``."""
        if self.prior is None:
            eta = model_identity(*two_step_model(problem), problem.target)
        else:
            eta = prior_eta(self.prior, problem)
        return problem.target.layout.split(eta)[0]

    def pose(self, problem: IdentityProblem, backend: str) -> Conic | Solution:
        """The SDP on the compressed R factor, or a Solution: a singular reference, a failed
        rank test, or an LS solution that satisfies the constraint (then it is optimal)."""
        n, p, d = problem.n, problem.p, problem.family_dim
        T0 = self.reference(problem)
        sv = np.linalg.svd(T0, compute_uv=False) if np.isfinite(T0).all() else np.zeros(n)
        if not sv[-1] > 1e-12 * sv[0]:
            cond = sv[0] / sv[-1] if sv[-1] > 0 else np.inf
            return Solution(None, Status.DEGENERATE, f"prior: the reference T0 is singular "
                            f"(cond {cond:.3g}); give a better initial model")
        split = ls_split(problem, pick_member=d > 0)
        if split.eta is None:
            return Solution(None, Status.DEGENERATE, split.message)
        if d:
            E, e0 = split.complement, split.eta - split.eta0  # family part held at LS's member
        else:
            E, e0 = np.diag(split.scale), np.zeros(p)
        structure = cvxpy_.Structure(p, E.shape[1], n, problem.m, lmi=True,
                                     t_max=self.t_max is not None)
        cvxpy_.pick_solver(self.solver, structure)  # an SDP solver, also when not needed below
        Li, Ri = balanced_factors(T0)
        lay = problem.target.layout
        T_ls = lay.split(split.eta)[0]
        M_ls = Li @ T_ls @ Ri
        if t_margin(T_ls, T0) >= self.eps and (
                self.t_max is None or np.linalg.norm(M_ls, 2) <= self.t_max):
            # the unconstrained minimiser is feasible, hence optimal: exact, no SDP (issue 11:
            # the SDP's interior-point tolerance cost 3.4e-2 in residual on such data)
            return Solution(split.eta, Status.OPTIMAL,
                            "solved (the LS solution satisfies the constraint: inactive)",
                            info={"t0": T0, "t_margin": t_margin(T_ls, T0), "active": False})
        K = np.kron(Li, Ri.T)  # vec(L^-1 T R^-1) = K vec(T), row-major
        R11, c = problem.R[:p, :p], problem.R[:p, p]
        values: dict[str, Any] = {"A": R11 @ E, "b": c - R11 @ e0, "G": K @ E[lay.T],
                                  "g": K @ e0[lay.T], "eps": self.eps}
        if self.t_max is not None:
            values["t_max"] = self.t_max
        return Conic(problem, structure, values, E, e0, self.solver, context={"t0": T0})

    def finish(self, problem: IdentityProblem, posed: Posed, sol: Solution) -> Solution:
        """The SDP's solution with ``info["t0"]``, ``"active"`` and ``"t_margin"``."""
        info = dict(sol.info, t0=posed.context["t0"], active=True)
        if sol.eta is not None:
            info["t_margin"] = t_margin(problem.target.layout.split(sol.eta)[0],
                                        posed.context["t0"])
        return replace(sol, info=info)

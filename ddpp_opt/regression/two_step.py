"""The conventional two-step baseline of section 1.2: identify (A, B), then place the poles."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np

from ..backends.numpy_ import model_identity
from ..evidence import window_ls
from ..identity import IdentityProblem, recover
from ..metrics import char_poly_error
from ..realization import accurate_gain, least_sensitive_gain
from ..target import Target
from .base import Formulation, Solution
from .kinds import ModelFit, Posed
from .registry import Kind, register_formulation


def model_based_gain(A: np.ndarray, B: np.ndarray, target: Target) -> np.ndarray:
    """F with ``eig(A + B F) = eig(A_d)`` from the model-based identity
    (:func:`~ddpp_opt.backends.numpy_.model_identity`, recovered by (1.19)); used when
    ``scipy.signal.place_poles`` refuses (pole multiplicity above rank B)."""
    return recover(model_identity(A, B, target), target)[1]


def exact_identity_gain(A: np.ndarray, B: np.ndarray, target: Target
                        ) -> tuple[np.ndarray, np.ndarray | None]:
    """``(eta, F)`` of the model-based identity for a known model: F (by (1.19)) when it
    recovers (A, B) to 1e-8 and places the poles (characteristic polynomial to 1e-9), i.e.
    when the model admits the target's realization (``T (A + B F) T^-1 = A_d``,
    ``T B = B_d W``); else ``(eta, None)``."""
    eta = model_identity(A, B, target)
    try:
        _, F, Ar, Br, _ = recover(eta, target)
    except np.linalg.LinAlgError:
        return eta, None
    scale = max(1.0, float(np.linalg.norm(np.hstack([A, B]))))
    exact = (np.linalg.norm(np.hstack([Ar - A, Br - B])) <= 1e-8 * scale
             and char_poly_error(A + B @ F, target.poles) <= 1e-9)
    return eta, F if exact else None


def place_on_model(A: np.ndarray, B: np.ndarray, target: Target) -> tuple[np.ndarray, str]:
    """F with ``eig(A + B F)`` = the target's (exact) poles for a known model:
    ``scipy.signal.place_poles`` (``F = -K``), or the model-based identity when it refuses (a
    pole repeated more than rank B times). Returns ``(F, how)``."""
    import warnings

    from scipy.signal import place_poles

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "convergence not reached": the poles are placed
            return -place_poles(A, B, target.poles).gain_matrix, "scipy place_poles, F = -K"
    except (ValueError, np.linalg.LinAlgError) as exc:
        return (model_based_gain(A, B, target),
                f"model-based identity; place_poles refused: {exc}")


def ideal_gain(A: Any, B: Any, poles: Any) -> np.ndarray:
    """The model-based pole-placement gain ``F0`` with ``eig(A + B F0)`` = poles.

    The one ideal-gain function of the library (the online estimator's reference
    ``||F(k) - F0||`` of Figs. 4.3, 4.5, the studies' ``dF``, the ``two-step`` baseline):
    ``scipy.signal.place_poles`` (which returns K for ``A - B K``; ``F0 = -K``, sign convention
    ``u = F x + v``), or the model-based identity when it refuses (a pole repeated more than
    rank B times).

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    poles : sequence of complex
        A self-conjugate set of n poles (repeats allowed).

    Raises
    ------
    DimensionError, InvalidParameterError
        Bad shapes or poles.

    Examples
    --------
    >>> F0 = ideal_gain([[1.0, 1.0], [0.0, 1.0]], [[0.0], [1.0]], [0.5, 0.5])
    >>> np.round(np.linalg.eigvals(np.array([[1.0, 1.0], [0.0, 1.0]]) + [[0.0], [1.0]] @ F0), 6)
    array([0.5, 0.5])
    """
    from ..validate import as_matrix, as_poles

    A = as_matrix("A", A)
    A = as_matrix("A", A, cols=A.shape[0])
    B = as_matrix("B", B, rows=A.shape[0])
    p = as_poles("poles", poles, n=A.shape[0])
    return place_on_model(A, B, Target.from_poles(p, B.shape[1]))[0]


@register_formulation
@dataclass(frozen=True)
class TwoStep(Formulation):
    """Identify ``[A B]`` by least squares from the same window, then place the poles.

    ``[A B] = X0 P1 [X0 P2; U0]^+`` (the model (1.1) fitted to the window), then
    ``scipy.signal.place_poles`` gives K for ``A - B K`` and ``F = -K`` (sign convention
    ``u = F x + v``). If place_poles refuses (a pole repeated more than rank B times), the
    model-based identity gives F instead. For m >= 2 (no prefilter) the gain within the family
    that places the poles is :func:`~ddpp_opt.realization.least_sensitive_gain`'s: place_poles'
    robust one (the library's, :func:`~ddpp_opt.realization.accurate_gain`, when place_poles'
    misses the poles on the model by more than the model's uncertainty), or the
    covariance-weighted one when its predicted pole-error band on the model is clearly
    smaller. A Target you built yourself (not :meth:`Target.from_poles`, not the
    library's refined one) fixes the eigenstructure instead: for m >= 2 the gain is then the
    model-based identity's (:func:`exact_identity_gain`), as for the identity formulations,
    when the fitted model admits that realization. No T is produced.
    """

    name: ClassVar[str] = "two-step"
    poses: ClassVar[Mapping[str, Kind]] = {"numpy": Kind.MODEL_FIT}
    uses_realization: ClassVar[bool] = False
    uses_ls_model: ClassVar[bool] = True

    def pose(self, problem: IdentityProblem, backend: str) -> ModelFit:
        """The least-squares model fit of the window."""
        return ModelFit(problem)

    def finish(self, problem: IdentityProblem, posed: Posed, sol: Solution) -> Solution:
        """Place the poles on the fitted model (:func:`place_on_model`)."""
        if sol.A is None or sol.B is None or not sol.status.ok:
            return sol
        target, note = problem.target, ""
        if problem.m > 1 and not (target.free or target.canonical):  # the user's realization
            F_id = exact_identity_gain(sol.A, sol.B, target)[1]
            if F_id is not None:
                return replace(sol, message="solved (the model-based identity: the given "
                               "target's eigenstructure)", F=F_id)
            note = "; the fitted model does not admit the given target's realization"
        F, how = place_on_model(sol.A, sol.B, target)
        fit = window_ls(problem) if problem.prefilter is None else None  # the same model
        if fit is not None and np.isfinite(F).all():
            name = "place_poles' gain" if how.startswith("scipy") else "the identity's gain"
            F, note_ = accurate_gain(fit, problem.target.poles, F, name)
            F, weighted = least_sensitive_gain(fit, problem.target.poles, F)
            how += "".join(f"; {w}" for w in (note_, "covariance-weighted eigenstructure"
                                               * weighted) if w)
        return replace(sol, message=f"solved ({how}){note}", F=F)

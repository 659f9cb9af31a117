"""Result types: the solver-independent :class:`Status` and the :class:`Placement`."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import IllPosedError

if TYPE_CHECKING:
    from .target import Target

__all__ = ["Placement", "Status", "Timings", "Verdict"]


class Status(str, enum.Enum):
    """Outcome of a placement, the same for every formulation and backend.

    Each backend maps its solver's native status onto these values (as CVXPY's
    ``STATUS_MAP`` does).
    """

    OPTIMAL = "optimal"
    """Solved; F, A, B are valid."""
    INACCURATE = "inaccurate"
    """Solved with reduced accuracy (a warning is issued); F, A, B are returned."""
    SINGULAR_T = "singular_t"
    """T is singular or too ill-conditioned for (1.19); A, B are NaN."""
    DEGENERATE = "degenerate"
    """The formulation has no solution for these data (e.g. TLS with V22 ~ 0)."""
    INFEASIBLE = "infeasible"
    """The constraints of the formulation cannot be met."""
    UNBOUNDED = "unbounded"
    """The problem is unbounded."""
    MAX_ITER = "max_iter"
    """The solver stopped at its iteration or time limit."""
    SOLVER_ERROR = "solver_error"
    """The solver failed numerically."""
    SUSPECT = "suspect"
    """Solved, but the gain is likely wrong or cannot be vouched for: independent evidence
    (:mod:`ddpp_opt.evidence`) says it misses the poles on the plant, or the gain misses the
    poles even on its own identified model. F, A, B are kept for inspection; the message says
    why."""
    UPDATED = "updated"
    """Online (:class:`ddpp_opt.online.OnlineStep`): this sample produced a new gain and model."""
    HELD = "held"
    """Online: the previous gain and model were kept (the step's ``reason`` says why)."""

    @property
    def ok(self) -> bool:
        """True for statuses that come with a usable gain and model."""
        return self in (Status.OPTIMAL, Status.INACCURATE)


@dataclass(frozen=True)
class Timings:
    """Wall-clock seconds of one placement.

    Attributes
    ----------
    setup : float
        Building the problem (data blocks, Kronecker system, solver objects).
    solve : float
        The solver call(s).
    total : float
        Everything inside :func:`ddpp_opt.place`, including validation and recovery.
    """

    setup: float = 0.0
    solve: float = 0.0
    total: float = 0.0


@dataclass(frozen=True, eq=False)
class Placement:
    """The result of :func:`ddpp_opt.place`: gain, identified model and diagnostics.

    Attributes
    ----------
    F : ndarray, shape (m, n)
        The pole-placement gain (``u = F x + v``, closed loop ``A + B F``), in the user's units;
        NaN when the status is neither ok nor ``SUSPECT``.
    A, B : ndarray
        The identified model (1.19); NaN when the status has no usable model (``SUSPECT``
        keeps gain and model, for inspection).
    T : ndarray or None
        The transformation (1.5) (None for formulations without one, e.g. ``two-step``).
    eta : ndarray or None
        The regression unknowns (1.16).
    poles : ndarray
        ``eig(A + B F)`` of the identified model (NaN when not ok). By (1.19) this equals
        the target's poles whenever T is nonsingular; it says nothing about the true plant.
    target : Target
        The reference model used (see ``scaling`` for its coordinates).
    status : Status
    message : str
        Human-readable explanation of the status.
    residual : float
        ``||X eta - U||_2`` of the (prefiltered) identity; NaN without eta.
    rank, rank_needed : int
        ``rank [X0 P2; U0]`` of the window and the ``n + m`` that (4.1) requires.
    cond_X : float
        Condition number of the regression matrix (1.17) on the complement of the solution
        family (``sigma_1 / sigma_{p-d}``): without a family (d = 0) an O(p^2) estimate, the
        LAPACK ``dtrcon`` 1-norm condition estimate of its R factor (within a factor p of the
        2-norm value, typically 3-30x above it); exact with d > 0
        (:attr:`IdentityProblem.cond_X` / ``cond_X_exact``).
    cond_T : float
        Condition number of T (inf if singular, NaN without T).
    family_dim : int
        Dimension d of the exact-solution family (multi-input, unequal controllability
        indices); 0 when the solution is unique.
    method, backend : str
        Formulation name and backend used (the backend whose solver solved the problem kind
        the formulation poses, docs/solvers.md).
    formulation : object
        The formulation configuration (a frozen dataclass).
    prefilter : int or None
        FIR order M of (3.11), if used.
    window : tuple of int
        ``(start, length)`` = ``(i, N)`` of (1.9)-(1.10).
    timings : Timings
    info : dict
        Backend-specific extras (iterations, solver name, ...); ``info["solver_options"]``
        holds the validated ``solver_options`` of :func:`ddpp_opt.place` when given.
    offset : bool or "trend"
        The plant was fitted as affine, ``x(k+1) = A x + B u + c`` (``offset=`` of
        :func:`ddpp_opt.place`; ``info["offset"]`` says how ``"auto"`` decided), or with a
        drifting term ``c + d k / N`` (``"trend"``, k = 0 ... N-1 in the window).
    c : ndarray, shape (n,)
        The constant c (zeros without offset; NaN when not ok); with the trend its value at
        the start of the window (k = 0); with steps of the constant fitted (``offset="auto"``,
        ``info["offset"]``) c plus every step (with the trend too: its start value plus the
        steps).
    d : ndarray, shape (n,)
        The trend d (zeros unless ``offset == "trend"``; NaN when not ok).
    x_eq, u_eq : ndarray
        The equilibrium ``x* = (A + B F) x* + c``, ``u* = F x*`` of the identified closed loop
        (zeros without offset; NaN when ``I - A - B F`` is singular); with the trend, for the
        constant ``c + d`` it has reached at the end of the window (k = N), where the gain
        takes over.
    scaling : Scaling or None
        The internal units (:class:`~ddpp_opt.scaling.Scaling`) the problem was solved in;
        None without normalization. ``T``, ``eta``, ``target`` (for poles given as a list: the
        realization chosen), ``residual``, ``cond_T`` and ``cond_V`` refer to the internal
        units (``T`` acts on the internal states ``x~ = x / x_scale``); F, A, B, c, x_eq, u_eq
        and ``poles`` to the user's. An explicit Target is used as given.
    realization : str
        How the reference model was built (``"canonical"``, ``"given"``, ``"refined: ..."``;
        see :mod:`ddpp_opt.realization`).
    cond_V : float
        Condition number of the eigenvector matrix of the identified closed loop (internal
        units): the sensitivity of the placed poles to model error (NaN when not ok).
    verdict : Verdict or None
        The independent check (:mod:`ddpp_opt.evidence`); None when not run.
    """

    F: np.ndarray
    A: np.ndarray
    B: np.ndarray
    T: np.ndarray | None
    eta: np.ndarray | None
    poles: np.ndarray
    target: Target
    status: Status
    message: str
    residual: float
    rank: int
    rank_needed: int
    cond_X: float
    cond_T: float
    family_dim: int
    method: str
    backend: str
    formulation: Any
    prefilter: int | None
    window: tuple[int, int]
    timings: Timings
    info: dict[str, Any] = field(default_factory=dict)
    offset: bool | str = False
    c: np.ndarray | None = None
    d: np.ndarray | None = None
    x_eq: np.ndarray | None = None
    u_eq: np.ndarray | None = None
    scaling: Any = None
    realization: str = "given"
    cond_V: float = float("nan")
    verdict: Any = None

    @property
    def ok(self) -> bool:
        """True when the status comes with a usable gain and model."""
        return self.status.ok

    def raise_for_status(self) -> Placement:
        """Return self if ok, else raise :class:`~ddpp_opt.errors.IllPosedError`."""
        if not self.ok:
            raise IllPosedError(f"placement failed with status '{self.status.value}': "
                                f"{self.message}")
        return self

    def to_statespace(self, h: float | None = None) -> Any:
        """The identified model as a python-control ``StateSpace`` (discrete, period ``h``).

        ``C = I`` (all states measured), ``D = 0``. ``h = None`` gives ``dt = True``
        (discrete, unspecified period).

        Raises
        ------
        ImportError
            python-control is not installed (``pip install control``).
        IllPosedError
            The placement has no valid model.
        """
        import control

        from .validate import as_float

        self.raise_for_status()
        dt: float | bool = True if h is None else as_float("h", h, lo=0.0, lo_open=True)
        n, m = self.B.shape
        return control.ss(self.A, self.B, np.eye(n), np.zeros((n, m)), dt)

    def summary(self) -> dict[str, Any]:
        """JSON-serialisable dictionary of the gain, model, diagnostics and verdict."""

        def mat(a: np.ndarray | None) -> Any:
            if a is None:
                return None
            if np.ndim(a) == 1:
                return [float(v) if np.isfinite(v) else None for v in a]
            return [[float(v) if np.isfinite(v) else None for v in row] for row in a]

        def num(x: float) -> float | None:
            return float(x) if np.isfinite(x) else None

        return {
            "F": mat(self.F), "A": mat(self.A), "B": mat(self.B), "T": mat(self.T),
            "poles": [[float(p.real), float(p.imag)] for p in self.poles],
            "status": self.status.value, "message": self.message,
            "residual": num(self.residual), "rank": self.rank, "rank_needed": self.rank_needed,
            "cond_X": num(self.cond_X), "cond_T": num(self.cond_T),
            "family_dim": self.family_dim, "method": self.method, "backend": self.backend,
            "prefilter": self.prefilter, "window": list(self.window),
            "timings": {"setup": self.timings.setup, "solve": self.timings.solve,
                        "total": self.timings.total},
            "offset": self.offset, "c": mat(self.c), "d": mat(self.d), "x_eq": mat(self.x_eq),
            "u_eq": mat(self.u_eq), "realization": self.realization, "cond_V": num(self.cond_V),
            "verdict": None if self.verdict is None else self.verdict.summary(),
            # what offset="auto" and method="auto" decided (e.g. steps of the constant fitted)
            "offset_decision": self.info.get("offset"), "auto": self.info.get("auto"),
        }


@dataclass(frozen=True)
class Verdict:
    """The independent check of a gain (:func:`ddpp_opt.evidence.assess`).

    Attributes
    ----------
    suspect : bool
        The evidence says the gain is likely wrong, or cannot vouch for it.
    reason : str
        Why (or what was checked, when not suspect).
    pole_error : float
        Bottleneck distance between the target poles and ``eig(A + B F)`` of the trusted
        independent model: the predicted true pole error.
    band : float
        Three predicted standard deviations of that estimate.
    model : str
        The trusted independent model, ``"ls"`` or ``"iv"``.
    biased : bool
        The LS model was found biased (its closed loop disagrees with the IV one): measurement
        noise or another errors-in-variables effect is present.
    radius : float
        Spectral radius of the trusted model's closed loop.
    """

    suspect: bool
    reason: str
    pole_error: float
    band: float
    model: str
    biased: bool
    radius: float

    def summary(self) -> dict[str, object]:
        """JSON-ready dictionary."""

        def num(x: float) -> float | None:
            return float(x) if np.isfinite(x) else None

        return {"suspect": self.suspect, "reason": self.reason, "pole_error": num(self.pole_error),
                "band": num(self.band), "model": self.model, "biased": self.biased,
                "radius": num(self.radius)}

"""Named compositions of the online estimator's parts (the variants) and their options.

A :class:`Pipeline` is the composition, in the style of optax's ``chain``: an optional
:class:`~ddpp_opt.online.data.Prefilter`, a data accumulator, a solver, the recovery (1.19)
and the safeguards (innovation gate, history model, stability check, automatic offset), each a
small part with its own state and ``reset()``. A variant (:data:`VARIANTS`) names which parts,
with which defaults: :func:`build` validates the options and assembles them.

Examples
--------
A composition built by hand runs like the named variant (here ``window-ls`` without its
safeguards):

>>> import numpy as np
>>> from ddpp_opt.online import OnlineEstimator
>>> from ddpp_opt.online.data import RowMap, SlidingWindow
>>> from ddpp_opt.online.solve import LSSolver, Recovery
>>> est = OnlineEstimator([0.5, 0.6], "window-ls", window=20, check="none", gate=None)
>>> t = est.target
>>> rows = RowMap(t, 2 * t.n + t.m)
>>> est.pipeline = Pipeline(SlidingWindow(t, rows, 20), LSSolver(rows.p, 1e10),
...                         Recovery(t.layout, t.Ad, t.Bd, 1e12))
>>> type(est.pipeline.data).__name__, [type(p).__name__ for p in est.pipeline.parts()]
('SlidingWindow', ['SlidingWindow', 'LSSolver'])
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InvalidParameterError
from ..target import Target
from ..validate import as_float, as_int, as_matrix, check_choice
from .data import (
    CentredForgetting,
    CentredSlidingWindow,
    CentredSquareWindow,
    Forgetting,
    Prefilter,
    RowMap,
    SlidingWindow,
    SquareWindow,
)
from .safeguards import AutoOffset, HistoryModel, InnovationGate, StabilityCheck
from .solve import LSSolver, Recovery, SquareSolver, TLSSolver

__all__ = ["CHECKS", "OFFSETS", "Options", "Pipeline", "VARIANTS", "Variant", "build",
           "check_offset", "options"]

CHECKS = ("none", "previous", "history")
OFFSETS = (False, True, "auto")
"""Values of ``OnlineEstimator(offset=...)``."""


@dataclass(frozen=True)
class Variant:
    """A named composition: which accumulator and solver, which options apply, which defaults.

    Attributes
    ----------
    data : {"square", "window", "forgetting"}
        :class:`~ddpp_opt.online.data.SquareWindow` (N = n + m), ``SlidingWindow`` or
        ``Forgetting``.
    solver : type
        :class:`~ddpp_opt.online.solve.SquareSolver`, ``LSSolver`` or ``TLSSolver``.
    options : tuple of str
        The data options the variant takes (``window``, ``prefilter``, ``forgetting``).
    check : str
        Default stability check (:data:`CHECKS`).
    gate : float or None
        Default innovation gate (None: off).
    """

    data: str
    solver: type[SquareSolver] | type[LSSolver]
    options: tuple[str, ...]
    check: str
    gate: float | None


VARIANTS: dict[str, Variant] = {
    "algorithm1": Variant("square", SquareSolver, (), "none", None),
    "window-ls": Variant("window", LSSolver, ("window", "prefilter"), "history", 6.0),
    "window-tls": Variant("window", TLSSolver, ("window", "prefilter"), "history", 6.0),
    "forgetting-ls": Variant("forgetting", LSSolver, ("forgetting", "prefilter"), "history", 6.0),
    "forgetting-tls": Variant("forgetting", TLSSolver, ("forgetting", "prefilter"), "history",
                              6.0),
}
"""Estimator variants (see :mod:`ddpp_opt.online`), each a named composition."""


@dataclass(frozen=True, eq=False)
class Options:
    """The validated options of an estimator (see :class:`~ddpp_opt.online.OnlineEstimator`).

    ``window`` is the window length N (None for the forgetting variants), ``F_init``,
    ``A_init``, ``B_init`` the initial gain and model, ``model_given`` whether the initial
    model was given (it then serves the check and the prediction of dropped samples).
    """

    variant: str
    window: int | None
    prefilter: int | None
    forgetting: float | None
    cond_max: float
    t_cond_max: float
    check: str
    history: float
    rho_max: float
    gate: float | None
    offset: bool | str
    F_init: np.ndarray
    A_init: np.ndarray
    B_init: np.ndarray
    model_given: bool
    auto_windows: tuple[int, int]


@dataclass(eq=False)
class Pipeline:
    """The parts of one estimator; :meth:`reset` resets each.

    Raises
    ------
    InvalidParameterError
        A solver that does not take what the accumulator gives (the square system of
        Algorithm 1 or an R factor), or a check whose history model is not the pipeline's.
    """

    data: SquareWindow | SlidingWindow | Forgetting | CentredForgetting
    solver: SquareSolver | LSSolver
    recovery: Recovery
    prefilter: Prefilter | None = None
    gate: InnovationGate | None = None
    history: HistoryModel | None = None
    check: StabilityCheck | None = None
    auto: AutoOffset | None = None

    def __post_init__(self) -> None:
        if self.data.square != self.solver.square:
            raise InvalidParameterError(
                f"solver: {type(self.solver).__name__} takes "
                f"{'the square [X U]' if self.solver.square else 'the R factor of [X U]'}, but "
                f"{type(self.data).__name__} gives "
                f"{'the square [X U]' if self.data.square else 'the R factor'}")
        if self.check is not None and self.check.history is not self.history:
            raise InvalidParameterError(
                "check: its history model must be the pipeline's history (one fit serves the "
                "check and the predictor)")

    def parts(self) -> list[Any]:
        """The parts present, in pipeline order."""
        return [p for p in (self.prefilter, self.data, self.solver, self.gate, self.history,
                            self.check, self.auto) if p is not None]

    def reset(self) -> None:
        """Reset every part to its initial state."""
        for part in self.parts():
            part.reset()


def check_offset(offset: Any) -> bool | str:
    """Validate ``offset`` (:data:`OFFSETS`); ``np.bool_`` reads as ``bool``."""
    if isinstance(offset, str) and offset == "trend":
        raise InvalidParameterError(
            "offset: 'trend' is not available online (the recursive estimators carry a "
            "constant c only); fit a drifting window with ddpp_opt.place(..., offset='trend')")
    if not (isinstance(offset, (bool, np.bool_)) or
            (isinstance(offset, str) and offset == "auto")):
        raise InvalidParameterError(f"offset: expected True, False or 'auto', got {offset!r}")
    return offset if isinstance(offset, str) else bool(offset)


def _data_options(name: str, v: Variant, n: int, m: int, o: int, window: Any, prefilter: Any,
                  forgetting: Any) -> tuple[int | None, int | None, float | None]:
    given = {"window": window, "prefilter": prefilter, "forgetting": forgetting}
    for key, value in given.items():
        if value is not None and key not in v.options:
            raise InvalidParameterError(
                f"{key}: not an option of variant {name!r} (its options: "
                f"{', '.join(v.options) or 'none; the window is square, N = n + m'})")
    N = {"square": n + m + o, "forgetting": None}[v.data] if v.data != "window" else \
        as_int("window", 200 if window is None else window, lo=n + m + o)
    pf = None if prefilter is None else as_int("prefilter", prefilter, lo=1)
    lam = None if v.data != "forgetting" else as_float(
        "forgetting", 0.99 if forgetting is None else forgetting, lo=0.0, hi=1.0, lo_open=True)
    return N, pf, lam


def options(target: Target, variant: str, *, window: Any = None, prefilter: Any = None,
            forgetting: Any = None, cond_max: Any = 1e10, t_cond_max: Any = 1e12,
            check: Any = None, history: Any = 0.995, rho_max: Any = 0.98,
            gate: Any = "auto", F_init: Any = None, A_init: Any = None, B_init: Any = None,
            offset: Any = False) -> Options:
    """Validate the options of ``OnlineEstimator(target, variant, ...)``.

    Raises
    ------
    InvalidParameterError
        An option that does not apply to the variant or a value out of range (the message
        names the argument).
    DimensionError
        Initial gain or model of the wrong shape.
    """
    v = VARIANTS[variant]
    n, m = target.n, target.m
    o = int(offset is not False)
    N, pf, lam = _data_options(variant, v, n, m, o, window, prefilter, forgetting)
    w0 = 5 * (n + m + 1)  # the fewest samples evidence.offset_test decides on
    memory: int = {"square": 2 * w0, "window": N or 0,
                   "forgetting": round(min(1e3, 1.0 / max(1.0 - (lam or 1.0), 1e-3)))}[v.data]
    g = v.gate if gate == "auto" else gate
    return Options(
        variant, N, pf, lam, as_float("cond_max", cond_max, lo=1.0),
        as_float("t_cond_max", t_cond_max, lo=1.0),
        check_choice("check", v.check if check is None else check, CHECKS),
        as_float("history", history, lo=0.0, hi=1.0, lo_open=True),
        as_float("rho_max", rho_max, lo=0.0, lo_open=True),
        None if g is None else as_float("gate", g, lo=1.0), offset,
        np.zeros((m, n)) if F_init is None else as_matrix(
            "F_init", F_init, rows=m, cols=n, allow_vector=m == 1),
        np.zeros((n, n)) if A_init is None else as_matrix("A_init", A_init, rows=n, cols=n),
        np.zeros((n, m)) if B_init is None else as_matrix("B_init", B_init, rows=n, cols=m),
        A_init is not None and B_init is not None, (w0, max(w0, int(memory))))


_DATA: dict[str, tuple[type[Any], type[Any]]] = {  # (plain, centred for the offset)
    "square": (SquareWindow, CentredSquareWindow),
    "window": (SlidingWindow, CentredSlidingWindow),
    "forgetting": (Forgetting, CentredForgetting),
}


def _data(kind: str, target: Target, rows: RowMap, opt: Options, o: int) -> Any:
    cls = _DATA[kind][o]
    if kind == "square":
        return cls(target, rows)
    return cls(target, rows, opt.window if kind == "window" else opt.forgetting)


def build(target: Target, opt: Options) -> Pipeline:
    """Assemble the parts of the variant ``opt.variant`` with the options ``opt``."""
    v = VARIANTS[opt.variant]
    n, m = target.n, target.m
    o = int(opt.offset is not False)
    q = 2 * n + m
    rows = RowMap(target, min(opt.window or q + o, q + o))
    history = HistoryModel(n, m, o, opt.history) if opt.check == "history" else None
    return Pipeline(
        data=_data(v.data, target, rows, opt, o),
        solver=v.solver(rows.p, opt.cond_max),
        recovery=Recovery(target.layout, target.Ad, target.Bd, opt.t_cond_max),
        prefilter=None if opt.prefilter is None else Prefilter(q, opt.prefilter),
        gate=None if opt.gate is None else InnovationGate(n, opt.gate),
        history=history,
        check=None if opt.check == "none" else StabilityCheck(n, opt.rho_max, history),
        auto=AutoOffset(n, m, *opt.auto_windows) if opt.offset == "auto" else None,
    )


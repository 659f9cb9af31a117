"""Generated C code for the real-time update (issue 15): one step of the online estimator.

:func:`generate` writes a self-contained C99 source and header for one step of
:class:`~ddpp_opt.online.OnlineEstimator` with a fixed n, m, variant and window: ``init``,
``reset`` and ``step(state, x_k, u_prev, F_out) -> status``, all memory in one state struct of a
size fixed at build time, no library beyond ``math.h``. The numerics of the step are CasADi SX
and MX Functions (:mod:`ddpp_opt.codegen.symbolic`; the structured solve of the canonical
target, :mod:`ddpp_opt.codegen.structured`) turned into C by CasADi's ``CodeGenerator``; the
state and hold bookkeeping is a small fixed C template (:mod:`ddpp_opt.codegen.template`).
:mod:`ddpp_opt.codegen.harness` compiles it and runs it from Python (ctypes). Variants:
``"algorithm1"`` (any n, m with a unique identity, ``offset=False``) and the sliding windows
``"window-tls"`` / ``"window-ls"`` with their safeguards (:mod:`ddpp_opt.codegen.window`,
:mod:`~ddpp_opt.codegen.window_template`, :mod:`~ddpp_opt.codegen.window_harness`); see
docs/codegen.md.

CasADi is imported only when code is generated (``import ddpp_opt`` does not import it).

Examples
--------
>>> import tempfile
>>> from ddpp_opt.online import OnlineEstimator
>>> est = OnlineEstimator([0.5, 0.6], "algorithm1")
>>> code = generate(est, tempfile.mkdtemp(), name="demo")
>>> code.n, code.m, code.window, code.source.name
(2, 1, 3, 'demo.c')
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidParameterError
from ..online import OnlineEstimator
from ..validate import check_choice

__all__ = ["SUPPORTED_VARIANTS", "GeneratedCode", "estimator_of", "generate"]

SUPPORTED_VARIANTS = ("algorithm1", "window-tls", "window-ls")
"""Variants :func:`generate` can emit (this slice of issue 15)."""
WINDOW_VARIANTS = ("window-tls", "window-ls")
"""The sliding-window variants (:mod:`ddpp_opt.codegen.window_template`)."""


@dataclass(frozen=True)
class GeneratedCode:
    """What :func:`generate` wrote.

    Attributes
    ----------
    source, header : Path
        The C99 source (``NAME.c``) and header (``NAME.h``).
    name : str
        Prefix of every C symbol (``NAME_init``, ``NAME_reset``, ``NAME_step``, ``NAME_state``).
    variant : str
        The estimator variant.
    n, m, window : int
        States, inputs and window length N (fixed at build time).
    state_bytes : int
        ``sizeof(NAME_state)``: the whole memory of one estimator instance.
    stack_doubles : int
        Local ``double`` variables of the generated solve (on the stack per call; 0 with
        ``static_work``, when they are part of the state).
    instructions : int
        Number of SX instructions of the generated solve (a size of the code); for the
        structured method those of its usual path (the dense fallback not counted).
    """

    source: Path
    header: Path
    name: str
    variant: str
    n: int
    m: int
    window: int
    state_bytes: int
    stack_doubles: int
    instructions: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (paths as strings)."""
        return {"source": str(self.source), "header": str(self.header), "name": self.name,
                "variant": self.variant, "n": self.n, "m": self.m, "window": self.window,
                "state_bytes": self.state_bytes, "stack_doubles": self.stack_doubles,
                "instructions": self.instructions}


def _check_estimator(est: OnlineEstimator) -> None:
    if est.variant in WINDOW_VARIANTS:
        return  # checked by window_template.generate_window
    if est.variant not in SUPPORTED_VARIANTS:
        raise InvalidParameterError(
            f"estimator: variant {est.variant!r} cannot be generated yet (supported: "
            f"{', '.join(SUPPORTED_VARIANTS)}; see docs/codegen.md)")
    problems = [f"{key}={value!r}" for key, value, plain in (
        ("offset", est.offset, False), ("check", est.check, "none"), ("gate", est.gate, None),
        ("prefilter", est.prefilter, None)) if value != plain]
    if problems:
        raise InvalidParameterError(
            f"estimator: options {', '.join(problems)} are not supported by the generated "
            "code (algorithm1 with offset=False, check='none', gate=None, no prefilter)")


def estimator_of(source: Any, run: str | None = None) -> OnlineEstimator:
    """The estimator to generate: an :class:`OnlineEstimator` itself, or the run of an online
    spec (a path or an :class:`~ddpp_opt.online.spec.OnlineSpec`) labelled ``run`` (default:
    the first run of a supported variant).

    Raises
    ------
    InvalidParameterError
        Neither an estimator nor a spec, or no run with that label / of a supported variant.
    SpecError
        An unreadable or invalid spec.
    """
    from ..online.spec import OnlineSpec, load_spec

    if isinstance(source, OnlineEstimator):
        if run is not None:
            raise InvalidParameterError("run: only for a spec, not for an estimator")
        return source
    if isinstance(source, (str, Path)):
        source = load_spec(source)
    if not isinstance(source, OnlineSpec):
        raise InvalidParameterError(
            "estimator_or_spec: expected an OnlineEstimator, an OnlineSpec or the path of an "
            f"online spec, got {type(source).__name__}")
    labels = [r.label for r in source.runs]
    for r in source.runs:
        if (r.label == run) if run is not None else r.variant in SUPPORTED_VARIANTS:
            return r.estimator(list(source.experiment.poles))
    raise InvalidParameterError(
        f"run: no run {'labelled ' + repr(run) if run else 'of a supported variant'} in the "
        f"spec (runs: {'; '.join(labels)})")


def _definition(est: OnlineEstimator) -> Any:
    from .symbolic import StepDefinition

    t, opt = est.target, est.options
    assert opt.window is not None  # algorithm1: N = n + m
    return StepDefinition(
        est.n, est.m, opt.window, est.pipeline.data.map.L.copy(), np.asarray(t.Ad, float),
        np.asarray(t.Bd, float), est.cond_max, est.t_cond_max, opt.F_init, opt.A_init,
        opt.B_init, opt.model_given)


def generate(estimator_or_spec: Any, out_dir: str | Path, *, name: str = "ddpp_step",
             run: str | None = None, static_work: bool = True,
             order: str = "natural", statistic: str = "dgecon",
             block: int | None = None, method: str = "auto") -> GeneratedCode:
    """Write ``NAME.c`` and ``NAME.h`` for one step of the estimator into ``out_dir``.

    Parameters
    ----------
    estimator_or_spec : OnlineEstimator, OnlineSpec or path
        The estimator (variant ``"algorithm1"``: ``offset=False``, no check, gate or
        prefilter; ``"window-tls"`` / ``"window-ls"``: ``offset=False``, no prefilter), or an
        online spec (``ddpp online``'s TOML) whose run ``run`` is used.
    out_dir : str or Path
        Folder for the two files (created if missing).
    name : str
        Prefix of the file names and of every C symbol (a C identifier).
    run : str, optional
        Label of the spec's run (default: the first ``algorithm1`` run).
    static_work : bool
        Keep the intermediates of the generated solve in the state struct (CasADi's
        ``avoid_stack``; the default: all memory static). False: in local variables of the
        solve (on the stack, ``GeneratedCode.stack_doubles`` of them).
    order : {"natural", "sparse"}
        Column order of the elimination: ``"natural"`` follows LAPACK's pivots (the closest
        agreement with the Python estimator), ``"sparse"`` a static order that keeps the
        structural zeros of the row map (fewer instructions, other rounding).
    statistic : {"dgecon", "exact"}
        ``||X^-1||_1`` of the hold rule: LAPACK's estimate, as the Python estimator
        (``dgecon``'s ``dlacn2`` iteration, :mod:`ddpp_opt.codegen.condest`), or the exact
        value (never below the estimate: holds at least as often). Both apply to the dense
        solve of ``algorithm1``.
    block : int, optional
        ``window-tls`` / ``window-ls`` only: the block length B of the window's factor (a
        divisor of the window with at least 2 blocks; default
        :func:`~ddpp_opt.codegen.window_template.default_block`).
    method : {"auto", "structured", "dense"}
        ``algorithm1`` only. ``"structured"``: the solve through the window's regressor and the
        controllability matrix (:mod:`ddpp_opt.codegen.structured`; canonical target with
        m = 1 only), with the dense solve as fallback when its backward error test fails;
        ``"dense"``: the pivoted LU of the square X only. ``"auto"``: structured where it
        applies.

    Returns
    -------
    GeneratedCode

    Raises
    ------
    InvalidParameterError
        ``name`` not a C identifier, an unknown ``order``, or an estimator the generator does
        not support, or ``method="structured"`` for another target.
    """
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]{0,40}", name):
        raise InvalidParameterError(f"name: expected a C identifier, got {name!r}")
    check_choice("order", order, ("natural", "sparse"))
    check_choice("statistic", statistic, ("dgecon", "exact"))
    check_choice("method", method, ("auto", "structured", "dense"))
    est = estimator_of(estimator_or_spec, run)
    _check_estimator(est)
    if est.variant in WINDOW_VARIANTS:
        if (order, statistic, method) != ("natural", "dgecon", "auto"):
            raise InvalidParameterError(
                f"order, statistic, method: options of algorithm1 only, got order={order!r}, "
                f"statistic={statistic!r}, method={method!r} for {est.variant}")
        from .window_template import generate_window

        return generate_window(est, out_dir, name, static_work, block)  # type: ignore[no-any-return]
    if block is not None:
        raise InvalidParameterError(f"block: an option of the window variants, got {block!r}")
    return _generate_algorithm1(est, Path(out_dir), name, static_work, order, statistic, method)


def _generate_algorithm1(est: OnlineEstimator, out: Path, name: str, static_work: bool,
                         order: str, statistic: str, method: str) -> GeneratedCode:
    """:func:`generate` for the variant ``"algorithm1"`` (options already checked)."""
    import casadi as ca

    from . import symbolic, template
    from .structured import structured_target

    d = _definition(est)
    fits = structured_target(d.Ad, d.Bd)
    if method == "structured" and not fits:
        raise InvalidParameterError(
            "method: 'structured' needs the controllable canonical target with m = 1 "
            "(Target.from_poles); use 'dense' or 'auto'")
    method = "structured" if method != "dense" and fits else "dense"
    core = symbolic.core_function(d, f"{name}_core", order, statistic, method)
    pred = symbolic.predict_function(d, f"{name}_predict")
    cg = ca.CodeGenerator(name, {"with_header": False, "with_export": False,
                                 "avoid_stack": bool(static_work)})
    cg.add(core)
    cg.add(pred)
    # locals of the generated SX code without avoid_stack (the largest of its functions)
    temps = max([int(f.sz_w()) for f in symbolic.sx_parts(core)] + [int(pred.sz_w())])
    sz = {"arg": core.sz_arg(), "res": core.sz_res(), "iw": max(core.sz_iw(), pred.sz_iw()),
          "w": max(core.sz_w(), pred.sz_w()), "parg": pred.sz_arg(), "pres": pred.sz_res(),
          "piw": pred.sz_iw()}
    code = cg.dump()
    if not re.search(r"\bw(\[|\+)", code):  # SX code keeps its values in locals: no w
        sz["w"] = 0
    out.mkdir(parents=True, exist_ok=True)
    init = {"F": d.F_init, "A": d.A_init, "B": d.B_init, "model_given": d.model_given}
    src, hdr = out / f"{name}.c", out / f"{name}.h"
    hdr.write_text(template.header(name, d.n, d.m, d.N, sz["w"]))
    src.write_text(template.source(name, code, d.n, d.m, d.N, sz, init))
    return GeneratedCode(src, hdr, name, est.variant, d.n, d.m, d.N,
                         8 * template.state_doubles(d.n, d.m, d.N, sz["w"]),
                         0 if static_work else temps,
                         symbolic.instruction_count(core))

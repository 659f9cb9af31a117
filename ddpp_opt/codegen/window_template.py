"""The generated step of the sliding-window variants (``window-tls``, ``window-ls``): the CasADi
functions of :mod:`ddpp_opt.codegen.window` and a fixed C template around them.

The template holds what an SX Function cannot: the state across calls and the control flow of
:meth:`OnlineEstimator.update` (warm-up, holds, gate, history folds, the choice of the cold or
warm TLS start, the stability check). It does no arithmetic on the data; every number comes out
of a generated function.

**The window's factor without downdating.** The window of N transitions is cut into blocks of
B (``N = K B``, K >= 2). The state keeps the factor of the current block (``front``, one row
added per sample), the factors of the last K complete blocks, their merge ``M`` (the complete
blocks inside the window, remerged once per block), and the factors of every suffix of the
oldest block (``chain``, one row added per sample while the previous block runs, double
buffered). The window is then ``suffix (B - r rows) + M + front (r rows)``: two merges per
sample. Each window's factor comes from orthogonal rotations of exactly its own rows, so the
rounding does not accumulate over the run (a Givens downdate would).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidParameterError
from ..online import OnlineEstimator
from ..validate import as_int
from .symbolic import StepDefinition, predict_function

__all__ = ["WINDOW_STATUS_NAMES", "default_block", "fields", "generate_window"]

WINDOW_STATUS_NAMES = ("updated", "warmup", "singular", "ill_conditioned", "singular_T",
                       "nonfinite", "outlier", "unstable")
"""Status codes of the window step (0 ... 7); the names are ``OnlineStep.reason``."""

_EPS = float(np.finfo(float).eps)


def default_block(N: int) -> int:
    """The block length B of a window of N: the largest divisor of N that is at most N / 4
    (N / 2 for N < 8; K = N / B blocks)."""
    top = N // 4 if N >= 8 else N // 2
    return max(b for b in range(1, max(top, 1) + 1) if N % b == 0)


def fields(n: int, m: int, N: int, B: int, sz_w: int) -> list[tuple[str, int, str]]:
    """The state struct: ``(name, entries, comment)``, every entry 8 bytes (in this order;
    the first five are read by :class:`~ddpp_opt.codegen.window_harness.CWindowStep`)."""
    q, p = 2 * n + m, n * (n + m)
    P, P1 = q * (q + 1) // 2, (p + 1) * (p + 2) // 2
    K = N // B
    return [
        ("F", m * n, "gain in use, row-major m x n: u(k) = F x(k) + v(k)"),
        ("A", n * n, "model (1.19) in use, row-major"), ("B", n * m, ""),
        ("x_fb", n, "the state to feed back (the measurement, or its prediction)"),
        ("cond", 1, "condition statistic 1 / dtrcon of the last solve (NaN: none)"),
        ("F_new", m * n, "outputs of the last solve"), ("A_new", n * n, ""),
        ("B_new", n * m, ""),
        ("ring", N * q, "the last N transitions [x(j+1); x(j); u(j)], row-major"),
        ("front", P, "packed factor of the current block"),
        ("blk", K * P, "factors of the last K complete blocks"),
        ("M", P, "merged factor of the complete blocks inside the window"),
        ("chain", 2 * (B - 1) * P if B > 1 else 1,
         "suffix factors of the oldest block (in use) and of the next (being built)"),
        ("Rz", P, "factor of the window"),
        ("R", P1, "packed R factor of [X U]"), ("Rinv", p, "reciprocal diagonal of R_11"),
        ("rnorm", 1, "||R_11||_1"), ("eta_ls", p, ""), ("eta", p, ""),
        ("w", p + 1, "TLS warm-start vector"),
        ("Rh", P, "history model: factor of the weighted transitions"),
        ("theta", (n + m) * n, "history model [A_ref B_ref]^T"),
        ("s2", n, "innovation gate: running mean squares"),
        ("gate_count", 1, ""), ("gate_run", 1, ""),
        ("work", max(sz_w, 1), "work vector of the generated functions"),
    ]


COUNTERS = ("k", "count", "updates", "has_prev", "x_prev_ok", "model_given", "has_w",
            "hist_count", "hist_ok", "cur")
"""The ``long long`` fields after the ``double`` ones."""


def definition(est: OnlineEstimator) -> StepDefinition:
    """The fixed data of the estimator's step (the row map, target, thresholds, initial
    gain and model)."""
    t, opt = est.target, est.options
    assert opt.window is not None  # a window variant
    return StepDefinition(
        est.n, est.m, opt.window, est.pipeline.data.map.L.copy(), np.asarray(t.Ad, float),
        np.asarray(t.Bd, float), est.cond_max, est.t_cond_max, opt.F_init, opt.A_init,
        opt.B_init, opt.model_given)


def _check(est: OnlineEstimator, block: int | None) -> int:
    problems = [f"{key}={value!r}" for key, value, plain in (
        ("offset", est.offset, False), ("prefilter", est.prefilter, None)) if value != plain]
    if problems:
        raise InvalidParameterError(
            f"estimator: options {', '.join(problems)} are not supported by the generated "
            f"code of {est.variant} (offset=False, no prefilter)")
    N = int(est.window or 0)
    if block is None:
        return default_block(N)
    B = as_int("block", block, lo=1)
    if N % B or N // B < 2:
        raise InvalidParameterError(
            f"block: expected a divisor B of the window N = {N} with N / B >= 2, got {B}")
    return B


def _functions(est: OnlineEstimator, d: StepDefinition, name: str) -> list[Any]:
    """The SX Functions of the step (those the estimator's options need)."""
    from . import window as W

    n, m, q = d.n, d.m, d.q
    fs = [W.rowadd_function(q, f"{name}_rowadd"), W.merge_function(q, f"{name}_merge"),
          W.ls_function(d, f"{name}_ls"), *W.dtrcon_functions(d.p, name),
          W.recover_function(d, f"{name}_recover"),
          predict_function(d, f"{name}_predict")]
    if est.variant == "window-tls":
        fs += W.tls_functions(d, name)
    if est.check == "history":
        fs += [W.history_fit_function(n, m, f"{name}_hfit"),
               W.hpredict_function(n, m, f"{name}_hpredict")]
    if est.check != "none":
        fs += [W.inside_function(n, m, f"{name}_inside"),
               W.radius_function(n, m, f"{name}_radius")]
    if est.gate is not None:
        fs.append(W.gate_function(n, float(est.gate), f"{name}_gate"))
    return fs


def generate_window(est: OnlineEstimator, out_dir: str | Path, name: str,
                    static_work: bool = True, block: int | None = None) -> Any:
    """Write ``NAME.c`` and ``NAME.h`` for one step of a ``window-tls`` / ``window-ls``
    estimator (called by :func:`ddpp_opt.codegen.generate`).

    Parameters
    ----------
    est : OnlineEstimator
        A ``window-tls`` or ``window-ls`` estimator (``offset=False``, no prefilter).
    out_dir : str or Path
        Folder for the two files (created if missing).
    name : str
        Prefix of the file names and C symbols (checked by ``generate``).
    static_work : bool
        Keep the intermediates of the generated functions in the state struct.
    block : int, optional
        Block length B of the window's factor: a divisor of N with ``N / B >= 2`` (default
        :func:`default_block`).

    Returns
    -------
    GeneratedCode

    Raises
    ------
    InvalidParameterError
        An offset, a prefilter, or a ``block`` that does not divide the window.
    """
    import re

    import casadi as ca

    from . import GeneratedCode
    from .window_c import header, source

    B = _check(est, block)
    d = definition(est)
    fs = _functions(est, d, name)
    cg = ca.CodeGenerator(name, {"with_header": False, "with_export": False,
                                 "avoid_stack": bool(static_work)})
    for f in fs:
        cg.add(f)
    code = cg.dump()
    sz = {"arg": max(f.sz_arg() for f in fs), "res": max(f.sz_res() for f in fs),
          "iw": max(f.sz_iw() for f in fs), "w": max(f.sz_w() for f in fs)}
    temps = sz["w"]
    if not static_work or not re.search(r"\bw\[", code):
        sz["w"] = 0
    cfg = {"n": d.n, "m": d.m, "N": d.N, "B": B, "tls": est.variant == "window-tls",
           "check": est.check, "gate": est.gate is not None, "rho_max": est.rho_max,
           "lam_h": est.history, "cond_max": est.cond_max, "sz": sz, "name": name}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    init = {"F": d.F_init, "A": d.A_init, "B": d.B_init, "model_given": d.model_given}
    src, hdr = out / f"{name}.c", out / f"{name}.h"
    fl = fields(d.n, d.m, d.N, B, sz["w"])
    hdr.write_text(header(cfg, fl))
    src.write_text(source(cfg, code, init))
    state = 8 * (sum(size for _, size, _ in fl) + len(COUNTERS))
    return GeneratedCode(src, hdr, name, est.variant, d.n, d.m, d.N, state,
                         0 if static_work else temps,
                         int(sum(f.n_instructions() for f in fs)))

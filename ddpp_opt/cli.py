"""The ``ddpp`` command line.

Every command accepts ``--json``: it then prints exactly one JSON object on stdout (also on
error: ``{"error": "..."}``, and for ``--help``: ``{"help": "..."}``) and nothing else there.
Exit codes: 0 success, 2 bad input (one line on stderr, never a traceback), 3 a placement that
failed (status not ``optimal``/``inaccurate``), 1 an internal error (a bug: still one line),
130 interrupted (Ctrl-C), 141 the output pipe was closed. Python warnings are printed as one
line each (``ddpp: warning: ...``), each distinct message once. Options must be spelled out
(``--json``, not ``--js``). See ``docs/reliability.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys
import warnings
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np

from .errors import DDPPError, InvalidParameterError

__all__ = ["main"]


class _Exit(Exception):
    """argparse finished early (``--help``): exit with ``status``."""

    def __init__(self, status: int) -> None:
        super().__init__(status)
        self.status = status


class _Parser(argparse.ArgumentParser):
    """argparse that raises instead of exiting, so ``--json`` errors stay JSON, and that
    accepts no abbreviated options (``--js`` must not parse as ``--json``)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs["allow_abbrev"] = False
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # type: ignore[override]
        raise InvalidParameterError(f"{self.prog}: {message}")

    def exit(self, status: int = 0, message: str | None = None) -> None:  # type: ignore[override]
        if message:
            raise InvalidParameterError(message.strip())
        raise _Exit(status)


def parse_poles(text: str) -> list[complex]:
    """Parse ``"0.8, 0.9, 0.9+0.05j, 0.9-0.05j"`` into a list of complex numbers."""
    try:
        return [complex(p.replace(" ", "")) for p in text.split(",") if p.strip()]
    except ValueError as exc:
        raise InvalidParameterError(
            f"--poles: expected comma-separated numbers like '0.8,0.9+0.05j', got {text!r}"
        ) from exc


# place() arguments with their own flag (or none): not accepted through --option
_RESERVED_OPTIONS = ("traj", "target", "method", "prefilter", "start", "length", "backend",
                     "raise_on_failure", "poles", "options")


def parse_options(items: Sequence[str]) -> dict[str, Any]:
    """Parse ``KEY=VALUE`` pairs; values are read as JSON when possible (numbers, lists).

    Raises
    ------
    InvalidParameterError
        Not ``KEY=VALUE``, a key given twice, or a key that is an argument of
        :func:`~ddpp_opt.place` with its own flag (``method``, ``start``, ...).
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise InvalidParameterError(f"--option: expected KEY=VALUE, got {item!r}")
        if key in _RESERVED_OPTIONS:
            flag = f"--{key}" if key in ("method", "prefilter", "start", "length",
                                         "backend", "poles") else "no option"
            raise InvalidParameterError(
                f"--option: {key!r} is not a formulation option (use {flag})")
        if key in out:
            raise InvalidParameterError(f"--option: {key!r} given twice")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


_EXIT_KEY = "__exit_code"


def _matrix_table(name: str, M: np.ndarray) -> str:
    rows = [" ".join(f"{v: .6g}".rjust(13) for v in row) for row in np.atleast_2d(M)]
    return f"{name} =\n" + "\n".join("  " + r for r in rows)


# ---------------------------------------------------------------------------- commands

def _cmd_place(args: argparse.Namespace) -> dict[str, Any]:
    from .data import load
    from .place import place

    kwargs: dict[str, Any] = {}
    if args.states or args.inputs:
        kwargs = {"states": _split(args.states), "inputs": _split(args.inputs)}
    traj = load(args.data, **kwargs)
    offset: bool | str = (args.offset if args.offset in ("auto", "trend")
                          else args.offset == "true")
    result = place(traj, parse_poles(args.poles), method=args.method, prefilter=args.prefilter,
                   start=args.start, length=args.length, backend=args.backend, offset=offset,
                   normalize=not args.no_normalize, realization=args.realization,
                   verify=not args.no_verify, **parse_options(args.option))
    out = result.summary()
    out["states"], out["inputs"] = list(traj.state_names), list(traj.input_names)
    if result.status.value not in ("optimal", "inaccurate"):
        out[_EXIT_KEY] = 3  # a failed placement is not a success
    if not args.json:
        lines = [(f"method {result.method} ({result.backend}), window i = {result.window[0]}, "
                 f"N = {result.window[1]}, prefilter {result.prefilter or '-'}"),
                 f"status: {result.status.value} ({result.message})",
                 _matrix_table("F", result.F), _matrix_table("A", result.A),
                 _matrix_table("B", result.B),
                 (f"rank [X0 P2; U0] = {result.rank} (needs {result.rank_needed}), "
                 f"cond X = {result.cond_X:.3g}, cond T = {result.cond_T:.3g}, "
                 f"cond V = {result.cond_V:.3g}, family dim = {result.family_dim}, "
                 f"residual = {result.residual:.3g}"),
                 f"realization: {result.realization}"]
        if "auto" in result.info:
            lines.insert(1, f"auto: {result.info['auto']}")
        if result.verdict is not None:
            v = result.verdict
            lines.append(f"verdict: {'SUSPECT' if v.suspect else 'ok'}: {v.reason}")
        if result.offset:
            c, d, x_eq, u_eq = (np.array2string(np.asarray(a, float),
                                                formatter={"float": "{:.4g}".format})
                                for a in (result.c, result.d, result.x_eq, result.u_eq))
            trend = f", trend d = {d} (c + d k / N)" if result.offset == "trend" else ""
            lines += [f"offset: c = {c}{trend}, equilibrium x* = {x_eq}, u* = {u_eq}"]
            if "offset" in result.info:
                lines.append(f"offset decision: {result.info['offset']}")
        print("\n".join(lines))
    return out


def _cmd_battery(args: argparse.Namespace) -> dict[str, Any]:
    from pathlib import Path

    from . import battery

    spec = battery.load_spec(args.spec)
    if args.seeds is not None and args.seeds < 1:
        raise InvalidParameterError(f"--seeds: expected an integer >= 1, got {args.seeds}")
    rows = battery.run_battery(spec, seeds=args.seeds, methods=_split(args.methods),
                               progress=not args.json, plants=_split(args.plants),
                               conditions=_split(args.conditions))
    summary = battery.summarize(rows, spec)
    md = f"## {spec.title}\n\n" + battery.markdown(summary)
    out = Path(args.out) if args.out else Path("results") / Path(args.spec).stem
    out.mkdir(parents=True, exist_ok=True)
    battery.write_rows(rows, out / "rows.csv")
    (out / "summary.md").write_text(md)
    if not args.json:
        print(md, end="")
    return {"title": spec.title, "summary": summary, "out": str(out)}


def _cmd_derive(args: argparse.Namespace) -> dict[str, Any]:
    from .mechanics.robot import derive

    model = derive(args.model, args.preset, args.h)
    out = {"A": model.A.tolist(), "B": model.B.tolist(), "h": model.h,
           "states": list(model.states), "inputs": list(model.inputs),
           "model": args.model, "preset": args.preset}
    if not args.json:
        print(f"{args.model}, preset {args.preset}, h = {model.h} s (zero-order hold)")
        print("states: " + ", ".join(model.states) + "; inputs: " + ", ".join(model.inputs))
        print(_matrix_table("A", model.A))
        print(_matrix_table("B", model.B))
        print("eig(A) = " + ", ".join(f"{e:.6g}" for e in np.linalg.eigvals(model.A)))
    return out


def _cmd_compare(args: argparse.Namespace) -> dict[str, Any]:
    from pathlib import Path

    from . import study

    spec = study.load_spec(args.spec)
    out = Path(args.out) if args.out else Path("results") / Path(args.spec).stem
    show = not args.json and sys.stderr.isatty()
    result = study.run_study(spec, seeds=args.seeds, workers=args.workers,
                             scheduler=args.scheduler, out=out, progress=show)
    paths = study.write_outputs(result, out, figures=not args.no_figures)
    if not args.json:
        print(study.markdown_table(result))
        print(f"{result.computed} units computed, {result.cached} from cache, "
              f"{result.wall_s:.1f} s; outputs in {out}/ ({len(paths)} files)")
    cols = [{k: row[k] for k in ("label", "subsystem", "sweep", "median", "q25", "q75",
                                 "printed", "failed")} for row in study.summarize(result)]
    return {"title": spec.title, "columns": cols, "seeds": result.seeds,
            "wall_s": result.wall_s, "computed": result.computed, "cached": result.cached,
            "out": str(out), "files": [str(p) for p in paths]}


@contextlib.contextmanager
def _bar(show: bool, desc: str, total: int | None = None) -> Iterator[Callable[[str], None]]:
    """A tqdm bar on stderr for one phase of ``ddpp bench`` (nothing drawn unless ``show``).

    Yields the ``progress(msg)`` callback of :mod:`ddpp_opt.bench`: each call marks the case
    before it done and shows ``msg`` (the case starting); leaving the block marks the last one
    done. With ``total`` the bar shows an ETA, without it a count, elapsed time and rate.
    """
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit="case", file=sys.stderr, disable=not show,
               dynamic_ncols=True)
    started = False

    def progress(msg: str) -> None:
        nonlocal started
        if started:
            bar.update()
        started = True
        bar.set_postfix_str(msg)

    with bar:
        yield progress
        if started:
            bar.update()


def _cmd_bench(args: argparse.Namespace) -> dict[str, Any]:
    from pathlib import Path

    from . import bench
    from .validate import as_int

    as_int("--repeats", args.repeats, lo=1)
    if args.quick:
        sizes = [(4, 1, 100), (4, 2, 400), (8, 2, 1000)]
        grid_sizes = [(4, 1, 100), (4, 2, 400)]
        repeats, warmup = 1, 0.0
    else:  # the issue-7 reference size and the O(N) regime; the grid covers n x m x N
        sizes = [(20, 4, 2000)] + [(4, 1, N) for N in (1000, 3000, 10_000, 30_000, 100_000,
                                                         300_000)]
        grid_sizes = [(n, m, N) for n in (4, 8, 16, 32) for m in (1, 2, 4)
                      for N in (100, 1000, 10_000) if m <= n]
        repeats, warmup = args.repeats, bench.WARMUP
    show = not args.json and sys.stderr.isatty()
    with _bar(show, "scaling") as progress:
        cases = bench.run(sizes, repeats=repeats, progress=progress, warmup=warmup)
    table = bench.markdown(cases)
    slopes = bench.slopes(cases)
    acc = bench.acceptance(cases)
    with _bar(show, "grid") as progress:
        grid, skipped = bench.grid(grid_sizes, repeats=min(repeats, 3), progress=progress)
    with _bar(show, "overhead", total=1) as progress:
        progress("breakdown (CVXPY, CasADi)")
        over = bench.overhead(windows=2 if args.quick else 10)
    with _bar(show, "front door", total=2) as progress:
        progress("place() total against its kernel")
        front = bench.front_door(*((4, 1, 200) if args.quick else (20, 4, 2000)),
                                 repeats=1 if args.quick else repeats, dense=not args.quick)
        progress("eiv against N")
        eiv = bench.eiv_sweep((200,) if args.quick else (400, 2000, 10_000),
                              repeats=1 if args.quick else min(repeats, 3))
    grid_table = bench.grid_markdown(grid, skipped)
    grid_slopes = bench.grid_slopes(grid)
    table += ("\n" + bench.overhead_markdown(over) + "\n" + bench.front_door_markdown(front)
              + "\n" + bench.eiv_markdown(eiv))
    out = Path(args.out) if args.out else None
    if out is not None:
        import csv
        import dataclasses

        out.mkdir(parents=True, exist_ok=True)
        (out / "bench.md").write_text(
            f"{bench.blas_threads()}\n\n{table}\nlog-log slopes: {slopes}\n\n"
            f"## Every formulation x backend\n\n{grid_table}\nlog-log slopes against p: "
            f"{grid_slopes}\n")
        for name, rows, kind in (("bench.csv", cases, bench.Case),
                                 ("grid.csv", grid, bench.GridCase)):
            with open(out / name, "w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow([f.name for f in dataclasses.fields(kind)])
                for c in rows:
                    w.writerow([getattr(c, f.name) for f in dataclasses.fields(kind)])
        bench.plot(cases, out / "bench.png")
        bench.grid_plot(grid, out / "grid.png")
    if not args.json:
        print(bench.blas_threads())
        print(table)
        print("log-log slope of time vs N:", {k: round(v, 2) for k, v in slopes.items()})
        if acc:
            print("n=20, m=4, N=2000:", acc)
        print("\n" + grid_table)
        print("log-log slope of time vs unknowns p:",
              {k: round(v, 2) for k, v in grid_slopes.items()})
    return {"blas": bench.blas_threads(), "cases": [c.__dict__ for c in cases],
            "slopes": slopes, "acceptance": acc, "overhead": over,
            "grid": [c.__dict__ for c in grid], "grid_skipped": skipped,
            "grid_slopes": grid_slopes, "front_door": front, "eiv": eiv}


def _cmd_online(args: argparse.Namespace) -> dict[str, Any]:
    from pathlib import Path

    from . import online

    spec = online.load_spec(args.spec)
    out = Path(args.out) if args.out else Path("results") / Path(args.spec).stem
    runs = online.run_spec(spec)
    files: list[str] = []
    if not args.no_figures:
        from .plots import online_figures

        out.mkdir(parents=True, exist_ok=True)
        files = [str(p) for p in online_figures(runs, out)]
    summaries = [r["summary"] for r in runs]
    if not args.json:
        head = (f"{'run':44s} {'first k':>7s} {'tilt':>6s} {'rho>1s':>7s} {'rms/ideal':>9s} "
                f"{'F err':>9s} held")
        print(spec.title)
        print(head)
        def num(value: Any, width: int, fmt: str) -> str:
            return "-".rjust(width) if value is None else f"{value:{width}{fmt}}"

        for s in summaries:
            ratio = (s["state_rms_last"] / s["state_rms_ideal_last"]
                     if s["state_rms_last"] is not None and s["state_rms_ideal_last"] else None)
            held = ", ".join(f"{k} {v}" for k, v in s["held"].items() if v)
            print(f"{s['label'][:44]:44s} {s['first_update_k']!s:>7s} "
                  f"{num(s['max_tilt_deg'], 6, '.2f')} {num(s['rho_true_max_settled'], 7, '.4f')} "
                  f"{'diverged' if ratio is None else num(ratio, 9, '.3f'):>9s} "
                  f"{num(s['final_F_rel_error'], 9, '.3g')} {held}")
        if files:
            print(f"{len(files)} figures in {out}/")
    return {"title": spec.title, "runs": summaries, "out": str(out), "files": files}


def _cmd_codegen(args: argparse.Namespace) -> dict[str, Any]:
    from .codegen import generate

    code = generate(args.spec, args.out, name=args.name, run=args.run,
                    static_work=not args.stack, order=args.order, statistic=args.statistic,
                    block=args.block, method=args.method)
    if not args.json:
        print(f"{code.source}, {code.header}: variant {code.variant}, n = {code.n}, "
              f"m = {code.m}, window N = {code.window}")
        print(f"state: {code.state_bytes} bytes (static, sizeof({code.name}_state)); stack: "
              f"{8 * code.stack_doubles} bytes of locals; {code.instructions} SX instructions")
    return code.to_dict()


def _split(text: str | None) -> list[str] | None:
    return None if text is None else [s.strip() for s in text.split(",") if s.strip()]


def _build_parser() -> tuple[_Parser, dict[str, Callable[[argparse.Namespace], dict[str, Any]]]]:
    parser = _Parser(prog="ddpp", description="Data-driven pole placement (ddpp_opt).")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    commands: dict[str, Callable[[argparse.Namespace], dict[str, Any]]] = {}

    p = sub.add_parser("place", help="place poles from logged data (CSV or NPZ)")
    p.add_argument("data", help="trajectory file (.csv with x:/u: columns, or .npz)")
    p.add_argument("--poles", required=True, help="comma-separated poles, e.g. 0.8,0.9+0.05j")
    p.add_argument("--method", default="auto",
                   help="formulation name, or auto (default: chosen from the data)")
    p.add_argument("--backend", default=None, help="backend (default: the formulation's)")
    p.add_argument("--prefilter", type=int, default=None, help="FIR prefilter order M (3.11)")
    p.add_argument("--start", type=int, default=0, help="window start i (1.9)")
    p.add_argument("--length", type=int, default=None, help="window length N (1.9)")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="formulation option (repeatable)")
    p.add_argument("--offset", choices=("auto", "true", "false", "trend"), default="auto",
                   help="fit an affine plant x(k+1) = A x + B u + c (default: auto; trend: "
                        "c + d k / N, a drifting bias)")
    p.add_argument("--realization", choices=("refined", "canonical"), default="refined",
                   help="reference-model realization (canonical: the dissertation's)")
    p.add_argument("--no-normalize", action="store_true",
                   help="solve in the data's own units (the dissertation's setting)")
    p.add_argument("--no-verify", action="store_true",
                   help="skip the independent verdict (Status.SUSPECT)")
    p.add_argument("--states", help="CSV state columns (for headers without x: prefixes)")
    p.add_argument("--inputs", help="CSV input columns (for headers without u: prefixes)")
    commands["place"] = _cmd_place

    p = sub.add_parser("derive", help="derive a robot model symbolically and discretize it")
    p.add_argument("model", help="robot-3d or robot-2d")
    p.add_argument("--preset", default=None, help="parameter preset (e.g. chapter3, chapter2)")
    p.add_argument("--h", type=float, default=None, help="sampling period in seconds")
    commands["derive"] = _cmd_derive

    p = sub.add_parser("compare", help="run a formulation comparison study (TOML spec)")
    p.add_argument("spec", help="study specification, e.g. formulations/table-3-1.toml")
    p.add_argument("--seeds", type=int, default=None, help="number of seeds (default: spec's)")
    p.add_argument("--workers", type=int, default=1, help="local worker processes")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address (tcp://...)")
    p.add_argument("--out", default=None, help="output folder (default results/SPEC)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    commands["compare"] = _cmd_compare

    p = sub.add_parser("online", help="real-time data-driven pole placement runs (chapter 4)")
    p.add_argument("spec", help="run specification, e.g. formulations/chapter-4-online.toml")
    p.add_argument("--out", default=None, help="output folder (default results/SPEC)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    commands["online"] = _cmd_online

    p = sub.add_parser("codegen", help="generate C code for one online update step")
    p.add_argument("spec", help="online specification, e.g. formulations/chapter-4-online.toml")
    p.add_argument("--out", required=True, help="output folder for NAME.c and NAME.h")
    p.add_argument("--run", default=None, help="label of the run (default: first algorithm1)")
    p.add_argument("--name", default="ddpp_step", help="prefix of the files and C symbols")
    p.add_argument("--stack", action="store_true",
                   help="intermediates of the solve on the stack, not in the state struct")
    p.add_argument("--order", choices=("natural", "sparse"), default="natural",
                   help="column order of the elimination (sparse: fewer instructions)")
    p.add_argument("--statistic", choices=("dgecon", "exact"), default="dgecon",
                   help="||X^-1||_1 of the hold rule: LAPACK's estimate or the exact value")
    p.add_argument("--block", type=int, default=None,
                   help="window variants: block length of the window's factor (a divisor)")
    p.add_argument("--method", choices=("auto", "structured", "dense"), default="auto",
                   help="the solve: structured (canonical target, m = 1; dense fallback) or "
                        "the dense LU of X only")
    commands["codegen"] = _cmd_codegen

    p = sub.add_parser("battery", help="real-plant battery: verdict hit rates, true pole errors")
    p.add_argument("spec", help="battery specification, e.g. formulations/real-plants.toml")
    p.add_argument("--seeds", type=int, default=None, help="number of seeds (default: spec's)")
    p.add_argument("--methods", default=None, help="comma-separated subset of method labels")
    p.add_argument("--plants", default=None, help="comma-separated subset of plants")
    p.add_argument("--conditions", default=None, help="comma-separated subset of conditions")
    p.add_argument("--out", default=None, help="output folder (default results/SPEC)")
    commands["battery"] = _cmd_battery

    p = sub.add_parser("bench", help="benchmark the structured solvers against dense ones")
    p.add_argument("--quick", action="store_true", help="a few small sizes (CI smoke test)")
    p.add_argument("--repeats", type=int, default=5, help="repeats per measurement (>= 1)")
    p.add_argument("--out", default=None, help="write bench.md, bench.csv, bench.png here")
    commands["bench"] = _cmd_bench

    for p in sub.choices.values():
        p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    return parser, commands


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return _json_safe(obj.tolist())
    return obj


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


@contextlib.contextmanager
def _warnings_one_line() -> Any:
    """Show each distinct Python warning once, as one stderr line."""
    seen: set[str] = set()

    def show(message: Any, category: Any, filename: str, lineno: int, file: Any = None,
             line: Any = None) -> None:
        text = f"ddpp: warning: {category.__name__}: {_one_line(str(message))}"
        if text not in seen:
            seen.add(text)
            sys.stderr.write(text + "\n")  # one write, so that lines never interleave
            sys.stderr.flush()

    with warnings.catch_warnings():
        warnings.simplefilter("default")
        warnings.showwarning = show
        yield


def _quiet_stdout() -> None:
    """After a broken pipe: send what is left (and the interpreter's final flush) nowhere."""
    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def _fail(msg: str, code: int, want_json: bool, prefix: str = "error: ") -> int:
    """Report an error (one stderr line; with ``--json`` also ``{"error": msg}`` on stdout)."""
    try:
        if want_json:
            print(json.dumps({"error": msg}), flush=True)
        print(f"ddpp: {prefix}{_one_line(msg)}", file=sys.stderr)
    except BrokenPipeError:
        _quiet_stdout()
        return 141
    return code


def _dispatch(parser: _Parser, commands: dict[str, Callable[[argparse.Namespace],
                                                             dict[str, Any]]],
              argv: list[str], want_json: bool) -> int:
    """Parse ``argv`` and run its command; returns the exit code (errors raise)."""
    with _warnings_one_line():
        help_text = io.StringIO()
        try:
            with contextlib.redirect_stdout(help_text if want_json else sys.stdout):
                args = parser.parse_args(argv)
        except _Exit as done:
            if want_json:
                print(json.dumps({"help": help_text.getvalue()}))
            return done.status
        if args.command is None:
            if want_json:
                return _fail("expected a command: " + ", ".join(commands), 2, want_json)
            parser.print_help()
            return 2
        with contextlib.redirect_stdout(io.StringIO()) if want_json \
                else contextlib.nullcontext():
            out = commands[args.command](args)
        code = int(out.pop(_EXIT_KEY, 0))
        if want_json:
            print(json.dumps(_json_safe(out), allow_nan=False))
        sys.stdout.flush()
        return code


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``ddpp`` command; returns the exit code.

    0 ok, 2 bad input, 3 a failed placement, 1 an internal error, 130 interrupted, 141 the
    output pipe was closed (see the module docstring).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    want_json = "--json" in argv[:argv.index("--")] if "--" in argv else "--json" in argv
    parser, commands = _build_parser()
    try:
        return _dispatch(parser, commands, argv, want_json)
    except BrokenPipeError:
        _quiet_stdout()
        return 141
    except KeyboardInterrupt:
        return _fail("interrupted", 130, want_json, "")
    except (DDPPError, OSError) as exc:
        return _fail(str(exc), 2, want_json)
    except (SystemExit, GeneratorExit):
        raise
    except BaseException as exc:  # a bug (also a Rust panic of a solver): one line, exit 1
        return _fail(f"internal error ({type(exc).__name__}: {exc}); please report it", 1,
                     want_json, "")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

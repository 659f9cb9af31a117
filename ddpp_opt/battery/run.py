"""Running a battery: every plant x condition x seed x method, each placement a row scored on
the true plant (see :mod:`ddpp_opt.battery`)."""

from __future__ import annotations

import argparse
import functools
import itertools
import json
import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ..errors import DDPPError, SpecError
from ..executors import make_executor
from ..validate import as_int
from .cases import Case, Condition, make_case, split_delay
from .plants import Plant
from .report import json_safe, markdown, summarize, write_rows
from .spec import BatterySpec, load_spec

__all__ = ["main", "run_battery"]

_DESCRIPTION = ("A battery of real-plant tests: plants x conditions x seeds x methods, scored "
                "on the TRUE plant.")


def _place_row(case: Case, label: str, options: dict[str, Any], bad_tol: float,
               good_tol: float) -> dict[str, Any]:
    from ..place import place

    opts = dict(options)
    if opts.get("noise_std") == "true":
        ns = case.true_noise_std
        if ns is None:
            del opts["noise_std"]
        else:
            opts["noise_std"] = ns
    row: dict[str, Any] = {"plant": case.plant, "condition": case.condition, "seed": case.seed,
                           "method": label}
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            p = place(case.traj, case.poles, **opts)
            F, status, message, cond_T = p.F, p.status.value, p.message, float(p.cond_T)
        except DDPPError as exc:
            F, status, message, cond_T = None, "error", f"{type(exc).__name__}: {exc}", math.nan
        except Exception as exc:  # a library bug must not end a long run; it is a row
            F, status, message, cond_T = None, "crash", f"{type(exc).__name__}: {exc}", math.nan
            print(f"battery: place() crashed on {case.plant} {case.condition} seed {case.seed} "
                  f"{label}: {message}", file=sys.stderr)
    seconds = time.perf_counter() - t0
    err, rho = (math.inf, math.inf) if F is None else case.score(F)
    bad = not (rho < 1 and err <= bad_tol)
    row.update(status=status, message=message, pole_error=err, rho=rho, bad=bad,
               good=bool(err <= good_tol), cond_T=cond_T, seconds=seconds,
               warnings="; ".join(sorted({f"{w.category.__name__}: {w.message}"
                                          for w in caught})))
    return row


def run_battery(
    spec_or_path: BatterySpec | str | Path | dict[str, Any],
    seeds: int | Sequence[int] | None = None,
    methods: Sequence[str] | dict[str, dict[str, Any]] | None = None,
    progress: bool | Callable[[int, int, dict[str, Any]], None] | None = None,
    *,
    plants: Sequence[str] | None = None,
    conditions: Sequence[str] | None = None,
    workers: int = 1,
) -> list[dict[str, Any]]:
    """Run every plant x condition x seed x method and score it on the true plant.

    Parameters
    ----------
    spec_or_path : BatterySpec, path or dict
        The specification (see :func:`load_spec`).
    seeds : int or sequence of int, optional
        A count (seeds 0 ... seeds - 1) or explicit seeds; default: the spec's.
    methods : sequence of str or dict, optional
        A subset of the spec's labels, or ``{label: place() keyword arguments}``.
    progress : bool or callable, optional
        True prints one line per placement to stderr; a callable gets
        ``(done, total, row)``.
    plants, conditions : sequence of str, optional
        Restrict to these plant / condition names.
    workers : int
        Local worker processes (:class:`~ddpp_opt.executors.ProcessExecutor`; 1 = this
        process). The rows are the same, in the same order. The workers are spawned, so a
        script that calls this with ``workers > 1`` must do so under
        ``if __name__ == "__main__":`` (as for any spawned process pool).

    Returns
    -------
    list of dict
        One row per placement: plant, condition, seed, method, status, message, pole_error,
        rho, bad, good, cond_T, seconds, warnings. ``status`` is ``"error"`` when ``place``
        raised a :class:`~ddpp_opt.errors.DDPPError` and ``"crash"`` for any other exception
        (the message holds it; a crash is also reported on stderr).

    Raises
    ------
    SpecError
        A bad specification, a plant, condition or method label the spec does not hold, or
        a condition with a computation delay on a plant that has no real continuous model
        (``logm(A)`` complex; checked before any placement).
    """
    spec = spec_or_path if isinstance(spec_or_path, BatterySpec) else load_spec(spec_or_path)
    seed_list = _seeds(spec, seeds)
    meths = _methods(spec, methods)
    pls = _subset("plants", spec.plants, plants)
    cds = _subset("conditions", spec.conditions, conditions)
    for pl, cd in itertools.product(pls, cds):  # before any work, not in a worker midway
        if cd.delay:
            try:
                split_delay(pl.A, pl.B, pl.h, cd.delay)
            except SpecError as exc:
                raise SpecError(f"condition {cd.name!r} on plant {pl.name!r}: {exc}; drop "
                                f"one of them") from None
    total = len(pls) * len(cds) * len(seed_list) * len(meths)
    cb = _report if progress is True else (progress or None)
    workers = as_int("workers", workers, lo=1, hi=4 * (os.cpu_count() or 1))
    cases = list(itertools.product(pls, cds, seed_list))
    executor = make_executor(workers, parallel=len(cases) > 1)
    done_rows = 0

    def report(row: dict[str, Any]) -> None:
        nonlocal done_rows
        done_rows += 1
        if cb is not None:
            cb(done_rows, total, row)

    results: dict[int, list[dict[str, Any]]] = {}

    def done(task: tuple[int, Any, Any, int], rows: list[dict[str, Any]]) -> None:
        results[task[0]] = rows
        if not executor.local:  # rows of a worker are reported as its case arrives
            for row in rows:
                report(row)

    fn = functools.partial(_case_rows, meths, spec.burn_in, spec.bad_tol, spec.good_tol,
                           report if executor.local else None)
    executor.run(fn, ((k, *c) for k, c in enumerate(cases)), done)
    return [row for k in range(len(cases)) for row in results[k]]


def _case_rows(methods: dict[str, dict[str, Any]], burn_in: int, bad_tol: float,
               good_tol: float, on_row: Callable[[dict[str, Any]], None] | None,
               task: tuple[int, Plant, Condition, int]) -> list[dict[str, Any]]:
    """The rows of one case (plant, condition, seed): one per method."""
    _, plant, cond, seed = task
    case = make_case(plant, cond, int(seed), burn_in=burn_in)
    rows = []
    for label, opts in methods.items():
        rows.append(_place_row(case, label, opts, bad_tol, good_tol))
        if on_row is not None:
            on_row(rows[-1])
    return rows


def _seeds(spec: BatterySpec, seeds: int | Sequence[int] | None) -> Sequence[int]:
    """The seeds to run: the spec's, ``range(seeds)`` for a count, or those given."""
    if seeds is None:
        return spec.seeds
    if isinstance(seeds, int):
        return range(seeds)
    return [int(s) for s in seeds]


def _methods(spec: BatterySpec, methods: Sequence[str] | dict[str, dict[str, Any]] | None
             ) -> dict[str, dict[str, Any]]:
    """The methods to run: the spec's, a subset of its labels, or those given."""
    if methods is None:
        return spec.methods
    if isinstance(methods, dict):
        return {str(k): dict(v) for k, v in methods.items()}
    missing = [lab for lab in methods if lab not in spec.methods]
    if missing:
        raise SpecError(f"methods: unknown label(s) {missing}; valid: "
                        f"{', '.join(spec.methods)}")
    return {lab: spec.methods[lab] for lab in methods}


def _subset(key: str, entries: Sequence[Any], names: Sequence[str] | None) -> list[Any]:
    """The spec's ``entries`` (plants or conditions) whose names are in ``names`` (all for
    None); a name the spec does not hold raises :class:`SpecError` (not an empty run)."""
    if names is None:
        return list(entries)
    names = [names] if isinstance(names, str) else list(names)
    have = [e.name for e in entries]
    missing = [name for name in names if name not in have]
    if missing:
        raise SpecError(f"{key}: not in the spec: {missing}; valid: {', '.join(have)}")
    return [e for e in entries if e.name in names]


def _report(i: int, tot: int, row: dict[str, Any]) -> None:
    """One progress line per placement on stderr."""
    print(f"[{i}/{tot}] {row['plant']} {row['condition']} seed {row['seed']} "
          f"{row['method']}: {row['status']} pole error {row['pole_error']:.3g} "
          f"({row['seconds']:.2f} s)", file=sys.stderr, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m ddpp_opt.battery SPEC.toml [--seeds N] [--json] [--out DIR]``.

    Prints the Markdown tables (or, with ``--json``, one JSON object with the summary and the
    rows) on stdout, progress on stderr, and writes ``rows.csv`` and ``summary.md`` to
    ``--out`` (default ``results/<spec stem>``). Returns 0, or 2 on a bad specification.
    """
    ap = argparse.ArgumentParser(prog="ddpp battery", description=_DESCRIPTION)
    ap.add_argument("spec", help="battery specification (TOML)")
    ap.add_argument("--seeds", type=int, default=None, help="number of seeds (default: spec)")
    ap.add_argument("--methods", default=None, help="comma-separated subset of method labels")
    ap.add_argument("--plants", default=None, help="comma-separated subset of plants")
    ap.add_argument("--conditions", default=None, help="comma-separated subset of conditions")
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    ap.add_argument("--out", default=None, help="output directory")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    args = ap.parse_args(argv)

    def split(s: str | None) -> list[str] | None:
        return None if s is None else [t.strip() for t in s.split(",") if t.strip()]

    try:
        spec = load_spec(args.spec)
        if args.seeds is not None and args.seeds < 1:
            raise SpecError(f"--seeds: expected an integer >= 1, got {args.seeds}")
        rows = run_battery(spec, seeds=args.seeds, methods=split(args.methods),
                           progress=not args.quiet, plants=split(args.plants),
                           conditions=split(args.conditions))
    except SpecError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    summary = summarize(rows, spec)
    md = f"## {spec.title}\n\n" + markdown(summary)
    out = Path(args.out) if args.out else Path("results") / Path(args.spec).stem
    out.mkdir(parents=True, exist_ok=True)
    write_rows(rows, out / "rows.csv")
    (out / "summary.md").write_text(md)
    if args.json:
        print(json.dumps(json_safe({"title": spec.title, "summary": summary, "rows": rows,
                                     "out": str(out)})))
    else:
        print(md, end="")
        print(f"wrote {out / 'rows.csv'} and {out / 'summary.md'}", file=sys.stderr)
    return 0


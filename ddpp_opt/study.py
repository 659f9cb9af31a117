"""Monte Carlo formulation comparisons declared in TOML (``formulations/*.toml``).

A spec names a plant (a mechanics preset, simulated nonlinearly, or a linear ``A, B``), an
experiment (initial gain, x0, excitation, per-channel noise, steps), a data window, one or more
subsystems (states, inputs, target poles, initial model) and the columns to compare (formulation,
options, prefilter, backend, and per-column overrides of noise, excitation or window). An
optional ``[sweep]`` repeats every column over the values of one parameter (``window.start``,
``window.length`` or ``noise_scale``). The tables are typed in :mod:`ddpp_opt.study_spec`.

Every (column, sweep value, seed) is one independent unit: it simulates its data from the seed
(the same seed gives the same excitation and noise in every column, so columns are compared on
the same data), runs the placement per subsystem and returns the metrics. Units run in this
process, in local worker processes or on a Dask cluster (:mod:`ddpp_opt.executors`); each
finished unit is cached as a JSON file (written atomically) under the output folder, keyed on
the canonical form of the spec's tables, so a killed run resumes where it stopped. Summaries,
the Markdown table and the output files are made by :mod:`ddpp_opt.report`.
"""

from __future__ import annotations

import functools
import hashlib
import itertools
import json
import os
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import SpecError
from .executors import check_scheduler, make_executor
from .report import markdown_table, summarize, write_atomic, write_outputs
from .result import Status
from .spec import PlantSpec, canonical_json
from .study_spec import MAX_STEPS as MAX_STEPS
from .study_spec import STUDY_METRICS as STUDY_METRICS
from .study_spec import SWEEP_PARAMETERS as SWEEP_PARAMETERS
from .study_spec import Column as Column
from .study_spec import ExperimentSpec as ExperimentSpec
from .study_spec import Spec as Spec
from .study_spec import SubsystemSpec as SubsystemSpec
from .study_spec import SweepSpec as SweepSpec
from .study_spec import WindowSpec as WindowSpec
from .study_spec import load_spec as load_spec
from .study_spec import parse_spec as parse_spec

if TYPE_CHECKING:
    from .data import Trajectory

__all__ = ["StudyResult", "Unit", "markdown_table", "read_cached", "run_study", "run_unit",
           "simulate_experiment", "summarize", "write_outputs"]
"""Also importable from here (the specs live in :mod:`ddpp_opt.study_spec`): :class:`Spec`
and its tables, :func:`load_spec`, :func:`parse_spec`, :data:`STUDY_METRICS`."""


# ------------------------------------------------------------------------------- running

@dataclass(frozen=True)
class Unit:
    """One independent piece of work: a column at a sweep value for one seed."""

    column: int
    sweep: int | None
    seed: int


@lru_cache(maxsize=16)
def simulate_experiment(plant: PlantSpec, exp: ExperimentSpec, seed: int) -> Trajectory:
    """Simulate one experiment of ``plant`` (a :class:`~ddpp_opt.data.Trajectory`; cached
    per process: columns share data for the same seed).

    The excitation is drawn from ``(seed, 0)``, the measurement noise from ``(seed, 1)``.
    """
    from .simulate import simulate

    model, _A, B, h, names = plant.build()
    n, m = B.shape
    rng_v, rng_e = (np.random.default_rng([seed, k]) for k in (0, 1))
    v = exp.excitation.signal(m, exp.steps, h, rng_v)
    return simulate(model, exp.gain_array(n, m), v, exp.x0_array(n),
                    noise_std=exp.noise_list(), rng=rng_e, state_names=names or None)


def run_unit(spec: Spec, unit: Unit) -> dict[str, Any]:
    """Run one unit; returns ``{"unit": ..., "subsystems": {name: {...}}}`` (JSON-ready).

    Per subsystem: ``metrics`` (:data:`STUDY_METRICS`, inf when the placement failed),
    ``status``, ``message``, ``F`` and ``poles`` (the true closed-loop eigenvalues
    ``eig(A + B F)`` as ``[re, im]``).

    Raises
    ------
    SpecError
        An ``initial`` column for a subsystem without ``initial_A`` and ``initial_B``.
    """
    col = spec.columns[unit.column]
    exp, window = spec.setup(unit.column, unit.sweep)
    traj = (None if col.method == "initial"
            else simulate_experiment(spec.plant, exp, unit.seed))
    out: dict[str, Any] = {"unit": [unit.column, unit.sweep, unit.seed], "subsystems": {}}
    for sub in spec.subsystems:
        out["subsystems"][sub.name] = _run_subsystem(spec, col, sub, exp, window, traj)
    return out


def _run_subsystem(spec: Spec, col: Column, sub: SubsystemSpec, exp: ExperimentSpec,
                   window: WindowSpec, traj: Any) -> dict[str, Any]:
    """The record of one subsystem of a unit (see :func:`run_unit`)."""
    from . import metrics

    _, A_lin, B_lin, h, _ = spec.plant.build()
    st, inp = sub.indices(*B_lin.shape)
    A, B = A_lin[np.ix_(st, st)], B_lin[np.ix_(st, inp)]
    poles = np.array(sub.poles)
    if col.method == "initial":
        if sub.initial_A is None or sub.initial_B is None:
            raise SpecError(f"subsystem {sub.name}: the 'initial' column needs "
                            "initial_A and initial_B")
        F = exp.gain_array(*B_lin.shape)[np.ix_(inp, st)]
        Ae, Be = np.array(sub.initial_A), np.array(sub.initial_B)
        status, message, solve_ms = Status.OPTIMAL.value, "", np.nan
    else:
        F, Ae, Be, status, message, solve_ms = _place(col, traj, st, inp, poles, window)
    vals = metrics.evaluate(F, Ae, Be, A, B, poles, pairing=spec.pairing, h=h)
    F_ideal = _ideal_gain(A, B, poles)
    vals["dF"] = (float(np.linalg.norm(F - F_ideal) / np.linalg.norm(F_ideal))
                  if F_ideal is not None and np.isfinite(F).all() else
                  (np.inf if F_ideal is not None else np.nan))
    if traj is not None:
        i0 = window.first
        N = window.length or traj.K - i0
        vals["x_max"] = float(np.max(np.linalg.norm(traj.x[st, i0:i0 + N + 1], axis=0)))
    else:
        vals["x_max"] = np.nan
    vals["solve_ms"] = solve_ms
    cl: Any = np.linalg.eigvals(A + B @ F) if np.isfinite(F).all() else []
    return {"metrics": vals, "status": status, "message": message,
            "F": np.where(np.isfinite(F), F, np.nan).tolist(),
            "poles": [[float(z.real), float(z.imag)] for z in cl]}


def _place(col: Column, traj: Any, st: list[int], inp: list[int], poles: np.ndarray,
           window: WindowSpec) -> tuple[Any, Any, Any, str, str, float]:
    """``(F, A, B, status, message, solve_ms)`` of the column's placement on a subsystem."""
    from .data import Trajectory
    from .place import place

    sub_traj = Trajectory(traj.x[st], traj.u[inp], None if traj.v is None else traj.v[inp],
                          traj.h)
    p = place(sub_traj, poles, method=col.method, prefilter=col.prefilter,
              backend=col.backend, start=window.first, length=window.length,
              **col.place.kwargs(), **col.options)
    return p.F, p.A, p.B, p.status.value, p.message, 1e3 * p.timings.solve


def _ideal_gain(A: np.ndarray, B: np.ndarray, poles: np.ndarray) -> np.ndarray | None:
    """The unique single-input gain with eig(A + B F) = poles (from the model-based
    identity, which also handles repeated poles); None for several inputs (not unique)."""
    if B.shape[1] != 1:
        return None
    from .regression.two_step import ideal_gain

    return ideal_gain(A, B, poles)


def run_units(spec: Spec, units: list[Unit]) -> list[dict[str, Any]]:
    """Run several units in this process (units of one seed share their simulations)."""
    return [run_unit(spec, u) for u in units]


# ------------------------------------------------------------------------------- cache

def _cache_path(root: Path, spec: Spec, unit: Unit) -> Path:
    """The cache file of a unit: a digest of everything that determines its numbers (the
    canonical form of the spec's tables), then the seed and sweep index."""
    col = spec.columns[unit.column]
    key = canonical_json({"base": spec.base(), "column": col.config(), "sweep": spec.sweep})
    digest = hashlib.sha256(key.encode()).hexdigest()[:16]
    sweep = "" if unit.sweep is None else f"-s{unit.sweep}"
    return root / "cache" / digest / f"seed{unit.seed}{sweep}.json"


@dataclass
class StudyResult:
    """Outcome of :func:`run_study`.

    Attributes
    ----------
    spec : Spec
    records : list of dict
        One per unit (see :func:`run_unit`), in unit order.
    seeds : int
    wall_s : float
        Wall time of the run (cached units cost nothing).
    computed, cached : int
        Units computed in this run and units read from the cache.
    """

    spec: Spec
    records: list[dict[str, Any]]
    seeds: int
    wall_s: float
    computed: int
    cached: int

    def rows(self) -> list[dict[str, Any]]:
        """Tidy rows: one per seed x column x sweep value x subsystem x metric."""
        out = []
        for rec in self.records:
            c, s, seed = rec["unit"]
            col = self.spec.columns[c]
            sweep = self.spec.sweep_value(s)
            for sub, res in rec["subsystems"].items():
                for metric, value in res["metrics"].items():
                    out.append({"seed": seed, "column": col.label, "sweep": sweep,
                                "subsystem": sub, "metric": metric, "value": value,
                                "status": res["status"]})
        return out


def _progress(total: int, enabled: bool) -> Any:
    """A tqdm bar over ``total`` units on stderr (with rate and ETA); a disabled one (drawing
    nothing) unless ``enabled``."""
    from tqdm import tqdm

    return tqdm(total=total, disable=not enabled, unit="unit", file=sys.stderr,
                dynamic_ncols=True)


def _units(spec: Spec, seeds: int) -> Iterator[Unit]:
    """Every unit, seed by seed, generated lazily (a study of 1e8 seeds holds none of them)."""
    sweeps: list[int | None] = (list(range(len(spec.sweep.values))) if spec.sweep
                                else [None])
    for seed in range(seeds):
        for s in sweeps:
            for c in range(len(spec.columns)):
                yield Unit(c, s, seed)


_RECORD_KEYS = {"metrics", "status", "message", "F", "poles"}


def read_cached(path: Path, spec: Spec, unit: Unit) -> dict[str, Any] | None:
    """A cached unit record, or None when the entry is missing or damaged.

    The entry must be UTF-8 JSON with the layout of :func:`run_unit` for this very unit: the
    unit index, one entry per subsystem of the spec, every metric a number (or null/inf/NaN),
    ``status``/``message`` strings, ``F`` a matrix of the subsystem's shape and ``poles`` a
    list of ``[re, im]`` pairs. Anything else (truncated, hand-edited, another unit's entry) is
    treated as missing, so the unit is recomputed.
    """
    try:
        rec = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        return None
    return rec if _valid_record(rec, spec, unit) else None


def _valid_record(rec: Any, spec: Spec, unit: Unit) -> bool:
    def number(v: Any) -> bool:
        return v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))

    if not isinstance(rec, dict) or set(rec) != {"unit", "subsystems"}:
        return False
    if rec["unit"] != [unit.column, unit.sweep, unit.seed]:
        return False
    subs = rec["subsystems"]
    if not isinstance(subs, dict) or list(subs) != [s.name for s in spec.subsystems]:
        return False
    for sub in spec.subsystems:
        res = subs[sub.name]
        if not isinstance(res, dict) or set(res) != _RECORD_KEYS:
            return False
        met = res["metrics"]
        if (not isinstance(met, dict) or set(met) != set(STUDY_METRICS)
                or not all(number(v) for v in met.values())):
            return False
        if not isinstance(res["status"], str) or not isinstance(res["message"], str):
            return False
        ns = len(sub.poles)  # one pole per state (checked by parse_spec)
        F = res["F"]
        if (not isinstance(F, list) or not F or not all(
                isinstance(r, list) and len(r) == ns and all(number(v) for v in r) for r in F)):
            return False
        poles = res["poles"]
        if not isinstance(poles, list) or not all(
                isinstance(z, list) and len(z) == 2 and all(number(v) for v in z)
                for z in poles):
            return False
    return True


def run_study(
    spec: Spec,
    *,
    seeds: int | None = None,
    workers: int = 1,
    scheduler: str | Any | None = None,
    out: str | Path | None = None,
    progress: bool = False,
) -> StudyResult:
    """Run every column x sweep value x seed of ``spec``.

    Units are generated and submitted as they are needed (at most a few per worker in flight),
    so the number of seeds costs no memory up front. Local workers stop by themselves when this
    process dies (they watch their parent), so a killed run leaves no orphan behind.

    Parameters
    ----------
    spec : Spec
    seeds : int, optional
        Number of seeds (0 ... seeds-1); default the spec's.
    workers : int
        Local worker processes (1 = run in this process; at most 4 per CPU).
    scheduler : str or distributed.Client, optional
        A Dask scheduler address (``tcp://host:port``, also ``tls://``, ``ucx://``, ``ws://``,
        ``wss://``, ``inproc://``; or ``host:port``) or client: run the units on that cluster
        instead of local processes (needs ``dask[distributed]``).
    out : path, optional
        Output folder; finished units are cached under ``out/cache`` and reused (a damaged or
        foreign entry is recomputed, see :func:`read_cached`).
    progress : bool
        Draw a progress bar (tqdm: units done, rate, ETA) on stderr.

    Returns
    -------
    StudyResult

    Raises
    ------
    InvalidParameterError
        Bad ``seeds``, ``workers`` or ``scheduler``.
    """
    from .validate import as_int

    seeds = spec.seeds if seeds is None else as_int("seeds", seeds, lo=1)
    workers = as_int("workers", workers, lo=1, hi=4 * (os.cpu_count() or 1))
    if scheduler is not None:
        check_scheduler(scheduler)
    n_sweeps = len(spec.sweep.values) if spec.sweep else 1
    total = seeds * n_sweeps * len(spec.columns)
    root = None if out is None else Path(out)
    records: dict[Unit, dict[str, Any]] = {}
    t0 = time.perf_counter()
    computed = 0
    with _progress(total, progress) as bar:

        def finish(units: list[Unit], recs: list[dict[str, Any]]) -> None:
            nonlocal computed
            for u, rec in zip(units, recs):
                records[u] = rec
                if root is not None:
                    write_atomic(_cache_path(root, spec, u), json.dumps(rec))
                computed += 1
                bar.update()

        todo = _tasks(spec, seeds, root, records, bar.update)
        first = list(itertools.islice(todo, 2))  # a single task is not worth a process pool
        executor = make_executor(workers, scheduler, parallel=len(first) > 1)
        todo = itertools.chain(first, todo)
        if executor.local:  # one unit a task: each is cached as soon as it is done
            todo = ([u] for t in todo for u in t)
        executor.run(functools.partial(run_units, spec), todo, finish)
    return StudyResult(spec, [records[u] for u in _units(spec, seeds)], seeds,
                       time.perf_counter() - t0, computed, total - computed)


def _tasks(spec: Spec, seeds: int, root: Path | None, records: dict[Unit, dict[str, Any]],
           cached: Any) -> Iterator[list[Unit]]:
    """Units to compute, one task per seed and sweep value (its columns share the
    simulations); cached units are read on the way into ``records`` (calling ``cached()``)."""
    group: list[Unit] = []
    key: tuple[int, int | None] | None = None
    for u in _units(spec, seeds):
        rec = None if root is None else read_cached(_cache_path(root, spec, u), spec, u)
        if rec is not None:
            records[u] = rec
            cached()
            continue
        if group and (u.seed, u.sweep) != key:
            yield group
            group = []
        key = (u.seed, u.sweep)
        group.append(u)
    if group:
        yield group

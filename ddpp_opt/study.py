"""Monte Carlo formulation comparisons declared in TOML (``formulations/*.toml``).

A spec names a plant (a mechanics preset, simulated nonlinearly, or a linear ``A, B``), an
experiment (initial gain, x0, excitation, per-channel noise, steps), a data window, one or more
subsystems (states, inputs, target poles, initial model) and the columns to compare (formulation,
options, prefilter, backend, and per-column overrides of noise, excitation or window). An
optional ``[sweep]`` repeats every column over the values of one parameter (``window.start``,
``window.length`` or ``noise_scale``).

Every (column, sweep value, seed) is one independent unit: it simulates its data from the seed
(the same seed gives the same excitation and noise in every column, so columns are compared on
the same data), runs the placement per subsystem and returns the metrics. Units run in local
worker processes by default, or on a Dask cluster; each finished unit is cached as a JSON file
(written atomically) under the output folder, so a killed run resumes where it stopped.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import multiprocessing
import os
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from .errors import DDPPError, InvalidParameterError, SpecError
from .metrics import METRICS
from .result import Status
from .validate import (
    read_toml,
    spec_get,
    spec_indices,
    spec_number,
    spec_unknown,
    spec_value,
)

__all__ = [
    "Spec",
    "StudyResult",
    "Unit",
    "load_spec",
    "parse_spec",
    "run_study",
    "run_unit",
    "summarize",
]

SWEEP_PARAMETERS = ("window.start", "window.length", "noise_scale")
STUDY_METRICS = METRICS + ("dF", "x_max", "solve_ms")
"""Table 3.1's metrics, plus ``dF = ||F - F_ideal|| / ||F_ideal||`` (single-input
subsystems: the ideal gain of the true linearization is unique; NaN otherwise),
``x_max = max_k ||x(k)||`` over the window (Fig. 2.6) and ``solve_ms``, the solver time of the
placement (:attr:`Placement.timings`)."""
EXCITATIONS = ("uniform", "gaussian", "chirp", "prbs")
MAX_STEPS = 10**6
"""Longest experiment (samples) a spec may ask for."""
_MODEL_SIZES = {"robot-3d": (6, 2), "robot-2d": (4, 1)}  # (states, inputs), before deriving


# ------------------------------------------------------------------------------- spec parsing

def _matrix(d: dict[str, Any], key: str, path: str, default: Any = ...) -> np.ndarray | None:
    value = spec_get(d, key, path, list, default)
    if value is None:
        return None
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SpecError(f"{path}.{key}: expected a numeric array, got {value!r}") from exc
    if not np.isfinite(arr).all():
        raise SpecError(f"{path}.{key}: expected finite numbers")
    return arr


def _excitation(d: dict[str, Any], path: str) -> dict[str, Any]:
    kind = spec_get(d, "kind", path, str)
    if kind not in EXCITATIONS:
        raise SpecError(f"{path}.kind: unknown excitation {kind!r}; valid: "
                        f"{', '.join(EXCITATIONS)}")
    allowed = {"uniform": ("low", "high"), "gaussian": ("std", "mean"),
               "chirp": ("f0", "f1", "amplitude", "phase"), "prbs": ("amplitude", "order", "hold")}
    spec_unknown(d, ("kind",) + allowed[kind], path)
    return dict(d)


def _check_excitation(exc: dict[str, Any], path: str, m: int, h: float) -> None:
    """Draw two samples of the excitation, so that a bad value fails here, naming its key."""
    try:
        _signal(exc, m, 2, h, np.random.default_rng(0))
    except DDPPError as exc_:
        raise SpecError(f"{path}.{exc_}") from exc_
    except TypeError as exc_:
        raise SpecError(f"{path}: bad excitation parameters {exc!r}") from exc_


@dataclass(frozen=True)
class Column:
    """One compared formulation (a column of the table)."""

    label: str
    method: str
    options: dict[str, Any] = field(default_factory=dict)
    prefilter: int | None = None
    backend: str | None = None
    noise: bool = True
    excitation: dict[str, Any] | None = None
    window: dict[str, int] = field(default_factory=dict)
    printed: dict[str, dict[str, float]] = field(default_factory=dict)
    place: dict[str, Any] = field(default_factory=dict)
    """Options of :func:`ddpp_opt.place` itself (``offset``, ``normalize``, ``realization``,
    ``verify``): the spec's ``[place]`` table, overridden by the column's."""

    def config(self) -> dict[str, Any]:
        """Everything that determines this column's numbers (for the cache key)."""
        return {"method": self.method, "options": self.options, "prefilter": self.prefilter,
                "backend": self.backend, "noise": self.noise, "excitation": self.excitation,
                "window": self.window, "place": self.place}


PLACE_OPTIONS = {"offset": (bool, str), "normalize": bool, "realization": str, "verify": bool,
                 "solver_options": dict}


def _place_options(d: dict[str, Any], path: str) -> dict[str, Any]:
    """A ``place`` table of a spec: the options of :func:`ddpp_opt.place` it may set."""
    from .realization import REALIZATIONS

    spec_unknown(d, tuple(PLACE_OPTIONS), path)
    out = {key: spec_get(d, key, path, kind) for key, kind in PLACE_OPTIONS.items() if key in d}
    if isinstance(out.get("offset"), str) and out["offset"] != "auto":
        raise SpecError(f"{path}.offset: expected true, false or \"auto\", got {out['offset']!r}")
    if out.get("realization", "refined") not in REALIZATIONS:
        raise SpecError(f"{path}.realization: expected one of {', '.join(REALIZATIONS)}, got "
                        f"{out['realization']!r}")
    return out


@dataclass(frozen=True)
class Spec:
    """A parsed, validated study specification (see :func:`parse_spec`)."""

    title: str
    seeds: int
    plant: dict[str, Any]
    experiment: dict[str, Any]
    window: dict[str, int]
    subsystems: list[dict[str, Any]]
    columns: list[Column]
    sweep: dict[str, Any] | None = None
    pairing: str = "sorted"
    source: str = ""

    def base(self) -> dict[str, Any]:
        """The part shared by all columns (for the cache key)."""
        return {"plant": self.plant, "experiment": self.experiment, "window": self.window,
                "subsystems": self.subsystems, "pairing": self.pairing}


def load_spec(path: str | Path) -> Spec:
    """Read and validate a TOML study specification.

    Raises
    ------
    SpecError
        Unreadable file, bad TOML, or an invalid entry (the message names the key).
    """
    raw = read_toml(path)
    return parse_spec(raw, str(path))


def parse_spec(raw: dict[str, Any], source: str = "") -> Spec:
    """Validate a spec dictionary (as read from TOML) and return a :class:`Spec`.

    Raises
    ------
    SpecError
        The first problem found, naming its key (e.g. ``column[2].method``).
    """
    from .regression import REGISTRY, resolve

    spec_unknown(raw, ("title", "seeds", "plant", "experiment", "window", "subsystem", "column",
                   "sweep", "pairing", "description", "place"), "")
    title = spec_get(raw, "title", "", str, Path(source).stem)
    seeds = spec_get(raw, "seeds", "", int, 20)
    if seeds < 1:
        raise SpecError(f"seeds: expected a positive integer, got {seeds}")
    pairing = spec_get(raw, "pairing", "", str, "sorted")
    if pairing not in ("sorted", "optimal"):
        raise SpecError(f"pairing: expected 'sorted' or 'optimal', got {pairing!r}")

    plant = dict(spec_get(raw, "plant", "", dict))
    if "model" in plant:
        spec_unknown(plant, ("model", "preset", "h"), "plant")
        model = spec_get(plant, "model", "plant", str)
        if model not in _MODEL_SIZES:
            raise SpecError(f"plant.model: unknown model {model!r}; valid: "
                            f"{', '.join(_MODEL_SIZES)}")
        preset = spec_get(plant, "preset", "plant", str)
        from .mechanics.robot import PRESETS

        valid = tuple(PRESETS[model]) + (("chapter2-printed",) if model == "robot-2d" else ())
        if preset not in valid:
            raise SpecError(f"plant.preset: unknown preset {preset!r} for {model}; valid: "
                            f"{', '.join(valid)}")
        # the integrator takes at most 1e9 RK4 steps of 2.5 ms per period
        plant["h"] = spec_number(plant, "h", "plant", lo=0.0, lo_open=True, hi=2.5e6)
        n_states, n_inputs = _MODEL_SIZES[model]
    else:
        spec_unknown(plant, ("A", "B", "h"), "plant")
        A, B = _matrix(plant, "A", "plant"), _matrix(plant, "B", "plant")
        assert A is not None and B is not None
        if A.ndim != 2 or A.shape[0] != A.shape[1] or B.ndim != 2 or B.shape[0] != A.shape[0]:
            raise SpecError(f"plant.B: expected A square and B with {A.shape[0]} rows, got "
                            f"shapes {A.shape} and {B.shape}")
        plant["h"] = spec_number(plant, "h", "plant", 1.0, lo=0.0, lo_open=True)
        n_states, n_inputs = B.shape

    exp = dict(spec_get(raw, "experiment", "", dict))
    spec_unknown(exp, ("steps", "x0", "gain", "noise_std", "excitation"), "experiment")
    steps = spec_number(exp, "steps", "experiment", lo=2, hi=MAX_STEPS, integer=True)
    shapes: dict[str, list[tuple[int, ...]]] = {"x0": [(n_states,)],
                                                "gain": [(n_inputs, n_states)],
              "noise_std": [(), (1,), (n_states,)]}
    for key in ("x0", "gain", "noise_std"):
        if key == "noise_std" and isinstance(exp.get(key), (int, float)):
            exp[key] = [exp[key]]
        arr = _matrix(exp, key, "experiment", None)
        if arr is not None and arr.shape not in shapes[key]:
            raise SpecError(f"experiment.{key}: expected shape "
                            f"{' or '.join(map(str, shapes[key][-1:]))}, got {arr.shape}")
        if key == "noise_std" and arr is not None and (arr < 0).any():
            raise SpecError(f"experiment.noise_std: expected values >= 0, got {arr.tolist()}")
    exp["excitation"] = _excitation(spec_get(exp, "excitation", "experiment", dict),
                                    "experiment.excitation")
    _check_excitation(exp["excitation"], "experiment.excitation", n_inputs, plant["h"])

    window = dict(spec_get(raw, "window", "", dict, {}))
    spec_unknown(window, ("start", "length"), "window")
    _check_window(window, "window", steps)

    subs: list[dict[str, Any]] = []
    raw_subs = spec_get(raw, "subsystem", "", list, None)
    if raw_subs is None:
        raw_subs = [{"name": "1", "poles": spec_get(raw, "poles", "", list)}]
    for i, s in enumerate(raw_subs):
        path = f"subsystem[{i}]"
        if not isinstance(s, dict):
            raise SpecError(f"{path}: expected a table")
        spec_unknown(s, ("name", "states", "inputs", "poles", "initial_A", "initial_B"), path)
        sub = {"name": str(spec_get(s, "name", path, (str, int), str(i + 1))),
               "states": spec_get(s, "states", path, list, None),
               "inputs": spec_get(s, "inputs", path, list, None),
               "poles": [_pole(p, f"{path}.poles") for p in spec_get(s, "poles", path, list)]}
        if sub["name"] in [t["name"] for t in subs]:
            raise SpecError(f"{path}.name: {sub['name']!r} is already the name of another "
                            "subsystem; names must be unique")
        for key, size in (("states", n_states), ("inputs", n_inputs)):
            if sub[key] is not None:
                sub[key] = spec_indices(sub[key], f"{path}.{key}", size)
        ns = n_states if sub["states"] is None else len(sub["states"])
        ni = n_inputs if sub["inputs"] is None else len(sub["inputs"])
        if len(sub["poles"]) != ns:
            raise SpecError(f"{path}.poles: expected {ns} poles (one per state), got "
                            f"{len(sub['poles'])}")
        for key, shape in (("initial_A", (ns, ns)), ("initial_B", (ns, ni))):
            arr = _matrix(s, key, path, None)
            if arr is not None and arr.shape != shape:
                raise SpecError(f"{path}.{key}: expected shape {shape}, got {arr.shape}")
            sub[key] = None if arr is None else arr.tolist()
        subs.append(sub)

    place_defaults = _place_options(spec_get(raw, "place", "", dict, {}), "place")
    columns: list[Column] = []
    for i, c in enumerate(spec_get(raw, "column", "", list)):
        path = f"column[{i}]"
        if not isinstance(c, dict):
            raise SpecError(f"{path}: expected a table")
        spec_unknown(c, ("label", "method", "options", "prefilter", "backend", "noise",
                         "excitation", "window", "printed", "place"), path)
        method = spec_get(c, "method", path, str)
        options = dict(spec_get(c, "options", path, dict, {}))
        col_place = {**place_defaults,
                     **_place_options(spec_get(c, "place", path, dict, {}), f"{path}.place")}
        if method == "auto" and c.get("backend") is not None:
            raise SpecError(f"{path}.backend: not with method 'auto' (it picks its own)")
        if method not in ("initial", "auto"):
            if method not in REGISTRY:
                raise SpecError(f"{path}.method: unknown formulation {method!r}; valid: "
                                f"initial, auto, {', '.join(sorted(REGISTRY))}")
            try:
                form = resolve(method, options)
                form.check_backend(c.get("backend"))
            except DDPPError as exc:
                raise SpecError(f"{path}: {exc}") from exc
        win = dict(spec_get(c, "window", path, dict, {}))
        spec_unknown(win, ("start", "length"), f"{path}.window")
        _check_window({**window, **win}, f"{path}.window", steps)
        exc_ = c.get("excitation")
        if exc_ is not None:
            exc_ = _excitation(spec_get(c, "excitation", path, dict), f"{path}.excitation")
            _check_excitation(exc_, f"{path}.excitation", n_inputs, plant["h"])
        printed = _printed(c, path)
        unknown = sorted(set(printed) - {t["name"] for t in subs})
        if unknown:
            raise SpecError(f"{path}.printed: unknown subsystem(s) {unknown}; valid: "
                            f"{', '.join(t['name'] for t in subs)}")
        label = spec_get(c, "label", path, str, method)
        if label in [col.label for col in columns]:
            raise SpecError(f"{path}.label: {label!r} is already the label of another column; "
                            "labels must be unique")
        columns.append(Column(
            label=label, method=method, options=options,
            prefilter=spec_number(c, "prefilter", path, None, lo=1, hi=steps, integer=True),
            backend=spec_get(c, "backend", path, str, None),
            noise=spec_get(c, "noise", path, bool, True),
            excitation=exc_, window=win, printed=printed, place=col_place))
    if not columns:
        raise SpecError("column: expected at least one [[column]]")

    sweep = raw.get("sweep")
    if sweep is not None:
        spec_unknown(spec_get(raw, "sweep", "", dict), ("parameter", "values"), "sweep")
        par = spec_get(sweep, "parameter", "sweep", str)
        if par not in SWEEP_PARAMETERS:
            raise SpecError(f"sweep.parameter: unknown {par!r}; valid: "
                            f"{', '.join(SWEEP_PARAMETERS)}")
        values = spec_get(sweep, "values", "sweep", list)
        if not values:
            raise SpecError("sweep.values: expected a non-empty list of numbers")
        integer = par != "noise_scale"
        values = [spec_value(v, f"sweep.values[{i}]", lo=0 if par != "window.length" else 1,
                             integer=integer) for i, v in enumerate(values)]
        if integer:
            key = par.split(".")[1]
            for i, v in enumerate(values):
                for c in columns:
                    _check_window({**window, **c.window, key: v}, f"sweep.values[{i}]", steps)
        sweep = {"parameter": par, "values": values}
    return Spec(title, seeds, plant, exp, window, subs, columns, sweep, pairing, source)


def _check_window(window: dict[str, Any], path: str, steps: int) -> None:
    """``start`` and ``length`` are integers and the window lies inside the experiment."""
    start = spec_value(window.get("start", 0), f"{path}.start", lo=0, hi=steps - 1,
                       integer=True)
    if window.get("length") is not None:
        spec_value(window["length"], f"{path}.length", lo=1, hi=steps - start, integer=True)


def _pole(value: Any, path: str) -> list[float]:
    """A pole as ``[re, im]`` (TOML has no complex numbers: a number or a 2-list)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return [spec_value(value, path), 0.0]
    if (isinstance(value, list) and len(value) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        return [spec_value(v, path) for v in value]
    raise SpecError(f"{path}: expected a number or [re, im], got {value!r}")


def _printed(c: dict[str, Any], path: str) -> dict[str, dict[str, float]]:
    printed = spec_get(c, "printed", path, dict, {})
    out = {}
    for sub, vals in printed.items():
        if not isinstance(vals, dict):
            raise SpecError(f"{path}.printed.{sub}: expected a table of metric values")
        spec_unknown(vals, STUDY_METRICS, f"{path}.printed.{sub}")
        out[str(sub)] = {k: spec_number(vals, k, f"{path}.printed.{sub}") for k in vals}
    return out


# ------------------------------------------------------------------------------- running

@dataclass(frozen=True)
class Unit:
    """One independent piece of work: a column at a sweep value for one seed."""

    column: int
    sweep: int | None
    seed: int


@lru_cache(maxsize=8)
def _plant(plant_json: str) -> tuple[Any, np.ndarray, np.ndarray, float, tuple[str, ...]]:
    """``(plant, A_lin, B_lin, h, state names)`` for a plant spec (cached per process)."""
    from .simulate import LinearPlant

    plant = json.loads(plant_json)
    if "model" in plant:
        from .mechanics.robot import derive

        model = derive(plant["model"], plant["preset"], plant["h"])
        return model.plant, model.A, model.B, model.h, tuple(model.states)
    A, B = np.array(plant["A"], float), np.array(plant["B"], float)
    return LinearPlant(A, B, plant["h"]), A, B, float(plant["h"]), ()


def _signal(exc: dict[str, Any], m: int, K: int, h: float, rng: np.random.Generator) -> np.ndarray:
    from . import signals

    kind = exc["kind"]
    args = {k: v for k, v in exc.items() if k != "kind"}
    if kind == "chirp":
        return signals.chirp(m, K, h, **args)
    return getattr(signals, kind)(m, K, **args, rng=rng)


@lru_cache(maxsize=16)
def _experiment(plant_json: str, exp_json: str, seed: int) -> Any:
    """Simulate one experiment (cached per process: columns share data for the same seed)."""
    from .simulate import simulate

    plant, _A, B, h, names = _plant(plant_json)
    exp = json.loads(exp_json)
    n, m = B.shape
    steps = int(exp["steps"])
    rng_v, rng_e = (np.random.default_rng([seed, k]) for k in (0, 1))
    v = _signal(exp["excitation"], m, steps, h, rng_v)
    gain = np.array(exp.get("gain") or np.zeros((m, n)), float)
    x0 = np.array(exp.get("x0") or np.zeros(n), float)
    noise = exp.get("noise_std")
    return simulate(plant, gain, v, x0, noise_std=noise, rng=rng_e,
                    state_names=names or None)


def _unit_setup(spec: Spec, unit: Unit) -> tuple[dict[str, Any], dict[str, int]]:
    """The experiment and window of a unit (column overrides, then the sweep value)."""
    col = spec.columns[unit.column]
    exp = dict(spec.experiment)
    if col.excitation is not None:
        exp["excitation"] = col.excitation
    window = {**spec.window, **col.window}
    scale = 1.0
    if spec.sweep is not None and unit.sweep is not None:
        par, value = spec.sweep["parameter"], spec.sweep["values"][unit.sweep]
        if par == "noise_scale":
            scale = float(value)
        else:
            window[par.split(".")[1]] = int(value)
    noise = exp.get("noise_std")
    exp["noise_std"] = (None if not col.noise or noise is None or scale == 0
                        else (np.array(noise, float) * scale).tolist())
    return exp, window


def run_unit(spec: Spec, unit: Unit) -> dict[str, Any]:
    """Run one unit; returns ``{"unit": ..., "subsystems": {name: {...}}}`` (JSON-ready).

    Per subsystem: ``metrics`` (:data:`ddpp_opt.metrics.METRICS`, inf when the placement
    failed), ``status``, ``F`` and ``poles`` (the true closed-loop eigenvalues
    ``eig(A + B F)`` as ``[re, im]``).
    """
    from . import metrics
    from .data import Trajectory
    from .place import place

    col = spec.columns[unit.column]
    exp, window = _unit_setup(spec, unit)
    plant_json = json.dumps(spec.plant, sort_keys=True)
    _, A_lin, B_lin, h, _ = _plant(plant_json)
    traj = (None if col.method == "initial"
            else _experiment(plant_json, json.dumps(exp, sort_keys=True), unit.seed))
    gain = np.array(exp.get("gain") or np.zeros(B_lin.shape[::-1]), float)
    out: dict[str, Any] = {"unit": [unit.column, unit.sweep, unit.seed], "subsystems": {}}
    for sub in spec.subsystems:
        st = sub["states"] or list(range(A_lin.shape[0]))
        inp = sub["inputs"] or list(range(B_lin.shape[1]))
        A, B = A_lin[np.ix_(st, st)], B_lin[np.ix_(st, inp)]
        poles = np.array([complex(*p) for p in sub["poles"]])
        status, message, solve_ms = Status.OPTIMAL.value, "", np.nan
        if col.method == "initial":
            if sub["initial_A"] is None or sub["initial_B"] is None:
                raise SpecError(f"subsystem {sub['name']}: the 'initial' column needs "
                                "initial_A and initial_B")
            F = gain[np.ix_(inp, st)]
            Ae, Be = np.array(sub["initial_A"]), np.array(sub["initial_B"])
        else:
            assert traj is not None
            sub_traj = Trajectory(traj.x[st], traj.u[inp], None if traj.v is None else
                                  traj.v[inp], traj.h)
            p = place(sub_traj, poles, method=col.method, prefilter=col.prefilter,
                      backend=col.backend, start=window.get("start", 0),
                      length=window.get("length"), **col.place, **col.options)
            F, Ae, Be = p.F, p.A, p.B
            status, message = p.status.value, p.message
            solve_ms = 1e3 * p.timings.solve
        vals = metrics.evaluate(F, Ae, Be, A, B, poles, pairing=spec.pairing, h=h)
        F_ideal = _ideal_gain(A, B, poles)
        vals["dF"] = (float(np.linalg.norm(F - F_ideal) / np.linalg.norm(F_ideal))
                      if F_ideal is not None and np.isfinite(F).all() else
                      (np.inf if F_ideal is not None else np.nan))
        if traj is not None:
            i0, N = window.get("start", 0), window.get("length") or traj.K - window.get("start", 0)
            vals["x_max"] = float(np.max(np.linalg.norm(traj.x[st, i0:i0 + N + 1], axis=0)))
        else:
            vals["x_max"] = np.nan
        vals["solve_ms"] = solve_ms
        cl: Any = np.linalg.eigvals(A + B @ F) if np.isfinite(F).all() else []
        out["subsystems"][sub["name"]] = {
            "metrics": vals, "status": status, "message": message,
            "F": np.where(np.isfinite(F), F, np.nan).tolist(),
            "poles": [[float(z.real), float(z.imag)] for z in cl],
        }
    return out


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


def _cache_path(root: Path, spec: Spec, unit: Unit) -> Path:
    col = spec.columns[unit.column]
    key = json.dumps({"base": spec.base(), "column": col.config(), "sweep": spec.sweep},
                     sort_keys=True, default=str)
    digest = hashlib.sha256(key.encode()).hexdigest()[:16]
    sweep = "" if unit.sweep is None else f"-s{unit.sweep}"
    return root / "cache" / digest / f"seed{unit.seed}{sweep}.json"


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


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
            sweep = None if s is None or self.spec.sweep is None else self.spec.sweep["values"][s]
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
    sweeps: list[int | None] = (list(range(len(spec.sweep["values"]))) if spec.sweep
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
    if not isinstance(subs, dict) or list(subs) != [s["name"] for s in spec.subsystems]:
        return False
    for sub in spec.subsystems:
        res = subs[sub["name"]]
        if not isinstance(res, dict) or set(res) != _RECORD_KEYS:
            return False
        met = res["metrics"]
        if (not isinstance(met, dict) or set(met) != set(STUDY_METRICS)
                or not all(number(v) for v in met.values())):
            return False
        if not isinstance(res["status"], str) or not isinstance(res["message"], str):
            return False
        ns = len(sub["poles"])  # one pole per state (checked by parse_spec)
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
        _check_scheduler(scheduler)
    n_sweeps = len(spec.sweep["values"]) if spec.sweep else 1
    total = seeds * n_sweeps * len(spec.columns)
    root = None if out is None else Path(out)
    records: dict[Unit, dict[str, Any]] = {}
    t0 = time.perf_counter()
    bar = _progress(total, progress)
    computed = 0

    def tasks() -> Iterator[list[Unit]]:
        """Units to compute, one task per seed and sweep value (its columns share the
        simulations); cached units are read on the way."""
        group: list[Unit] = []
        key: tuple[int, int | None] | None = None
        for u in _units(spec, seeds):
            rec = None if root is None else read_cached(_cache_path(root, spec, u), spec, u)
            if rec is not None:
                records[u] = rec
                bar.update()
                continue
            if group and (u.seed, u.sweep) != key:
                yield group
                group = []
            key = (u.seed, u.sweep)
            group.append(u)
        if group:
            yield group

    def finish(u: Unit, rec: dict[str, Any]) -> None:
        nonlocal computed
        records[u] = rec
        if root is not None:
            _write_atomic(_cache_path(root, spec, u), json.dumps(rec))
        computed += 1
        bar.update()

    with bar:
        todo = tasks()
        first = list(itertools.islice(todo, 2))  # a single task is not worth a process pool
        todo = itertools.chain(first, todo)
        if scheduler is not None:
            _run_dask(spec, todo, scheduler, finish, workers)
        elif workers > 1 and len(first) > 1:
            with _single_threaded_blas():  # workers are spawned at the first submits
                _run_pool(spec, todo, workers, finish)
        else:
            for t in todo:
                for u in t:
                    finish(u, run_unit(spec, u))
    return StudyResult(spec, [records[u] for u in _units(spec, seeds)], seeds,
                       time.perf_counter() - t0, computed, total - computed)


def _run_pool(spec: Spec, tasks: Iterator[list[Unit]], workers: int,
              finish: Callable[[Unit, dict[str, Any]], None]) -> None:
    """Run the tasks on local spawned processes, at most two per worker in flight."""
    from concurrent.futures import FIRST_COMPLETED, wait

    pool = ProcessPoolExecutor(max_workers=workers,
                               mp_context=multiprocessing.get_context("spawn"),
                               initializer=_watch_parent, initargs=(os.getpid(),))
    try:
        pending: dict[Any, list[Unit]] = {}
        for k, t in enumerate(tasks):
            with _sigint_ignored(k < workers):  # the first submits spawn the workers
                pending[pool.submit(run_units, spec, t)] = t
            while len(pending) >= 2 * workers:
                ready, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in ready:
                    for u, rec in zip(pending.pop(fut), fut.result()):
                        finish(u, rec)
        for fut in list(pending):
            for u, rec in zip(pending.pop(fut), fut.result()):
                finish(u, rec)
    except BaseException:  # Ctrl-C or a failed unit: drop the queued work, do not wait
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()


_PARENT_POLL_S = 0.5


@contextlib.contextmanager
def _sigint_ignored(active: bool) -> Iterator[None]:
    """Ignore SIGINT while worker processes are spawned: they inherit the ignored signal from
    their first instruction on, so a Ctrl-C during their start-up cannot interrupt them (the
    parent handles it). Only the main thread can change signal handlers."""
    import signal
    import threading

    if not active or threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _watch_parent(parent: int) -> None:
    """Worker initializer: a daemon thread ends this worker as soon as its parent is gone
    (SIGKILL of the study leaves no orphan: the worker is re-parented and sees a new
    ``getppid``). Ctrl-C is left to the parent, which cancels the queued units; a worker
    finishes the unit it is running."""
    import signal
    import threading
    import warnings

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # stdout belongs to the parent (``--json`` prints one object there): workers write none
    with contextlib.suppress(OSError, ValueError):
        os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
    sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - lives as long as the worker
    seen: set[str] = set()

    def show(message: Any, category: Any, *args: Any, **kwargs: Any) -> None:
        text = f"ddpp: warning: {category.__name__}: {' '.join(str(message).split())}"
        if text not in seen:  # one line per distinct warning, as the CLI prints them
            seen.add(text)
            with contextlib.suppress(OSError):  # one write: lines of workers never interleave
                os.write(2, (text[:4000] + "\n").encode(errors="replace"))

    warnings.showwarning = show

    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(_PARENT_POLL_S)

    threading.Thread(target=watch, name="ddpp-watch-parent", daemon=True).start()


_SCHEMES = ("tcp", "tls", "ucx", "ws", "wss", "inproc")


def _check_scheduler(scheduler: Any) -> None:
    """A scheduler is a Dask Client or an address ``scheme://host[:port]`` or ``host:port``."""
    import re

    if isinstance(scheduler, str):
        if re.fullmatch(rf"({'|'.join(_SCHEMES)})://[^\s/]+/?|[^\s/:]+:\d+", scheduler):
            return  # scheme://host[:port], or host:port (Dask's default scheme tcp)
        raise InvalidParameterError(
            f"scheduler: expected a Dask scheduler address like tcp://host:8786 (schemes "
            f"{', '.join(_SCHEMES)}), got {scheduler!r}")
    if type(scheduler).__name__ != "Client":
        raise InvalidParameterError(
            f"scheduler: expected an address or a distributed.Client, got "
            f"{type(scheduler).__name__}")


@contextlib.contextmanager
def _single_threaded_blas() -> Iterator[None]:
    """Worker processes get one BLAS/OpenMP thread each: with K workers on K cores, threaded
    BLAS on these small problems only contends (measured: 2 workers were 2x slower than one
    process with the default threads). Spawned workers read the variables at start-up."""
    keys = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
    saved = {k: os.environ.get(k) for k in keys}
    os.environ.update({k: "1" for k in keys})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _run_dask(spec: Spec, tasks: Iterator[list[Unit]], scheduler: Any,
              finish: Callable[[Unit, dict[str, Any]], None], workers: int) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise DDPPError("scheduler: Dask is not installed (pip install 'dask[distributed]')"
                        ) from exc
    if isinstance(scheduler, Client):
        client = scheduler
    else:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise DDPPError(f"scheduler: cannot connect to {scheduler}: "
                            f"{exc or type(exc).__name__}") from exc
    try:
        in_flight = max(4, 2 * sum(client.nthreads().values()), 2 * workers)
        index: dict[Any, list[Unit]] = {}
        queue = as_completed()
        for t in tasks:
            fut = client.submit(run_units, spec, t, pure=False)
            index[fut.key] = t
            queue.add(fut)
            while queue.count() >= in_flight:
                _dask_finish(next(queue), index, finish)
        for fut in queue:
            _dask_finish(fut, index, finish)
    finally:
        if client is not scheduler:
            client.close()


def _dask_finish(fut: Any, index: dict[Any, list[Unit]],
                 finish: Callable[[Unit, dict[str, Any]], None]) -> None:
    for u, rec in zip(index.pop(fut.key), fut.result()):
        finish(u, rec)


# ------------------------------------------------------------------------------- summaries

def summarize(result: StudyResult) -> list[dict[str, Any]]:
    """Median and quartiles per column x sweep value x subsystem and metric.

    Returns a list of ``{"label", "subsystem", "sweep", "median", "q25", "q75", "printed",
    "failed", "suspect"}`` in spec order; ``failed`` counts placements without a gain (status
    neither ok nor suspect), ``suspect`` those the independent verdict flagged
    (``Status.SUSPECT``: the metrics still use their gain and model).
    """
    groups: dict[tuple[int, int | None, str], list[dict[str, Any]]] = {}
    for rec in result.records:
        c, s, _ = rec["unit"]
        for sub, res in rec["subsystems"].items():
            groups.setdefault((c, s, sub), []).append(res)
    out = []
    for (c, s, sub), runs in groups.items():
        col = result.spec.columns[c]
        stats: dict[str, dict[str, float]] = {"median": {}, "q25": {}, "q75": {}}
        for metric in STUDY_METRICS:
            vals = np.array([r["metrics"].get(metric, np.nan) for r in runs], float)
            if np.isnan(vals).all():
                continue
            q25, med, q75 = np.percentile(vals, [25, 50, 75])
            stats["median"][metric], stats["q25"][metric], stats["q75"][metric] = med, q25, q75
        out.append({"label": col.label, "subsystem": sub,
                    "sweep": None if s is None or result.spec.sweep is None
                    else result.spec.sweep["values"][s],
                    **stats, "printed": col.printed.get(sub, {}),
                    "failed": sum(_failed(r["status"]) for r in runs),
                    "suspect": sum(_status(r["status"]) is Status.SUSPECT for r in runs)})
    return out


def _status(value: str) -> Status | None:
    """The :class:`~ddpp_opt.result.Status` of a record's status string (records, also cached
    ones, store its value); None for a string that is no status."""
    try:
        return Status(value)
    except ValueError:
        return None


def _failed(value: str) -> bool:
    """A placement without a gain: a status neither ok nor suspect (or no status at all)."""
    st = _status(value)
    return st is None or not (st.ok or st is Status.SUSPECT)


def markdown_table(result: StudyResult) -> str:
    """Medians with interquartile ranges, the printed values alongside where given."""
    summary = summarize(result)
    lines = [f"## {result.spec.title}", "",
             f"Medians over {result.seeds} seeds [25%, 75%]; printed values in *italics*.", ""]
    sweep = result.spec.sweep is not None
    shown = [k for k in STUDY_METRICS if any(k in r["median"] for r in summary)]
    head = ["column", "subsystem"] + (["sweep"] if sweep else []) + shown
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in summary:
        cells = [row["label"], row["subsystem"]] + ([str(row["sweep"])] if sweep else [])
        for metric in shown:
            if metric not in row["median"]:
                cells.append("-")
                continue
            cell = (f"{row['median'][metric]:.4g} [{row['q25'][metric]:.3g}, "
                    f"{row['q75'][metric]:.3g}]")
            if metric in row["printed"]:
                cell += f" *{row['printed'][metric]:g}*"
            cells.append(cell)
        if row["failed"]:
            cells[0] += f" ({row['failed']} failed)"
        if row["suspect"]:
            cells[0] += f" ({row['suspect']} suspect)"
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_outputs(result: StudyResult, out: str | Path, figures: bool = True) -> list[Path]:
    """Write ``results.csv`` (tidy), ``table.md`` and the PNG figures into ``out``."""
    import csv
    import io

    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    rows = result.rows()
    writer = csv.DictWriter(buf, fieldnames=["seed", "column", "sweep", "subsystem", "metric",
                                             "value", "status"])
    writer.writeheader()
    writer.writerows(rows)
    _write_atomic(root / "results.csv", buf.getvalue())
    _write_atomic(root / "table.md", markdown_table(result))
    paths = [root / "results.csv", root / "table.md"]
    if figures:
        from . import plots

        spec = result.spec
        plant_json = json.dumps(spec.plant, sort_keys=True)
        responses: dict[str, Any] = {}
        for c, col in enumerate(spec.columns):  # seed 0 of every distinct experiment
            exp, _ = _unit_setup(spec, Unit(c, None, 0))
            key = json.dumps(exp, sort_keys=True)
            name = (col.excitation or exp["excitation"])["kind"] + (
                " + noise" if exp["noise_std"] else "")
            responses.setdefault(name, _experiment(plant_json, key, 0))
        paths += plots.study_figures(summarize(result), result.records, spec, responses, root)
    return paths

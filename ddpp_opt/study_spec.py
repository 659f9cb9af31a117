"""The typed tables of a study specification (``formulations/*.toml``, ``ddpp compare``).

One small frozen dataclass per TOML table, each with its own ``from_toml(table, path, ...)``
that validates it and names the key in its :class:`~ddpp_opt.errors.SpecError`:
``[plant]`` (:class:`~ddpp_opt.spec.PlantSpec`), ``[experiment]`` (:class:`ExperimentSpec`),
``[window]`` (:class:`WindowSpec`), ``[[subsystem]]`` (:class:`SubsystemSpec`), ``[[column]]``
(:class:`Column`), ``[sweep]`` (:class:`SweepSpec`) and ``[place]``
(:class:`~ddpp_opt.spec.PlaceOptions`); :class:`Spec` composes them (:func:`parse_spec`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import DDPPError, SpecError
from .metrics import METRICS
from .spec import (
    ExcitationSpec,
    PlaceOptions,
    PlantSpec,
    canonical,
    spec_matrix,
    spec_poles,
    spec_table,
)
from .validate import (
    read_toml,
    spec_get,
    spec_indices,
    spec_number,
    spec_unknown,
    spec_value,
)

__all__ = [
    "MAX_STEPS",
    "STUDY_METRICS",
    "SWEEP_PARAMETERS",
    "Column",
    "ExperimentSpec",
    "Spec",
    "SubsystemSpec",
    "SweepSpec",
    "WindowSpec",
    "load_spec",
    "parse_spec",
]

SWEEP_PARAMETERS = ("window.start", "window.length", "noise_scale")
STUDY_METRICS = METRICS + ("dF", "x_max", "solve_ms")
"""Table 3.1's metrics, plus ``dF = ||F - F_ideal|| / ||F_ideal||`` (single-input
subsystems: the ideal gain of the true linearization is unique; NaN otherwise),
``x_max = max_k ||x(k)||`` over the window (Fig. 2.6) and ``solve_ms``, the solver time of the
placement (:attr:`Placement.timings`)."""
MAX_STEPS = 10**6
"""Longest experiment (samples) a spec may ask for."""

Matrix = tuple[tuple[float, ...], ...]


def _nested(a: np.ndarray | None) -> Matrix | None:
    return None if a is None else tuple(tuple(float(v) for v in row) for row in a)


def _table(d: dict[str, Any], key: str, path: str, default: Any = ...) -> dict[str, Any]:
    """``d[key]`` as a table (a copy), naming ``path.key`` when it is not one."""
    return dict(spec_get(d, key, path, dict, default))


# ------------------------------------------------------------------------------ experiment

@dataclass(frozen=True)
class ExperimentSpec:
    """The ``[experiment]`` table: one closed-loop run ``u = gain x + v``.

    Attributes
    ----------
    steps : int
        Samples K.
    excitation : ExcitationSpec
        The signal v.
    x0 : tuple of float, optional
        Initial state (default zeros).
    gain : tuple of tuples, optional
        Initial gain F0, shape (m, n) (default zeros).
    noise_std : tuple of float, optional
        Measurement noise std, one value or one per state.
    """

    steps: int
    excitation: ExcitationSpec
    x0: tuple[float, ...] | None = None
    gain: Matrix | None = None
    noise_std: tuple[float, ...] | None = None

    @classmethod
    def from_toml(cls, d: dict[str, Any], path: str = "experiment", *,
                  sizes: tuple[int, int], h: float) -> ExperimentSpec:
        """Validate the table for a plant of ``sizes = (n, m)`` sampled with ``h``.

        Raises
        ------
        SpecError
            The first problem found, naming its key (e.g. ``experiment.x0``).
        """
        n, m = sizes
        d = dict(d)
        spec_unknown(d, ("steps", "x0", "gain", "noise_std", "excitation"), path)
        steps = spec_number(d, "steps", path, lo=2, hi=MAX_STEPS, integer=True)
        shapes: dict[str, list[tuple[int, ...]]] = {"x0": [(n,)], "gain": [(m, n)],
                                                    "noise_std": [(), (1,), (n,)]}
        if isinstance(d.get("noise_std"), (int, float)):
            d["noise_std"] = [d["noise_std"]]
        arrays = {}
        for key in ("x0", "gain", "noise_std"):
            arr = spec_matrix(d, key, path, None)
            if arr is not None and arr.shape not in shapes[key]:
                raise SpecError(f"{path}.{key}: expected shape "
                                f"{' or '.join(map(str, shapes[key][-1:]))}, got {arr.shape}")
            arrays[key] = arr
        noise = arrays["noise_std"]
        if noise is not None and (noise < 0).any():
            raise SpecError(f"{path}.noise_std: expected values >= 0, got {noise.tolist()}")
        excitation = ExcitationSpec.from_toml(spec_get(d, "excitation", path, dict),
                                              f"{path}.excitation")
        excitation.check(f"{path}.excitation", m, h)
        x0 = arrays["x0"]
        return cls(steps, excitation, None if x0 is None else tuple(map(float, x0)),
                   _nested(arrays["gain"]),
                   None if noise is None else tuple(map(float, noise.ravel())))

    def gain_array(self, n: int, m: int) -> np.ndarray:
        """The initial gain as an ``(m, n)`` array (zeros when not given)."""
        return np.array(self.gain if self.gain else np.zeros((m, n)), float)

    def x0_array(self, n: int) -> np.ndarray:
        """The initial state (zeros when not given)."""
        return np.array(self.x0 if self.x0 else np.zeros(n), float)

    def noise_list(self) -> list[float] | None:
        """The noise std as ``simulate`` takes it (None: noiseless)."""
        return None if self.noise_std is None else list(self.noise_std)


# --------------------------------------------------------------------------------- window

@dataclass(frozen=True)
class WindowSpec:
    """A ``[window]`` table: the samples handed to the placement (None: not given).

    Attributes
    ----------
    start : int, optional
        First sample (default 0).
    length : int, optional
        Window length N (default: to the end of the experiment).
    """

    start: int | None = None
    length: int | None = None

    @classmethod
    def from_toml(cls, d: dict[str, Any], path: str = "window", *, steps: int,
                  base: WindowSpec | None = None) -> WindowSpec:
        """Validate a window table; with ``base`` (the spec's window) the table overrides it
        and the merged window is checked.

        Raises
        ------
        SpecError
            Unknown key, a non-integer, or a window outside the experiment (names the key).
        """
        spec_unknown(d, ("start", "length"), path)
        merged = {**({} if base is None else base.given()), **d}
        start, length = _check_window(merged, path, steps)
        return cls(start if "start" in d else None, length if "length" in d else None)

    def given(self) -> dict[str, int]:
        """The entries given, as a dict."""
        return {k: v for k, v in (("start", self.start), ("length", self.length))
                if v is not None}

    def merged(self, other: WindowSpec) -> WindowSpec:
        """This window overridden by the entries ``other`` gives."""
        return dataclasses.replace(self, **other.given())

    def check(self, path: str, steps: int) -> None:
        """The window lies inside an experiment of ``steps`` samples (names ``path``)."""
        _check_window(self.given(), path, steps)

    @property
    def first(self) -> int:
        """The first sample (0 when not given)."""
        return 0 if self.start is None else self.start


def _check_window(window: dict[str, Any], path: str, steps: int) -> tuple[int, int | None]:
    """``start`` and ``length`` are integers and the window lies inside the experiment."""
    start = spec_value(window.get("start", 0), f"{path}.start", lo=0, hi=steps - 1,
                       integer=True)
    length = window.get("length")
    if length is not None:
        length = spec_value(length, f"{path}.length", lo=1, hi=steps - start, integer=True)
    return start, length


# ------------------------------------------------------------------------------ subsystem

@dataclass(frozen=True)
class SubsystemSpec:
    """A ``[[subsystem]]`` table: states and inputs placed together.

    Attributes
    ----------
    name : str
    poles : tuple of complex
        Target poles, one per state.
    states, inputs : tuple of int, optional
        Indices into the plant's states and inputs (default all).
    initial_A, initial_B : tuple of tuples, optional
        The initial model (for the ``initial`` column).
    """

    name: str
    poles: tuple[complex, ...]
    states: tuple[int, ...] | None = None
    inputs: tuple[int, ...] | None = None
    initial_A: Matrix | None = None
    initial_B: Matrix | None = None

    @classmethod
    def from_toml(cls, s: Any, path: str, *, sizes: tuple[int, int],
                  default_name: str) -> SubsystemSpec:
        """Validate one subsystem of a plant of ``sizes = (n, m)``.

        Raises
        ------
        SpecError
            The first problem found, naming its key (e.g. ``subsystem[0].poles``).
        """
        spec_table(s, path, ("name", "states", "inputs", "poles", "initial_A", "initial_B"))
        name = str(spec_get(s, "name", path, (str, int), default_name))
        idx: dict[str, tuple[int, ...] | None] = {}
        for key, size in (("states", sizes[0]), ("inputs", sizes[1])):
            value = spec_get(s, key, path, list, None)
            idx[key] = None if value is None else tuple(spec_indices(value, f"{path}.{key}",
                                                                     size))
        poles = spec_poles(spec_get(s, "poles", path, list), f"{path}.poles")
        ns = sizes[0] if idx["states"] is None else len(idx["states"])
        ni = sizes[1] if idx["inputs"] is None else len(idx["inputs"])
        if len(poles) != ns:
            raise SpecError(f"{path}.poles: expected {ns} poles (one per state), got "
                            f"{len(poles)}")
        initial = {}
        for key, shape in (("initial_A", (ns, ns)), ("initial_B", (ns, ni))):
            arr = spec_matrix(s, key, path, None)
            if arr is not None and arr.shape != shape:
                raise SpecError(f"{path}.{key}: expected shape {shape}, got {arr.shape}")
            initial[key] = _nested(arr)
        return cls(name, poles, idx["states"], idx["inputs"], **initial)

    def indices(self, n: int, m: int) -> tuple[list[int], list[int]]:
        """``(states, inputs)`` as index lists (all of them when not given)."""
        return (list(self.states or range(n)), list(self.inputs or range(m)))


# --------------------------------------------------------------------------------- column

@dataclass(frozen=True)
class Column:
    """A ``[[column]]`` table: one compared formulation (a column of the table).

    ``label`` and ``printed`` do not change the numbers and are left out of :meth:`config`.
    """

    label: str
    method: str
    options: dict[str, Any] = field(default_factory=dict, hash=False)
    prefilter: int | None = None
    backend: str | None = None
    noise: bool = True
    excitation: ExcitationSpec | None = None
    window: WindowSpec = WindowSpec()
    printed: dict[str, dict[str, float]] = field(default_factory=dict, hash=False)
    place: PlaceOptions = PlaceOptions()
    """Options of :func:`ddpp_opt.place` itself (``offset``, ``normalize``, ``realization``,
    ``verify``): the spec's ``[place]`` table, overridden by the column's."""

    @classmethod
    def from_toml(cls, c: Any, path: str, *, spec: Spec) -> Column:
        """Validate one column against the rest of the spec (its plant, experiment, window,
        subsystems and ``[place]`` defaults; ``spec.columns`` are the columns before it).

        Raises
        ------
        SpecError
            The first problem found, naming its key (e.g. ``column[2].method``).
        """
        spec_table(c, path, ("label", "method", "options", "prefilter", "backend", "noise",
                             "excitation", "window", "printed", "place"))
        method = spec_get(c, "method", path, str)
        options = _table(c, "options", path, {})
        place = spec.place.merged(PlaceOptions.from_toml(_table(c, "place", path, {}),
                                                         f"{path}.place"))
        _check_method(method, options, c.get("backend"), path)
        steps = spec.experiment.steps
        window = WindowSpec.from_toml(_table(c, "window", path, {}), f"{path}.window",
                                      steps=steps, base=spec.window)
        excitation = None
        if c.get("excitation") is not None:
            excitation = ExcitationSpec.from_toml(spec_get(c, "excitation", path, dict),
                                                  f"{path}.excitation")
            excitation.check(f"{path}.excitation", spec.plant.sizes[1], spec.plant.h)
        printed = _printed(c, path, [s.name for s in spec.subsystems])
        label = spec_get(c, "label", path, str, method)
        if label in [col.label for col in spec.columns]:
            raise SpecError(f"{path}.label: {label!r} is already the label of another column; "
                            "labels must be unique")
        return cls(label=label, method=method, options=options,
                   prefilter=spec_number(c, "prefilter", path, None, lo=1, hi=steps,
                                         integer=True),
                   backend=spec_get(c, "backend", path, str, None),
                   noise=spec_get(c, "noise", path, bool, True),
                   excitation=excitation, window=window, printed=printed, place=place)

    def config(self) -> dict[str, Any]:
        """Everything that determines this column's numbers (canonical, for the cache key)."""
        return canonical({"method": self.method, "options": self.options,
                          "prefilter": self.prefilter, "backend": self.backend,
                          "noise": self.noise, "excitation": self.excitation,
                          "window": self.window, "place": self.place})


def _check_method(method: str, options: dict[str, Any], backend: Any, path: str) -> None:
    """A known formulation whose options and backend it accepts (or initial / auto)."""
    from .regression import REGISTRY, resolve

    if method == "auto" and backend is not None:
        raise SpecError(f"{path}.backend: not with method 'auto' (it picks its own)")
    if method in ("initial", "auto"):
        return
    if method not in REGISTRY:
        raise SpecError(f"{path}.method: unknown formulation {method!r}; valid: "
                        f"initial, auto, {', '.join(sorted(REGISTRY))}")
    try:
        resolve(method, options).check_backend(backend)
    except DDPPError as exc:
        raise SpecError(f"{path}: {exc}") from exc


def _printed(c: dict[str, Any], path: str,
             subsystems: list[str]) -> dict[str, dict[str, float]]:
    printed = spec_get(c, "printed", path, dict, {})
    out = {}
    for sub, vals in printed.items():
        if not isinstance(vals, dict):
            raise SpecError(f"{path}.printed.{sub}: expected a table of metric values")
        spec_unknown(vals, STUDY_METRICS, f"{path}.printed.{sub}")
        out[str(sub)] = {k: spec_number(vals, k, f"{path}.printed.{sub}") for k in vals}
    unknown = sorted(set(out) - set(subsystems))
    if unknown:
        raise SpecError(f"{path}.printed: unknown subsystem(s) {unknown}; valid: "
                        f"{', '.join(subsystems)}")
    return out


# ---------------------------------------------------------------------------------- sweep

@dataclass(frozen=True)
class SweepSpec:
    """A ``[sweep]`` table: every column is repeated over the values of one parameter.

    Attributes
    ----------
    parameter : str
        One of :data:`SWEEP_PARAMETERS`.
    values : tuple of number
    """

    parameter: str
    values: tuple[float | int, ...]

    @classmethod
    def from_toml(cls, d: Any, path: str = "sweep", *, spec: Spec) -> SweepSpec:
        """Validate the table; window sweeps are checked against every column's window.

        Raises
        ------
        SpecError
            Unknown parameter, empty or bad values, a window outside the experiment.
        """
        spec_unknown(d, ("parameter", "values"), path)
        par = spec_get(d, "parameter", path, str)
        if par not in SWEEP_PARAMETERS:
            raise SpecError(f"{path}.parameter: unknown {par!r}; valid: "
                            f"{', '.join(SWEEP_PARAMETERS)}")
        raw = spec_get(d, "values", path, list)
        if not raw:
            raise SpecError(f"{path}.values: expected a non-empty list of numbers")
        integer = par != "noise_scale"
        values = tuple(spec_value(v, f"{path}.values[{i}]",
                                  lo=0 if par != "window.length" else 1, integer=integer)
                       for i, v in enumerate(raw))
        sweep = cls(par, values)
        if integer:
            for i in range(len(values)):
                for c in spec.columns:
                    sweep.window(spec.window.merged(c.window), i).check(
                        f"{path}.values[{i}]", spec.experiment.steps)
        return sweep

    def window(self, window: WindowSpec, index: int) -> WindowSpec:
        """``window`` at sweep value ``index`` (unchanged by a noise sweep)."""
        if self.parameter == "noise_scale":
            return window
        return dataclasses.replace(window, **{self.parameter.split(".")[1]:
                                              int(self.values[index])})

    def noise_scale(self, index: int) -> float:
        """The noise scale at sweep value ``index`` (1 for a window sweep)."""
        return float(self.values[index]) if self.parameter == "noise_scale" else 1.0


# ----------------------------------------------------------------------------------- spec

@dataclass(frozen=True)
class Spec:
    """A parsed, validated study specification (see :func:`parse_spec`)."""

    title: str
    seeds: int
    plant: PlantSpec
    experiment: ExperimentSpec
    window: WindowSpec
    subsystems: tuple[SubsystemSpec, ...]
    columns: tuple[Column, ...] = ()
    sweep: SweepSpec | None = None
    pairing: str = "sorted"
    source: str = field(default="", compare=False)
    place: PlaceOptions = PlaceOptions()
    """The ``[place]`` defaults (already merged into every column)."""

    def base(self) -> dict[str, Any]:
        """The part shared by all columns (canonical, for the cache key)."""
        return canonical({"plant": self.plant, "experiment": self.experiment,
                          "window": self.window, "subsystems": self.subsystems,
                          "pairing": self.pairing})

    def setup(self, column: int, sweep: int | None) -> tuple[ExperimentSpec, WindowSpec]:
        """The experiment and window of a unit (column overrides, then the sweep value)."""
        col = self.columns[column]
        exp = self.experiment
        if col.excitation is not None:
            exp = dataclasses.replace(exp, excitation=col.excitation)
        window = self.window.merged(col.window)
        scale = 1.0
        if self.sweep is not None and sweep is not None:
            window = self.sweep.window(window, sweep)
            scale = self.sweep.noise_scale(sweep)
        noise = exp.noise_std
        noise = (None if not col.noise or noise is None or scale == 0
                 else tuple((np.array(noise, float) * scale).tolist()))
        return dataclasses.replace(exp, noise_std=noise), window

    def sweep_value(self, index: int | None) -> float | int | None:
        """The sweep value of index ``index`` (None without a sweep)."""
        return None if index is None or self.sweep is None else self.sweep.values[index]


def load_spec(path: str | Path) -> Spec:
    """:func:`parse_spec` of a TOML file (a :class:`~ddpp_opt.errors.SpecError` also for an
    unreadable file or bad TOML)."""
    return parse_spec(read_toml(path), str(path))


def parse_spec(raw: dict[str, Any], source: str = "") -> Spec:
    """Validate a spec dictionary (as read from TOML) and return a :class:`Spec`.

    Raises
    ------
    SpecError
        The first problem found, naming its key (e.g. ``column[2].method``).
    """
    spec_unknown(raw, ("title", "seeds", "plant", "experiment", "window", "subsystem", "column",
                   "sweep", "pairing", "description", "place"), "")
    title = spec_get(raw, "title", "", str, Path(source).stem)
    seeds = spec_get(raw, "seeds", "", int, 20)
    if seeds < 1:
        raise SpecError(f"seeds: expected a positive integer, got {seeds}")
    pairing = spec_get(raw, "pairing", "", str, "sorted")
    if pairing not in ("sorted", "optimal"):
        raise SpecError(f"pairing: expected 'sorted' or 'optimal', got {pairing!r}")
    plant = PlantSpec.from_toml(_table(raw, "plant", ""), "plant")
    experiment = ExperimentSpec.from_toml(_table(raw, "experiment", ""), "experiment",
                                          sizes=plant.sizes, h=plant.h)
    window = WindowSpec.from_toml(_table(raw, "window", "", {}), "window",
                                  steps=experiment.steps)
    spec = Spec(title, seeds, plant, experiment, window, _subsystems(raw, plant.sizes),
                pairing=pairing, source=source,
                place=PlaceOptions.from_toml(_table(raw, "place", "", {}), "place"))
    for i, c in enumerate(spec_get(raw, "column", "", list)):
        column = Column.from_toml(c, f"column[{i}]", spec=spec)
        spec = dataclasses.replace(spec, columns=spec.columns + (column,))
    if not spec.columns:
        raise SpecError("column: expected at least one [[column]]")
    if raw.get("sweep") is not None:
        sweep = SweepSpec.from_toml(_table(raw, "sweep", ""), "sweep", spec=spec)
        spec = dataclasses.replace(spec, sweep=sweep)
    return spec


def _subsystems(raw: dict[str, Any], sizes: tuple[int, int]) -> tuple[SubsystemSpec, ...]:
    """The ``[[subsystem]]`` tables (names unique)."""
    raw_subs = spec_get(raw, "subsystem", "", list, None)
    if raw_subs is None:
        spec_get(raw, "poles", "", list)  # no subsystem table: say what is missing
    subs: list[SubsystemSpec] = []
    for i, s in enumerate(raw_subs or []):
        path = f"subsystem[{i}]"
        sub = SubsystemSpec.from_toml(s, path, sizes=sizes, default_name=str(i + 1))
        if sub.name in [t.name for t in subs]:
            raise SpecError(f"{path}.name: {sub.name!r} is already the name of another "
                            "subsystem; names must be unique")
        subs.append(sub)
    return tuple(subs)

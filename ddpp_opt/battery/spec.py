"""The typed tables of a battery specification (``formulations/real-plants.toml``).

A ``plants`` entry is a :class:`PlantEntry`, a ``conditions`` entry a
:class:`~ddpp_opt.battery.cases.Condition`, a ``[[methods]]`` table a :class:`MethodSpec`;
:class:`BatterySpec` composes them with the ``[verdict]`` and ``[auto]`` tables
(:func:`load_spec`). Poles are read as in a study (:func:`ddpp_opt.spec.spec_poles`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import SpecError
from ..spec import spec_poles
from ..validate import read_toml, spec_get, spec_unknown
from .cases import Condition
from .plants import PLANTS, Plant, make_plant, user_pair

__all__ = ["BatterySpec", "MethodSpec", "PlantEntry", "load_spec"]


@dataclass(frozen=True)
class PlantEntry:
    """A ``plants`` entry: a catalogue plant and its overrides (see :func:`make_plant`).

    Attributes
    ----------
    name : str
        One of :data:`~ddpp_opt.battery.PLANTS`, or the user's name for ``A``, ``B``.
    h : float, optional
    window : int, optional
    amplitude, shrink : float
    seed : int
    poles : tuple of complex, optional
    A, B : tuple of tuple of float, optional
        The user's plant (``make_plant``: continuous with ``h``, else discrete).
    """

    name: str
    h: float | None = None
    window: int | None = None
    amplitude: float = 1.0
    shrink: float = 0.9
    seed: int = 0
    poles: tuple[complex, ...] | None = None
    A: tuple[tuple[float, ...], ...] | None = None
    B: tuple[tuple[float, ...], ...] | None = None

    @classmethod
    def from_toml(cls, d: Any, path: str) -> PlantEntry:
        """A plant name or a table ``{name, h, window, amplitude, shrink, seed, poles}``, or
        ``{name, A, B, ...}`` for the user's plant (matrices as lists of rows).

        Raises
        ------
        SpecError
            Unknown name or key, wrong type, a window below 2 (names the key).
        """
        if isinstance(d, str):
            d = {"name": d}
        if not isinstance(d, dict):
            raise SpecError(f"{path}: expected a plant name or a table, got {d!r}")
        spec_unknown(d, ("name", "h", "window", "amplitude", "shrink", "seed", "poles", "A",
                         "B"), path)
        name = spec_get(d, "name", path, str)
        mats = [_matrix(d, k, path) for k in ("A", "B")]
        h = spec_get(d, "h", path, float, None)
        if h is not None and not (math.isfinite(h) and h > 0):
            raise SpecError(f"{path}.h: expected a finite sampling period > 0, got {h}")
        if mats != [None, None]:
            if name in PLANTS:
                raise SpecError(f"{path}.name: {name!r} is a catalogue plant; give your plant "
                                f"(A, B) a name of its own")
            user_pair(path, *mats)
        elif name not in PLANTS:
            raise SpecError(f"{path}.name: unknown plant {name!r}; valid: {', '.join(PLANTS)} "
                            f"(or give the matrices A and B)")
        poles = d.get("poles")
        if poles is not None:
            poles = spec_poles(spec_get(d, "poles", path, list), f"{path}.poles")
        window = spec_get(d, "window", path, int, None)
        if window is not None and window < 2:
            raise SpecError(f"{path}.window: expected an integer >= 2, got {window}")
        amplitude, shrink = (spec_get(d, k, path, float, v)
                             for k, v in (("amplitude", 1.0), ("shrink", 0.9)))
        for key, value in (("amplitude", amplitude), ("shrink", shrink)):
            if not (math.isfinite(value) and value > 0):
                raise SpecError(f"{path}.{key}: expected a finite number > 0, got {value}")
        return cls(name, h, window, amplitude, shrink, spec_get(d, "seed", path, int, 0),
                   poles, *mats)

    def build(self) -> Plant:
        """The plant (:func:`~ddpp_opt.battery.make_plant`)."""
        return make_plant(self.name, h=self.h, window=self.window, amplitude=self.amplitude,
                          shrink=self.shrink, seed=self.seed, poles=self.poles, A=self.A,
                          B=self.B)


def _matrix(d: dict[str, Any], key: str, path: str) -> tuple[tuple[float, ...], ...] | None:
    """``d[key]`` as a matrix (a list of equal-length rows of numbers; a flat list is one
    column), or None when absent."""
    rows = spec_get(d, key, path, list, None)
    if rows is None:
        return None
    rows = [r if isinstance(r, list) else [r] for r in rows]
    if not rows or any(len(r) != len(rows[0]) or not r for r in rows) or not all(
            isinstance(q, (int, float)) and not isinstance(q, bool) for r in rows for q in r):
        raise SpecError(f"{path}.{key}: expected a matrix (a list of equal-length rows of "
                        f"numbers), got {d[key]!r}")
    return tuple(tuple(float(q) for q in r) for r in rows)


@dataclass(frozen=True)
class MethodSpec:
    """A ``[[methods]]`` table: a label and the keyword arguments of :func:`ddpp_opt.place`.

    ``noise_std = "true"`` stands for the case's true noise level.
    """

    label: str
    options: dict[str, Any] = field(default_factory=dict, hash=False)

    @classmethod
    def from_toml(cls, d: Any, path: str) -> MethodSpec:
        """Validate one method table (``label`` and ``method`` required).

        Raises
        ------
        SpecError
            Not a table, a missing key or a ``noise_std`` string other than ``"true"``.
        """
        if not isinstance(d, dict):
            raise SpecError(f"{path}: expected a table, got {d!r}")
        opts = dict(d)
        label = spec_get(opts, "label", path, str)
        spec_get(opts, "method", path, str)
        ns = opts.get("noise_std")
        if isinstance(ns, str) and ns != "true":
            raise SpecError(f"{path}.noise_std: expected \"true\" or a list of numbers, got "
                            f"{ns!r}")
        del opts["label"]
        _check_method(opts, path)
        return cls(label, opts)


def _check_method(opts: dict[str, Any], path: str) -> None:
    """The method, its formulation options and backend as :func:`ddpp_opt.place` would check
    them (``noise_std = "true"`` stands for a level given per case), so that a typo fails
    before the first placement."""
    import inspect

    from ..errors import InvalidParameterError
    from ..place import place
    from ..regression import resolve

    own = set(inspect.signature(place).parameters) - {"traj", "target", "method", "options"}
    method = opts["method"]
    form = {k: (None if k == "noise_std" and v == "true" else v) for k, v in opts.items()
            if k not in own and k != "method"}
    try:
        if method == "auto":
            if form:
                raise InvalidParameterError(f"options: method 'auto' chooses its own options; "
                                            f"got {sorted(form)}")
            return
        resolve(method, form).solver_for(opts.get("backend"), opts.get("solver_options"))
    except InvalidParameterError as exc:
        raise SpecError(f"{path}: {exc}") from None


@dataclass(frozen=True, eq=False)
class BatterySpec:
    """A validated battery specification (see ``formulations/real-plants.toml``).

    Attributes
    ----------
    title : str
    plants : tuple of Plant
    conditions : tuple of Condition
    seeds : tuple of int
    methods : dict
        label -> keyword arguments of :func:`ddpp_opt.place` (``noise_std = "true"`` is
        replaced by the case's true noise level).
    verdict_labels : tuple of str
        Labels counted in the verdict hit rates (ls and tls).
    auto_label : str or None
        The label scored against ``compare_labels`` and ``eiv_label``.
    compare_labels : tuple of str
    eiv_label : str or None
    burn_in : int
    bad_tol, good_tol : float
    """

    title: str
    plants: tuple[Plant, ...]
    conditions: tuple[Condition, ...]
    seeds: tuple[int, ...]
    methods: dict[str, dict[str, Any]]
    verdict_labels: tuple[str, ...] = ("ls", "tls")
    auto_label: str | None = "auto"
    compare_labels: tuple[str, ...] = ("ls", "tls", "two-step", "iv")
    eiv_label: str | None = "eiv-true"
    burn_in: int = 100
    bad_tol: float = 0.1
    good_tol: float = 0.02
    source: str = field(default="")


_TOP = ("kind", "title", "seeds", "burn_in", "bad_tol", "good_tol", "plants", "conditions",
        "methods", "verdict", "auto")


def load_spec(source: str | Path | dict[str, Any]) -> BatterySpec:
    """Read and validate a battery specification (a TOML path or its parsed dict).

    Raises
    ------
    SpecError
        Unreadable file, unknown or missing keys, wrong types, unknown plant or condition
        names; the message names the key.
    """
    raw = source if isinstance(source, dict) else read_toml(source)
    spec_unknown(raw, _TOP, "")
    if spec_get(raw, "kind", "", str, "battery") != "battery":
        raise SpecError(f"kind: expected \"battery\", got {raw['kind']!r}")
    title = spec_get(raw, "title", "", str, "battery")
    seeds = spec_get(raw, "seeds", "", int, 5)
    if seeds < 1:
        raise SpecError(f"seeds: expected an integer >= 1, got {seeds}")
    burn_in = spec_get(raw, "burn_in", "", int, 100)
    if burn_in < 0:
        raise SpecError(f"burn_in: expected an integer >= 0, got {burn_in}")
    bad_tol = spec_get(raw, "bad_tol", "", float, 0.1)
    good_tol = spec_get(raw, "good_tol", "", float, 0.02)
    plants = tuple(_build(PlantEntry.from_toml(d, f"plants[{i}]"), f"plants[{i}]")
                   for i, d in enumerate(spec_get(raw, "plants", "", list)))
    conditions = tuple(Condition.from_toml(d, f"conditions[{i}]")
                       for i, d in enumerate(spec_get(raw, "conditions", "", list)))
    for key, names in (("plants", [p.name for p in plants]),
                       ("conditions", [c.name for c in conditions])):
        for i, name in enumerate(names):
            if name in names[:i]:
                raise SpecError(f"{key}[{i}].name: duplicate name {name!r} (rows are keyed "
                                f"by it)")
    methods: dict[str, dict[str, Any]] = {}
    for i, d in enumerate(spec_get(raw, "methods", "", list)):
        method = MethodSpec.from_toml(d, f"methods[{i}]")
        if method.label in methods:
            raise SpecError(f"methods[{i}].label: duplicate label {method.label!r}")
        methods[method.label] = method.options
    vlabels, auto = _verdict_and_auto(raw, methods)
    return BatterySpec(title, plants, conditions, tuple(range(seeds)), methods, vlabels,
                       auto[0], auto[1], auto[2], burn_in, bad_tol, good_tol,
                       str(source) if not isinstance(source, dict) else "")


def _build(entry: PlantEntry, path: str) -> Plant:
    """``entry.build()`` with its errors naming the entry."""
    try:
        return entry.build()
    except SpecError as exc:
        raise SpecError(str(exc) if str(exc).startswith(path) else f"{path}: {exc}") from None


def _verdict_and_auto(raw: dict[str, Any], methods: dict[str, dict[str, Any]]
                      ) -> tuple[tuple[str, ...], tuple[str, tuple[str, ...], str]]:
    """The ``[verdict]`` labels and the ``[auto]`` (label, compare labels, eiv label); a label
    given there must be one of the ``methods`` (the defaults need not)."""
    verdict = spec_get(raw, "verdict", "", dict, {})
    spec_unknown(verdict, ("labels",), "verdict")
    auto = spec_get(raw, "auto", "", dict, {})
    spec_unknown(auto, ("label", "compare", "eiv"), "auto")
    vlabels = tuple(spec_get(verdict, "labels", "verdict", list, ["ls", "tls"]))
    compare = tuple(spec_get(auto, "compare", "auto", list, ["ls", "tls", "two-step", "iv"]))
    for key, labels in (("verdict.labels", vlabels), ("auto.compare", compare)):
        for lab in labels:
            if not isinstance(lab, str):
                raise SpecError(f"{key}: expected method labels (strings), got {lab!r}")
    label, eiv = (spec_get(auto, k, "auto", str, v) for k, v in (("label", "auto"),
                                                                   ("eiv", "eiv-true")))
    values = {"verdict.labels": vlabels, "auto.compare": compare, "auto.label": (label,),
              "auto.eiv": (eiv,)}
    for key in [f"verdict.{k}" for k in verdict] + [f"auto.{k}" for k in auto]:  # given ones
        for lab in values[key]:
            if lab not in methods:
                raise SpecError(f"{key}: {lab!r} is not a method label; valid: "
                                f"{', '.join(methods) or '(none)'}")
    return vlabels, (label, compare, eiv)

"""Typed tables of the TOML specifications shared by studies (``ddpp compare``), batteries
(``ddpp battery``) and online runs.

Each table is a small frozen dataclass with its own ``from_toml(table, path)`` that validates
the raw TOML value (messages name the key, e.g. ``plant.preset``) and returns a hashable
value: caches key on the dataclass (:func:`canonical` gives the stable form of the on-disk
cache keys), not on a JSON string.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from .errors import DDPPError, SpecError
from .validate import spec_get, spec_number, spec_unknown, spec_value

__all__ = ["EXCITATIONS", "ExcitationSpec", "PlaceOptions", "PlantSpec", "canonical",
           "canonical_json", "spec_matrix", "spec_poles", "spec_table"]

MODEL_SIZES = {"robot-3d": (6, 2), "robot-2d": (4, 1)}
"""(states, inputs) of the mechanics models, known before deriving them."""
MAX_H = 2.5e6
"""Longest sampling period of a nonlinear plant: the integrator takes at most 1e9 RK4 steps of
2.5 ms per period."""


def spec_matrix(d: dict[str, Any], key: str, path: str, default: Any = ...) -> np.ndarray | None:
    """``d[key]`` as a finite float array (``default`` when missing, if given)."""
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


def _nested(a: np.ndarray) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in a)


@dataclass(frozen=True)
class PlantSpec:
    """The ``[plant]`` table: a mechanics preset (simulated nonlinearly) or a linear ``A, B``.

    Attributes
    ----------
    h : float
        Sampling period (s).
    model, preset : str or None
        A model of :data:`ddpp_opt.mechanics.robot.MODELS` and one of its presets.
    A, B : tuple of tuples or None
        A linear discrete-time plant (when ``model`` is None).
    """

    h: float
    model: str | None = None
    preset: str | None = None
    A: tuple[tuple[float, ...], ...] | None = None
    B: tuple[tuple[float, ...], ...] | None = None

    @classmethod
    def from_toml(cls, d: Any, path: str = "plant", *, linear: bool = True) -> PlantSpec:
        """Validate a ``[plant]`` table; ``linear=False`` accepts mechanics models only.

        Raises
        ------
        SpecError
            The first problem found, naming its key.
        """
        if not isinstance(d, dict):
            raise SpecError(f"{path}: expected a table, got {type(d).__name__}")
        if "model" in d or not linear:
            spec_unknown(d, ("model", "preset", "h"), path)
            from .mechanics.robot import PRESETS

            model = spec_get(d, "model", path, str)
            if model not in PRESETS:
                raise SpecError(f"{path}.model: unknown model {model!r}; valid: "
                                f"{', '.join(PRESETS)}")
            preset = spec_get(d, "preset", path, str)
            valid = tuple(PRESETS[model]) + (("chapter2-printed",) if model == "robot-2d"
                                             else ())
            if preset not in valid:
                raise SpecError(f"{path}.preset: unknown preset {preset!r} for {model}; valid: "
                                f"{', '.join(valid)}")
            h = spec_number(d, "h", path, lo=0.0, lo_open=True, hi=MAX_H)
            return cls(float(h), model=model, preset=preset)
        spec_unknown(d, ("A", "B", "h"), path)
        A, B = spec_matrix(d, "A", path), spec_matrix(d, "B", path)
        assert A is not None and B is not None  # no default: spec_get raised when missing
        if A.ndim != 2 or A.shape[0] != A.shape[1] or B.ndim != 2 or B.shape[0] != A.shape[0]:
            raise SpecError(f"{path}.B: expected A square and B with {A.shape[0]} rows, got "
                            f"shapes {A.shape} and {B.shape}")
        h = spec_number(d, "h", path, 1.0, lo=0.0, lo_open=True)
        return cls(float(h), A=_nested(A), B=_nested(B))

    @property
    def sizes(self) -> tuple[int, int]:
        """``(n, m)``: states and inputs."""
        if self.model is not None:
            return MODEL_SIZES[self.model]
        assert self.A is not None and self.B is not None
        return len(self.A), len(self.B[0])

    def to_dict(self) -> dict[str, Any]:
        """The table as TOML/JSON-ready values (for records and reports)."""
        if self.model is not None:
            return {"model": self.model, "preset": self.preset, "h": self.h}
        return {"A": [list(r) for r in self.A or ()], "B": [list(r) for r in self.B or ()],
                "h": self.h}

    def build(self) -> tuple[Any, np.ndarray, np.ndarray, float, tuple[str, ...]]:
        """``(plant, A_lin, B_lin, h, state names)``: the simulated plant and its linear model
        (derived once per process and spec)."""
        return _build(self)


@lru_cache(maxsize=8)
def _build(spec: PlantSpec) -> tuple[Any, np.ndarray, np.ndarray, float, tuple[str, ...]]:
    if spec.model is not None:
        from .mechanics.robot import derive

        assert spec.preset is not None
        model = derive(spec.model, spec.preset, spec.h)
        return model.plant, model.A, model.B, model.h, tuple(model.states)
    from .simulate import LinearPlant

    A, B = np.array(spec.A, float), np.array(spec.B, float)
    return LinearPlant(A, B, spec.h), A, B, spec.h, ()


# ------------------------------------------------------------------------------ shared values

def spec_table(value: Any, path: str, allowed: tuple[str, ...]) -> dict[str, Any]:
    """``value`` if it is a table with keys among ``allowed``.

    Raises
    ------
    SpecError
        Not a table (``path: expected a table``) or an unknown key (listing the valid ones).
    """
    if not isinstance(value, dict):
        raise SpecError(f"{path}: expected a table, got {type(value).__name__}")
    spec_unknown(value, allowed, path)
    return value


def spec_poles(value: Any, path: str) -> tuple[complex, ...]:
    """A list of poles, each a number or ``[re, im]`` (TOML has no complex numbers).

    Raises
    ------
    SpecError
        Not a list, or an entry neither a finite number nor a pair of them (names
        ``path[i]``).
    """
    if not isinstance(value, list):
        raise SpecError(f"{path}: expected a list of poles, got {type(value).__name__}")
    out = []
    for i, p in enumerate(value):
        full = f"{path}[{i}]"
        if isinstance(p, (int, float)) and not isinstance(p, bool):
            out.append(complex(spec_value(p, full), 0.0))
        elif (isinstance(p, list) and len(p) == 2
              and all(isinstance(q, (int, float)) and not isinstance(q, bool) for q in p)):
            out.append(complex(spec_value(p[0], full), spec_value(p[1], full)))
        else:
            raise SpecError(f"{full}: expected a number or [re, im], got {p!r}")
    return tuple(out)


def _freeze(value: Any) -> Any:
    """Lists (also nested) as tuples, so that a TOML value can be hashed."""
    return tuple(_freeze(v) for v in value) if isinstance(value, (list, tuple)) else value


def _thaw(value: Any) -> Any:
    return [_thaw(v) for v in value] if isinstance(value, tuple) else value


def canonical(value: Any) -> Any:
    """A JSON-ready canonical form of a spec value: dataclasses as dicts of their fields
    (those with ``compare=False`` left out), tuples as lists, complex numbers as
    ``[re, im]``; the on-disk caches hash its JSON (:func:`canonical_json`)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: canonical(getattr(value, f.name)) for f in dataclasses.fields(value)
                if f.compare}
    if isinstance(value, dict):
        return {str(k): canonical(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [canonical(v) for v in value]
    if isinstance(value, complex):
        return [value.real, value.imag]
    if isinstance(value, np.ndarray):
        return canonical(value.tolist())
    return value


def canonical_json(value: Any) -> str:
    """The stable JSON text of :func:`canonical` (sorted keys)."""
    return json.dumps(canonical(value), sort_keys=True, default=str)


# ------------------------------------------------------------------------------- excitation

EXCITATIONS = {"uniform": ("low", "high"), "gaussian": ("std", "mean"),
               "chirp": ("f0", "f1", "amplitude", "phase"),
               "prbs": ("amplitude", "order", "hold")}
"""Excitation kinds of :mod:`ddpp_opt.signals` and the parameters a spec may give."""


@dataclass(frozen=True)
class ExcitationSpec:
    """An ``excitation`` table: a signal of :mod:`ddpp_opt.signals` and its parameters.

    Attributes
    ----------
    kind : str
        One of :data:`EXCITATIONS`.
    params : tuple of (str, value)
        The parameters as given (lists frozen to tuples), sorted by name (so that the order
        of the keys in the file does not change the cache key).
    """

    kind: str
    params: tuple[tuple[str, Any], ...] = ()

    @classmethod
    def from_toml(cls, d: Any, path: str = "excitation") -> ExcitationSpec:
        """Validate an excitation table (kind and parameter names; values are checked by
        :meth:`check`, which needs the number of inputs).

        Raises
        ------
        SpecError
            Not a table, unknown kind or parameter (names the key).
        """
        if not isinstance(d, dict):
            raise SpecError(f"{path}: expected a table, got {type(d).__name__}")
        kind = spec_get(d, "kind", path, str)
        if kind not in EXCITATIONS:
            raise SpecError(f"{path}.kind: unknown excitation {kind!r}; valid: "
                            f"{', '.join(EXCITATIONS)}")
        spec_unknown(d, ("kind",) + EXCITATIONS[kind], path)
        return cls(kind, tuple(sorted((k, _freeze(v)) for k, v in d.items() if k != "kind")))

    def kwargs(self) -> dict[str, Any]:
        """The parameters as keyword arguments of the signal function."""
        return {k: _thaw(v) for k, v in self.params}

    def to_dict(self) -> dict[str, Any]:
        """The table as TOML/JSON-ready values."""
        return {"kind": self.kind, **self.kwargs()}

    def signal(self, m: int, K: int, h: float, rng: np.random.Generator) -> np.ndarray:
        """``m x K`` samples (the chirp needs ``h``; the random kinds draw from ``rng``)."""
        from . import signals

        if self.kind == "chirp":
            return signals.chirp(m, K, h, **self.kwargs())
        out: np.ndarray = getattr(signals, self.kind)(m, K, **self.kwargs(), rng=rng)
        return out

    def check(self, path: str, m: int, h: float) -> None:
        """Draw two samples, so that a bad value fails here, naming its key.

        Raises
        ------
        SpecError
            A parameter the signal function rejects (``path.<its message>``).
        """
        try:
            self.signal(m, 2, h, np.random.default_rng(0))
        except DDPPError as exc:
            raise SpecError(f"{path}.{exc}") from exc
        except TypeError as exc:
            raise SpecError(f"{path}: bad excitation parameters {self.to_dict()!r}") from exc


# ---------------------------------------------------------------------------- place options

_PLACE_KINDS: dict[str, Any] = {"offset": (bool, str), "normalize": bool, "realization": str,
                                "verify": bool, "solver_options": dict}


@dataclass(frozen=True)
class PlaceOptions:
    """A ``[place]`` table: options of :func:`ddpp_opt.place` itself (None: not given).

    Attributes
    ----------
    offset : bool, "auto" or "trend", optional
    normalize : bool, optional
    realization : str, optional
        One of :data:`ddpp_opt.realization.REALIZATIONS`.
    verify : bool, optional
    solver_options : tuple of (str, value) pairs, optional
        ``solver_options`` of :func:`ddpp_opt.place` (e.g. ``{ factorization = "normal" }``),
        kept as sorted pairs so that the table stays hashable.
    """

    offset: bool | str | None = None
    normalize: bool | None = None
    realization: str | None = None
    verify: bool | None = None
    solver_options: tuple[tuple[str, Any], ...] | None = None

    @classmethod
    def from_toml(cls, d: Any, path: str = "place") -> PlaceOptions:
        """Validate a ``[place]`` table.

        Raises
        ------
        SpecError
            Unknown key, wrong type, ``offset`` other than true/false/"auto"/"trend" or an unknown
            ``realization`` (names the key).
        """
        from .realization import REALIZATIONS

        spec_table(d, path, tuple(_PLACE_KINDS))
        out = {key: spec_get(d, key, path, kind) for key, kind in _PLACE_KINDS.items()
               if key in d}
        if isinstance(out.get("offset"), str) and out["offset"] not in ("auto", "trend"):
            raise SpecError(f"{path}.offset: expected true, false, \"auto\" or \"trend\", "
                            f"got {out['offset']!r}")
        if out.get("realization", "refined") not in REALIZATIONS:
            raise SpecError(f"{path}.realization: expected one of {', '.join(REALIZATIONS)}, "
                            f"got {out['realization']!r}")
        if "solver_options" in out:
            out["solver_options"] = tuple(sorted(out["solver_options"].items()))
        return cls(**out)

    def kwargs(self) -> dict[str, Any]:
        """The options given, as keyword arguments of :func:`ddpp_opt.place`."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
               if getattr(self, f.name) is not None}
        if "solver_options" in out:
            out["solver_options"] = dict(out["solver_options"])
        return out

    def merged(self, other: PlaceOptions) -> PlaceOptions:
        """These options overridden by those ``other`` gives."""
        return dataclasses.replace(self, **other.kwargs())

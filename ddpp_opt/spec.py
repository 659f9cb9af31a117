"""Typed tables of the TOML specifications shared by studies (``ddpp compare``) and online runs.

Each table is a small frozen dataclass with its own ``from_toml(table, path)`` that validates
the raw TOML value (messages name the key, e.g. ``plant.preset``) and returns a hashable
value: caches key on the dataclass, not on a JSON string.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from .errors import SpecError
from .validate import spec_get, spec_number, spec_unknown

__all__ = ["PlantSpec", "spec_matrix"]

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

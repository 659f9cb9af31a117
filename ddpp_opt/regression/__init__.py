"""Regression formulations of the identity, the problems they pose and the solver registry.

A formulation poses a problem of a :class:`Kind` per backend; solvers register for (kind,
backend) pairs (:func:`register_solver`). Adding a formulation = one file with a
:class:`Formulation` subclass decorated with :func:`register_formulation` (which checks, at
import, that every pair it declares has a solver); adding a solver = one function decorated
with :func:`register_solver`. docs/solvers.md describes the design.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from ..errors import DDPPError, InvalidParameterError
from .base import Formulation, Solution
from .eiv import EIV
from .iv import IV
from .kinds import Posed
from .ls import LS
from .registry import (
    FORMULATIONS,
    Kind,
    RegistrationError,
    check_formulation,
    register_formulation,
    register_solver,
)
from .ridge import Ridge
from .stable_t import StableT
from .tls import TLS
from .two_step import TwoStep

__all__ = ["EIV", "IV", "LS", "REGISTRY", "TLS", "Formulation", "Kind", "Posed",
           "RegistrationError", "Ridge", "Solution", "StableT", "TwoStep",
           "register_formulation", "register_solver", "resolve"]

REGISTRY: dict[str, type[Formulation]] = FORMULATIONS
"""Registry name -> formulation class (filled by :func:`register_formulation`)."""

_BUILTIN = (LS, TLS, TwoStep, Ridge, StableT, EIV, IV)
for _cls in _BUILTIN:  # every built-in pair has a solver; the documented order
    check_formulation(_cls)
    FORMULATIONS[_cls.name] = FORMULATIONS.pop(_cls.name)


def resolve(method: str | Formulation, options: dict[str, Any] | None = None) -> Formulation:
    """Return the formulation for a registry name (with options) or an instance.

    Raises
    ------
    InvalidParameterError
        Unknown name (the message lists the valid ones), unknown or bad options, or options
        given together with an instance.
    """
    options = dict(options or {})
    if isinstance(method, Formulation):
        if options:
            raise InvalidParameterError(
                f"options: {sorted(options)} given with a formulation instance; set them on "
                f"the instance instead")
        return method
    if not isinstance(method, str) or method not in REGISTRY:
        raise InvalidParameterError(
            f"method: unknown formulation {method!r}; valid: {', '.join(sorted(REGISTRY))}")
    cls = REGISTRY[method]
    valid = sorted(f.name for f in dataclasses.fields(cls))
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise InvalidParameterError(
            f"options: unknown option(s) {unknown} for method '{method}'; valid: "
            f"{', '.join(valid) if valid else '(none)'}")
    try:
        return cls(**options)
    except DDPPError:
        raise
    except (TypeError, ValueError) as exc:  # a value of the wrong type deep in a validator
        raise InvalidParameterError(
            f"options: invalid value(s) {options!r} for method '{method}': {exc}") from exc
